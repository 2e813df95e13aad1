"""Named RNG streams: declared index ranges are disjoint, every frame draws only declared streams, and
every key drawn in a frame is distinct.

Fast: frames are traced with ``jax.eval_shape`` (nothing runs) at 8x8 on a tiny scene with every light
type, at the streams' maximum capacities.
"""
from __future__ import annotations

import dataclasses
import functools
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import render, rng
from restirjax.accel import build_accel
from restirjax.restir.config import RestirConfigError
from restirjax.scene.scene import CameraSpec, Environment, Material, Sun, make_scene

SEED, FRAME = 7, 3
RES = 8


def _key_data(stream: rng.Stream, idx) -> np.ndarray:
    """(len(idx), key words) raw key data of draws ``idx`` of ``stream`` at (SEED, FRAME)."""
    if stream.direct:
        assert list(idx) == [0]
        return np.asarray(jax.random.key_data(rng.key(stream, SEED, FRAME)))[None]
    f = jax.vmap(lambda i: jax.random.key_data(rng.key(stream, SEED, FRAME, i, bound=stream.capacity)))
    return np.asarray(f(jnp.asarray(sorted(idx), jnp.int32)))


def _all_distinct(rows: np.ndarray) -> bool:
    return len(np.unique(rows, axis=0)) == len(rows)


# ---- (a) declarations ----------------------------------------------------------------------------

def test_declared_streams_are_disjoint_within_each_stage():
    streams = list(rng.STREAMS.values())
    assert rng.overlaps(streams) == []
    rng.check_disjoint(streams)
    by_stage = {}
    for s in streams:
        assert s.stage in rng.STAGES.values(), s
        by_stage.setdefault(s.stage, []).append(s)
    for stage, ss in by_stage.items():
        ranges = [s.indices for s in ss if not s.direct]
        for a in range(len(ranges)):
            for b in range(a + 1, len(ranges)):
                assert not set(ranges[a]) & set(ranges[b]), (stage, ranges[a], ranges[b])
        assert sum(s.direct for s in ss) <= 1, f"stage {stage}: two streams use the stage key itself"


def test_direct_keys_differ_from_every_sub_key():
    """The stage keys (direct draws) and all declared sub-keys of every stage are pairwise distinct."""
    rows = []
    for stage in rng.STAGES.values():
        rows.append(np.asarray(jax.random.key_data(rng._stage_key(SEED, FRAME, stage)))[None])
    for s in rng.STREAMS.values():
        if not s.direct:
            rows.append(_key_data(s, range(s.capacity)))
    assert _all_distinct(np.concatenate(rows))


def test_existing_key_values_are_kept():
    """Draw i of a candidate stream is still fold_in(stage key, offset + i) (bit-identical images)."""
    k = rng._stage_key(SEED, FRAME, rng.RESTIR_INITIAL)
    for s, off in ((rng.RESTIR_LOCAL, 0), (rng.RESTIR_ENV, 1000), (rng.RESTIR_BRDF, 2000),
                   (rng.RESTIR_INFINITE, 3000), (rng.RESTIR_MERGE, 4000), (rng.RESTIR_TILE_CHOICE, 9999)):
        assert s.offset == off and s.stage == rng.RESTIR_INITIAL
        assert np.array_equal(jax.random.key_data(rng.key(s, SEED, FRAME)),
                              jax.random.key_data(jax.random.fold_in(k, off)))
    assert np.array_equal(jax.random.key_data(rng.key(rng.RESTIR_ENV, SEED, FRAME, 5)),
                          jax.random.key_data(jax.random.fold_in(k, 1005)))
    assert np.array_equal(jax.random.key_data(rng.key(rng.CAMERA_JITTER, SEED, FRAME)),
                          jax.random.key_data(rng._stage_key(SEED, FRAME, rng.CAMERA)))
    for s in (rng.RESTIR_LOCAL, rng.RESTIR_ENV, rng.RESTIR_BRDF, rng.RESTIR_INFINITE, rng.PREPASS_LOCAL):
        assert s.capacity == rng.CANDIDATE_CAPACITY == 1000


# ---- (c) the checks can fail ---------------------------------------------------------------------

def test_overlapping_declarations_are_detected():
    bad = rng.Stream("test.bad", rng.RESTIR_INITIAL, 999, 2)  # its 1000 is env's draw 0
    assert rng.overlaps([rng.RESTIR_LOCAL, rng.RESTIR_ENV, bad]) == [(rng.RESTIR_LOCAL, bad), (rng.RESTIR_ENV, bad)]
    with pytest.raises(rng.StreamError, match="test.bad"):
        rng.check_disjoint(list(rng.STREAMS.values()) + [bad])
    with pytest.raises(rng.StreamError, match="overlapping"):
        rng.declare("test.bad2", rng.RESTIR_INITIAL, 1500, 10)
    assert "test.bad2" not in rng.STREAMS
    # two direct streams of one stage share the stage key; other stages do not collide
    assert rng.overlaps([rng.CAMERA_JITTER, rng.Stream("test.cam2", rng.CAMERA, None)])
    assert not rng.overlaps([rng.RESTIR_LOCAL, rng.Stream("test.other", rng.RESTIR_PREPASS + 100, 0, 5000)])


