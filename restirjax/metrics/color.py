"""Display transform and sRGB transfer function shared by metrics, FLIP and PNG previews.

Both helpers work on numpy arrays (host side: PNG, FLIP) and on JAX arrays (inside jit), using the
array module of their input.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# IEC 61966-2-1 (sRGB) transfer constants.
_SRGB_LINEAR_KNEE = 0.0031308
_SRGB_SLOPE = 12.92
_SRGB_A = 0.055
_SRGB_GAMMA = 2.4


def _xp(v):
    return jnp if isinstance(v, jax.Array) else np


def display(v, exposure=1.0):
    """Display transform d(v) = clip(exposure * v, 0, 1) (DESIGN.md §7). NaN stays NaN."""
    xp = _xp(v)
    return xp.clip(exposure * v, 0.0, 1.0)


def srgb_encode(v):
    """Linear sRGB -> sRGB-encoded values (IEC 61966-2-1 piecewise transfer).

    Meant for display-range input [0, 1]; values below the knee (including negatives) use the linear
    segment, so the function is finite for every finite input.
    """
    xp = _xp(v)
    if xp is np:
        v = np.asarray(v)
        if not np.issubdtype(v.dtype, np.floating):
            v = v.astype(np.float32)
    lin = _SRGB_SLOPE * v
    powed = (1.0 + _SRGB_A) * xp.power(xp.maximum(v, _SRGB_LINEAR_KNEE), 1.0 / _SRGB_GAMMA) - _SRGB_A
    return xp.where(v <= _SRGB_LINEAR_KNEE, lin, powed).astype(v.dtype)


def srgb_decode(v):
    """sRGB-encoded values -> linear sRGB (inverse of :func:`srgb_encode`)."""
    xp = _xp(v)
    if xp is np:
        v = np.asarray(v)
        if not np.issubdtype(v.dtype, np.floating):
            v = v.astype(np.float32)
    lin = v / _SRGB_SLOPE
    powed = xp.power((xp.maximum(v, _SRGB_SLOPE * _SRGB_LINEAR_KNEE) + _SRGB_A) / (1.0 + _SRGB_A), _SRGB_GAMMA)
    return xp.where(v <= _SRGB_SLOPE * _SRGB_LINEAR_KNEE, lin, powed).astype(v.dtype)
