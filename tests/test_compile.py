"""Compile-once: traced params (seed, frame index) never recompile ``frame``; a new static config does."""
from __future__ import annotations

import jax.numpy as jnp

from restirjax.accel import build_accel
from restirjax.render import RenderConfig, frame, init_state, make_params
from restirjax.scene import load_scene


def test_frame_compiles_once_per_static_config():
    scene = load_scene("cornell_1al")
    accel = build_accel(scene)
    cfg = RenderConfig(sampler="power", width=8, height=8)
    st = init_state(cfg, scene)
    frame(cfg, scene, accel, st, make_params(0), jnp.uint32(0))
    n0 = frame._cache_size()
    for seed in (1, 2, 3):
        for fi in (0, 5, 1000):
            frame(cfg, scene, accel, st, make_params(seed), jnp.uint32(fi))
    assert frame._cache_size() == n0
    frame(RenderConfig(sampler="uniform", width=8, height=8), scene, accel, st, make_params(0), jnp.uint32(0))
    assert frame._cache_size() == n0 + 1