def test_draws_beyond_the_capacity_raise():
    cap = rng.PREPASS_LOCAL.capacity
    with pytest.raises(rng.StreamError, match="capacity"):
        rng.key(rng.PREPASS_LOCAL, SEED, FRAME, cap)
    with pytest.raises(rng.StreamError, match="capacity"):
        jax.eval_shape(lambda i: rng.key(rng.PREPASS_LOCAL, SEED, FRAME, i, bound=cap + 24), jnp.int32(0))
    with pytest.raises(rng.StreamError, match="bound"):
        jax.eval_shape(lambda i: rng.key(rng.RESTIR_LOCAL, SEED, FRAME, i), jnp.int32(0))
    with pytest.raises(rng.StreamError, match="not declared"):
        rng.key(rng.Stream("test.undeclared", rng.RESTIR_INITIAL, 5000, 1), SEED, FRAME)
    with pytest.raises(rng.StreamError, match="capacity 1"):
        rng.key(rng.CAMERA_JITTER, SEED, FRAME, 1)  # a direct stream has one draw
    with pytest.raises(rng.StreamError, match="direct"):
        jax.eval_shape(lambda i: rng.key(rng.CAMERA_JITTER, SEED, FRAME, i, bound=1), jnp.int32(0))


# ---- (b) one frame of every variant --------------------------------------------------------------

