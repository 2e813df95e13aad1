"""Image-quality metrics of DESIGN.md §7 for linear-sRGB HDR images (H, W, 3).

Definitions (x = test, r = reference, d(v) = clip(exposure·v, 0, 1)):
- ``err_pct`` = 100 · mean over pixels of ΔE_OK(d(x), d(r))
- ``art5``    = 100 · fraction of pixels with ΔE_OK > 0.05
- ``rmse``    = sqrt(mean over pixels and channels of (x − r)²), linear HDR, unclamped
- ``relmse``  = mean over pixels and channels of (x − r)² / (r² + 0.01)
- ``psnr``    = 10·log10(1 / mean((d(x) − d(r))²)) dB; ``float('inf')`` for identical display images
- ``flip``    = mean LDR-FLIP (flip-evaluator) of d(x) against d(r); NaN when skipped or non-finite input

All but FLIP run in one jitted function (exposure is traced), so evaluating many images of the same
shape compiles once. Non-finite inputs are not masked: they propagate (NaN metrics) and should be
counted with :func:`nonfinite_count` and reported, never averaged away.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .color import display, srgb_encode
from .oklab import delta_e_ok

ART_THRESHOLD = 0.05  # ΔE_OK above which a pixel counts as an artifact (art5)
RELMSE_EPS = 0.01  # ε in relMSE's denominator (r² + ε), as in tev

METRIC_KEYS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip")


def _scaled_mean_square(e):
    """mean(e²) computed as s²·mean((e/s)²), s = max|e|, so float32 squares do not overflow early."""
    s = jnp.max(jnp.abs(e))
    zero = s == 0  # NaN / Inf in e fall through and propagate (never masked)
    safe = jnp.where(zero, 1.0, s)
    return jnp.where(zero, jnp.float32(0.0), jnp.mean(jnp.square(e / safe)) * s * s)


@jax.jit
def _metrics_core(x, r, exposure):
    de = delta_e_ok(x, r, exposure)
    err_pct = 100.0 * jnp.mean(de)
    art5 = 100.0 * jnp.mean((de > ART_THRESHOLD).astype(jnp.float32))
    diff = x - r
    rmse = jnp.sqrt(_scaled_mean_square(diff))
    # (x-r)/sqrt(r²+ε) with an overflow-safe hypot, then squared
    relmse = _scaled_mean_square(diff / jnp.hypot(r, jnp.float32(math.sqrt(RELMSE_EPS))))
    mse_d = jnp.mean(jnp.square(display(x, exposure) - display(r, exposure)))
    psnr = 10.0 * jnp.log10(1.0 / mse_d)  # inf when mse_d == 0
    return {"err_pct": err_pct, "art5": art5, "rmse": rmse, "relmse": relmse, "psnr": psnr}


def _as_image(a, name):
    a = jnp.asarray(a, dtype=jnp.float32)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {tuple(a.shape)}")
    return a


def flip_ldr(x, r, exposure=1.0, ppd=None):
    """Mean LDR-FLIP of d(x) (test) against d(r) (reference).

    flip-evaluator's LDR mode with ``inputsRGB=True`` (its default) expects sRGB-*encoded* values in
    [0, 1] and linearises them itself, so the display images are sRGB-encoded before the call.
    Returns NaN if either display image has a non-finite value.
    """
    import flip_evaluator

    dx = display(np.asarray(x, dtype=np.float32), exposure)
    dr = display(np.asarray(r, dtype=np.float32), exposure)
    if not (np.isfinite(dx).all() and np.isfinite(dr).all()):
        return float("nan")
    test = np.ascontiguousarray(srgb_encode(dx), dtype=np.float32)
    ref = np.ascontiguousarray(srgb_encode(dr), dtype=np.float32)
    params = {} if ppd is None else {"ppd": float(ppd)}
    _, mean_err, _ = flip_evaluator.evaluate(
        ref, test, "LDR", inputsRGB=True, applyMagma=False, computeMeanError=True, parameters=params
    )
    return float(mean_err)


def compute_metrics(x, r, exposure=1.0, flip=True):
    """All DESIGN.md §7 image metrics of test ``x`` against reference ``r``.

    x, r: linear HDR (H, W, 3), numpy or JAX. Returns ``{err_pct, art5, rmse, relmse, psnr, flip}`` as
    Python floats; ``psnr`` is ``inf`` for identical display images; ``flip`` is NaN when
    ``flip=False``.
    """
    xj = _as_image(x, "x")
    rj = _as_image(r, "r")
    if xj.shape != rj.shape:
        raise ValueError(f"x and r shapes differ: {tuple(xj.shape)} vs {tuple(rj.shape)}")
    exposure = float(exposure)
    core = jax.device_get(_metrics_core(xj, rj, jnp.float32(exposure)))
    out = {k: float(v) for k, v in core.items()}
    out["flip"] = flip_ldr(np.asarray(xj), np.asarray(rj), exposure) if flip else float("nan")
    return {k: out[k] for k in METRIC_KEYS}


def nonfinite_count(x) -> int:
    """Number of non-finite (NaN or ±Inf) *values* (elements, not pixels) in ``x``."""
    a = np.asarray(x)
    if not np.issubdtype(a.dtype, np.floating):
        return 0
    return int(a.size - np.count_nonzero(np.isfinite(a)))
