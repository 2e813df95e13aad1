"""Deterministic random numbers: one key per (seed, frame, stage), uniforms as explicit arrays.

Each stage draws a fixed, documented number of uniforms per pixel, so changing one stage never shifts
another stage's random numbers.  Same seed + frame + stage -> the same numbers, bit for bit.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

# Stage ids (never renumber: they are part of every cached reference's key).
CAMERA = 0  # 2 per pixel: sub-pixel jitter (box filter)
NEE = 1  # 3 per pixel: light selection, uv on the light
BSDF = 2  # 3 per pixel: direction, lobe choice
RESTIR_TILES = 3  # tile_count * tile_size presampled lights
RESTIR_INITIAL = 4  # per candidate stream: fold_in(candidate index) -> (N, 3..4)
RESTIR_TEMPORAL = 5  # 9 tries x 2 offsets + 1 selection
RESTIR_SPATIAL = 6  # per iteration: start index + per neighbour 1 selection
RESTIR_POOL = 8  # pool reads: slot choice + selection, 2 x k_max per pixel
RESTIR_PREPASS = 9  # pool pre-pass: candidate streams as RESTIR_INITIAL, at the Bayer phase's writers
RESTIR_POOL_INSERT = 10  # Bitterli RIS at insert: 2 selections per writer


def stage_key(seed, frame, stage: int):
    k = jax.random.key(jnp.asarray(seed, jnp.uint32))
    return jax.random.fold_in(jax.random.fold_in(k, jnp.asarray(frame, jnp.uint32)), stage)


def uniforms(seed, frame, stage: int, shape) -> jax.Array:
    """Uniform float32 in [0, 1) of the given shape for (seed, frame, stage)."""
    return jax.random.uniform(stage_key(seed, frame, stage), shape, dtype=jnp.float32)