@functools.lru_cache(maxsize=1)
def _scene():
    """Floor + emissive quad + point light + sun + sky: every candidate stream has something to do."""
    v = np.array([[-10, 0, -10], [-10, 0, 10], [10, 0, 10], [10, 0, -10],
                  [-1, 3, -1], [1, 3, -1], [1, 3, 1], [-1, 3, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    mats = [Material(albedo=(0.5,) * 3), Material(albedo=(0, 0, 0), emission=(4.0, 4.0, 4.0))]
    return make_scene(v, f, np.array([0, 0, 1, 1]), mats, CameraSpec(origin=(0, 5, -5), target=(0, 0, 0)),
                      point_lights=[((2.0, 2.0, 0.0), (5.0, 5.0, 5.0))],
                      sun=Sun(direction=(0.3, 1.0, 0.2), radiance=(2.0, 2.0, 2.0)),
                      env=Environment(zenith=(0.2, 0.3, 0.5)), name="rng_all_lights")


def _max_configs():
    """One config per variant at the streams' capacities (pool variants with the pre-pass on), plus the
    pool's Bitterli-RIS insert switch, which draws its own stream."""
    out = []
    for v in render.VARIANTS:
        cfg = render.RenderConfig(variant=v, width=RES, height=RES)
        if cfg.restir is not None:
            st = dataclasses.replace(cfg.restir, max_local=rng.RESTIR_LOCAL.capacity, max_env=rng.RESTIR_ENV.capacity,
                                     max_brdf=rng.RESTIR_BRDF.capacity, max_infinite=rng.RESTIR_INFINITE.capacity,
                                     max_spatial_iterations=rng.RESTIR_SPATIAL_PASS.capacity)
            if st.pool:
                st = dataclasses.replace(st, prepass=True, max_k_pre=rng.PREPASS_LOCAL.capacity)
            cfg = dataclasses.replace(cfg, restir=st)
        out.append((v, cfg))
    v, cfg = next((v, c) for v, c in out if c.restir is not None and c.restir.pool)
    out.append((v + "+bitterli_ris", dataclasses.replace(cfg, restir=dataclasses.replace(cfg.restir,
                                                                                          insert="bitterli_ris"))))
    # the visibility cache's trace decisions, at every stage it can answer (rtxdi_library: ray-traced
    # temporal bias correction) and at vanilla's nee
    from restirjax.viscache.config import VisCacheStatic

    vc = VisCacheStatic(mode="skip", stages=("nee", "candidate", "final", "bias"))
    for v in ("vanilla", "rtxdi_library"):
        cfg = next(c for n, c in out if n == v)
        out.append((v + "+viscache", dataclasses.replace(cfg, viscache=vc)))
    # pt's RIS at secondary vertices (pt.di_secondary = ris) at its candidate capacity
    from restirjax.integrators.pt import PTStatic

    out.append(("pt+ris", render.RenderConfig(variant="pt", width=RES, height=RES,
                                              pt=PTStatic(di_secondary="ris", max_local_secondary=rng.PT_DI_CANDIDATES))))
    # and the cell pool at secondary vertices (its cell dither / jitter draws and slot reads)
    out.append(("pt+pool", render.RenderConfig(variant="pt", width=RES, height=RES,
                                               pt=PTStatic(di_secondary="pool", level_dither=True))))
    # pt's radiance control variate (its continuation draw at every secondary vertex)
    out.append(("pt+cv", render.RenderConfig(variant="pt", width=RES, height=RES, pt=PTStatic(cv_mode="rad"))))
    # restir_pt's world-space neighbours (their slot choice and cell jitter)
    from restirjax.integrators.restir_pt import RestirPTStatic

    cfg = next(c for n, c in out if n == "restir_pt")
    out.append(("restir_pt+cell", dataclasses.replace(cfg, rpt=RestirPTStatic(neighbour_source="cell"))))
    # and its suffix reuse (the secondary vertices' slot choice, cell jitter and selections)
    out.append(("restir_pt+suffix", dataclasses.replace(cfg, rpt=RestirPTStatic(suffix_reuse=True))))
    # bdpt's light-vertex cache (its entry draws) with the visibility cache on its connections
    from restirjax.integrators.bdpt import BDPTStatic

    out.append(("bdpt+lvc+viscache", render.RenderConfig(variant="bdpt", width=RES, height=RES, bdpt=BDPTStatic(lvc="cell"),
                                                         viscache=VisCacheStatic(mode="cv_rr"))))
    return out


_DERIVE = ("fold_in", "split", "key", "PRNGKey", "wrap_key_data", "clone")


def _trace_frame(cfg, monkeypatch):
    """Trace one frame (no run) inside ``record_streams``; key derivations outside rng.py fail."""
    scene = render.prepare(_scene(), cfg)
    accel = build_accel(scene)
    state = render.init_state(cfg, scene)
    params = render.make_params(0, cfg)
    rng_file = Path(rng.__file__).resolve()
    outside = []

    def guard(name, fn):
        def wrapped(*a, **kw):
            caller = Path(sys._getframe(1).f_code.co_filename).resolve()
            if caller != rng_file and "restirjax" in caller.parts:
                outside.append(f"jax.random.{name} from {caller}")
            return fn(*a, **kw)
        return wrapped

    with monkeypatch.context() as m:
        for name in _DERIVE:
            m.setattr(jax.random, name, guard(name, getattr(jax.random, name)))
        with rng.record_streams() as log:
            out = jax.eval_shape(lambda st, p, fi: render._frame(cfg, scene, accel, st, p, fi), state, params,
                                 jnp.uint32(FRAME))
    assert out[1].shape == (RES, RES, 3)
    assert outside == [], outside
    return log


def test_every_variant_draws_only_declared_distinct_keys(monkeypatch):
    used = set()
    union = set()
    for name, cfg in _max_configs():
        log = _trace_frame(cfg, monkeypatch)
        assert log.uses, f"{name}: nothing recorded (trace cache hit?)"
        assert log.raw == [], f"{name}: stage_key called outside a declared stream: stages {log.raw}"
        for s, _, _ in log.uses:
            assert rng.STREAMS.get(s.name) == s, f"{name}: undeclared stream {s}"
        draws = log.draws()
        by_stream = {}
        for sname, j in draws:
            by_stream.setdefault(sname, []).append(j)
        rows = np.concatenate([_key_data(rng.STREAMS[s], idx) for s, idx in sorted(by_stream.items())])
        assert len(rows) == len(draws)
        assert _all_distinct(rows), f"{name}: two draws of one frame share a key"
        used |= log.streams()
        union |= draws
        # the maximum capacities were actually traced
        if cfg.restir is not None and cfg.variant != "pt":  # pt+pool: restir_3d's preset capacities
            assert ("restir.initial.local", rng.RESTIR_LOCAL.capacity - 1) in draws
            if cfg.restir.pool:
                assert ("restir.prepass.local", rng.PREPASS_LOCAL.capacity - 1) in draws
    # between them the variants exercise every declared stream (the pre-pass has no presampled tiles)
    assert used == set(rng.STREAMS) - {"restir.prepass.tile_choice"}
    by_stream = {}
    for sname, j in union:
        by_stream.setdefault(sname, []).append(j)
    assert _all_distinct(np.concatenate([_key_data(rng.STREAMS[s], idx) for s, idx in by_stream.items()]))


def test_a_frame_past_a_stream_capacity_is_refused(monkeypatch):
    """k_pre = 1024 used to reach local draw 1000 = the environment's draw 0; now it cannot trace."""
    cfg = next(c for _, c in _max_configs() if c.restir is not None and c.restir.pool)
    with pytest.raises((rng.StreamError, RestirConfigError), match="capacity|max_k_pre"):
        st = dataclasses.replace(cfg.restir, max_k_pre=rng.PREPASS_LOCAL.capacity + 24)
        _trace_frame(dataclasses.replace(cfg, restir=st), monkeypatch)


def test_no_key_derivation_outside_rng():
    """Source check: only restirjax/rng.py derives keys (the other modules draw from ``rng.key``)."""
    root = Path(rng.__file__).parent
    pat = re.compile(r"\b(fold_in|PRNGKey|random\.key|random\.split|stage_key)\s*\(")
    hits = []
    for p in root.rglob("*.py"):
        if p.name == "rng.py" and p.parent == root:
            continue
        for n, line in enumerate(p.read_text().splitlines(), 1):
            if pat.search(line.split("#")[0]):
                hits.append(f"{p.relative_to(root)}:{n}: {line.strip()}")
    assert hits == [], hits
