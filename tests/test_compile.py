"""Compile-once and knob reach: a sweep over any traced field of any variant never recompiles ``frame``, a
new static config does; every traced knob a variant consumes reaches its compiled frame (and none it
does not consume does)."""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.extend  # noqa: F401  (jax.extend.core.Literal)
import jax.numpy as jnp
import pytest

from restirjax import knobs as K
from restirjax.accel import build_accel
from restirjax.render import VARIANTS, Params, RenderConfig, _frame, frame, init_state, make_params, prepare
from restirjax.restir.config import RestirParams
from restirjax.scene import load_scene


def _other_value(k: K.Knob, cur, cap):
    """A value of knob ``k`` different from ``cur`` inside its range and static capacity."""
    if k.kind == "int":
        hi = min(k.hi, cap) if cap is not None else k.hi
        return int(cur + 1) if cur + 1 <= hi else int(cur - 1)
    lo, hi = k.lo, k.hi
    v = cur * 0.5 + 0.25 * (hi - lo if hi - lo < 10 else 1.0)
    return float(min(max(v, lo), hi)) if v != cur else float(lo)


def _traced(variant: str, st):
    """(knob, field) of every traced knob ``variant`` consumes with static config ``st``."""
    return [k for k in K.registry().values() if k.owner == "params" and K.consumes(k, variant, st)]


def _base(variant: str):
    extra = {"pool.prepass": True} if variant in K.POOL_VARIANTS else {}
    return K.configure(variant, extra, 8, 8).cfg


@pytest.mark.slow
def test_traced_sweep_compiles_each_variant_once():
    scene = load_scene("cornell_3al")
    accel = build_accel(scene)
    for variant in (v for v in VARIANTS if v not in ("pt", "bdpt", "restir_pt")):  # their traced knobs: test_pt.py
        #                                                         (T4), test_bdpt.py, test_restir_pt.py (T4)
        cfg = _base(variant)
        sc = prepare(scene, cfg)
        st = init_state(cfg, sc)
        frame(cfg, sc, accel, st, make_params(0, cfg), jnp.uint32(0))
        n0 = frame._cache_size()
        base = make_params(0, cfg)
        swept = []
        for k in _traced(variant, cfg.restir):
            cur = float(getattr(base.restir, k.field))
            cap = getattr(cfg.restir, k.capacity) if k.capacity else None
            if k.hi_field:
                cap = min(cap, getattr(cfg.restir, k.hi_field)) if cap is not None else getattr(cfg.restir, k.hi_field)
            if k.kind == "int" and cap is not None and cap <= max(k.lo, 0):
                continue  # a capacity of 0 (restir_2d's BRDF candidates): no other value without recompiling
            p = make_params(1, cfg, **{k.field: _other_value(k, cur, cap)})
            frame(cfg, sc, accel, st, p, jnp.uint32(3))
            swept.append(k.key)
        for seed, fi, orbit in ((5, 7, 0.0), (6, 1000, 0.5)):
            frame(cfg, sc, accel, st, make_params(seed, cfg, camera_orbit=orbit), jnp.uint32(fi))
        assert frame._cache_size() == n0, (variant, swept)
        if variant != "vanilla":
            assert len(swept) >= 10, swept  # the sweep really covers the variant's traced knobs
    # a static change does recompile
    n = frame._cache_size()
    cfg = RenderConfig(sampler="uniform", width=8, height=8)
    frame(cfg, scene, accel, init_state(cfg, scene), make_params(0), jnp.uint32(0))
    assert frame._cache_size() == n + 1


def _used_invars(jaxpr) -> set:
    used = set()
    for eqn in jaxpr.eqns:
        for v in eqn.invars:
            if not isinstance(v, jax.extend.core.Literal):
                used.add(v)
    for v in jaxpr.outvars:
        if not isinstance(v, jax.extend.core.Literal):
            used.add(v)
    return used


@pytest.mark.parametrize("variant", [v for v in VARIANTS if v != "vanilla"])
def test_every_consumed_traced_knob_reaches_the_frame(variant):
    """Trace (no compile) one frame on a scene with every light type; the jaxpr input of each traced knob
    the variant consumes must be read by the program, and the knobs it does not consume must not be."""
    scene = load_scene("sponza_proxy")
    cfg = _base(variant)
    sc = prepare(scene, cfg)
    accel = build_accel(sc)
    st = init_state(cfg, sc)
    params = make_params(0, cfg)
    fn = functools.partial(_frame, cfg)
    closed = jax.make_jaxpr(fn)(sc, accel, st, params, jnp.uint32(1))
    jaxpr = closed.jaxpr
    leaves = jax.tree_util.tree_flatten_with_path((sc, accel, st, params, jnp.uint32(1)))[0]
    assert len(leaves) == len(jaxpr.invars)
    used = _used_invars(jaxpr)
    by_field = {}
    for (path, _leaf), var in zip(leaves, jaxpr.invars):
        names = [getattr(p, "name", None) for p in path]
        if names and names[-1] in {f.name for f in dataclasses.fields(RestirParams)} and "restir" in names:
            by_field[names[-1]] = var in used
    consumed = {k.field for k in _traced(variant, cfg.restir)}
    for name, is_used in by_field.items():
        assert is_used == (name in consumed or name in _SHARED_FIELDS.get(variant, ())), (variant, name, is_used)


# Fields read by the frame of a variant although no knob of that variant names them (none today).
_SHARED_FIELDS: dict = {}


def test_params_are_a_pytree_of_traced_leaves():
    cfg = _base("restir_3d")
    p = make_params(0, cfg)
    assert isinstance(p, Params)
    assert all(isinstance(x, jax.Array) for x in jax.tree.leaves(p))
