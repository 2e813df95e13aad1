"""Linear sRGB -> Oklab (Ottosson 2020) in JAX, and the per-pixel Oklab distance ΔE_OK.

Matrices from Ottosson, "A perceptual color space for image processing" (2020), the linear-sRGB
form (restir_reference.md §6). The cube root is sign-preserving (``jnp.cbrt``), so 0 and negative
inputs give finite values.
"""
from __future__ import annotations

import jax.numpy as jnp

from .color import display

# linear sRGB -> LMS (cone response)
_M1 = jnp.array(
    [
        [0.4122214708, 0.5363325363, 0.0514459929],
        [0.2119034982, 0.6806995451, 0.1073969566],
        [0.0883024619, 0.2817188376, 0.6299787005],
    ],
    dtype=jnp.float32,
)
# cube-rooted LMS -> Lab
_M2 = jnp.array(
    [
        [0.2104542553, 0.7936177850, -0.0040720468],
        [1.9779984951, -2.4285922050, 0.4505937099],
        [0.0259040371, 0.7827717662, -0.8086757660],
    ],
    dtype=jnp.float32,
)


def oklab(rgb):
    """Linear sRGB (..., 3) -> Oklab (..., 3) as float32 (L, a, b). White (1,1,1) -> (1, 0, 0)."""
    rgb = jnp.asarray(rgb, dtype=jnp.float32)
    lms = jnp.einsum("ij,...j->...i", _M1, rgb, precision="highest")
    lms_ = jnp.cbrt(lms)
    return jnp.einsum("ij,...j->...i", _M2, lms_, precision="highest")


def delta_e_ok(x, r, exposure=1.0):
    """Per-pixel ΔE_OK = ||oklab(d(x)) - oklab(d(r))||_2 with d(v) = clip(exposure·v, 0, 1).

    x, r: (..., 3) linear HDR images; returns (...,) float32.
    """
    x = jnp.asarray(x, dtype=jnp.float32)
    r = jnp.asarray(r, dtype=jnp.float32)
    diff = oklab(display(x, exposure)) - oklab(display(r, exposure))
    return jnp.sqrt(jnp.sum(diff * diff, axis=-1))
