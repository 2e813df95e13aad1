"""The ReSTIR application bridge (RTXDI's ``RAB_*``): surfaces, the target function, visibility.

``Surface`` is the per-pixel shading context a reservoir is evaluated at.  ``evaluate`` maps a light
sample (light, uv) to its unshadowed contribution ``F = L f cos / pdf_omega`` at a surface; the target
is ``p_hat = lum(F)`` (RTXDI's target in (light, uv) space, restir_reference.md §0).  The final
estimate of a reservoir is ``W * F * V``.  Every evaluation re-runs the light's own uv mapping at the
consuming surface, so the solid-angle pdf is always the consumer's.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import rayquery
from ..bsdf import bsdf_eval
from ..lights.lights import LIGHT_TYPES, sample_li
from ..sampling import dot, luminance, safe_div
from ..types import pytree_dataclass


@pytree_dataclass
class Surface:
    hit: jax.Array  # (N,) bool
    x: jax.Array  # (N, 3)
    n: jax.Array  # (N, 3) shading normal facing the viewer
    wo: jax.Array  # (N, 3)
    mat: jax.Array  # (N,) int32
    depth: jax.Array  # (N,) distance to the camera (inf on miss)


def empty_surface(n: int) -> Surface:
    """``n`` miss surfaces (no hit, depth inf): the state before any frame, empty pool slots."""
    z3 = jnp.zeros((n, 3), jnp.float32)
    return Surface(hit=jnp.zeros((n,), bool), x=z3, n=z3, wo=z3, mat=jnp.zeros((n,), jnp.int32),
                   depth=jnp.full((n,), jnp.inf, jnp.float32))


def surface_of(g) -> Surface:
    return Surface(hit=g.hit, x=g.x, n=g.n, wo=g.wo, mat=g.mat, depth=g.depth)


def take(s: Surface, idx) -> Surface:
    """Surfaces of other pixels (flat indices, clipped in range)."""
    n = s.hit.shape[0]
    i = jnp.clip(idx, 0, n - 1)
    return jax.tree.map(lambda a: a[i], s)


def evaluate(scene, s: Surface, light, uv, types=LIGHT_TYPES):
    """Unshadowed contribution F (N,3), target p_hat (N,), the LiSample, and liveness (F > 0).

    ``types``: the light types ``light`` may be (static; restricts the traced branches)."""
    ls = sample_li(scene, jnp.where(light >= 0, light, 0), s.x, uv, types)
    cos_x = dot(s.n, ls.wi)
    fs = bsdf_eval(scene, s.mat, s.n, s.wo, ls.wi)
    F = ls.L * fs * safe_div(jnp.maximum(cos_x, 0.0), ls.pdf)[:, None]
    live = s.hit & (light >= 0) & ls.valid & (cos_x > 0)
    F = jnp.where(live[:, None] & jnp.isfinite(F), F, 0.0)
    p_hat = luminance(F)
    return F, p_hat, ls, live & (p_hat > 0)


def visible(scene, accel, s: Surface, ls, live):
    """Shadow-ray visibility from surface s towards the light sample (RTXDI's
    ``RAB_GetConservativeVisibility``), through ``rayquery.shadow``: only live lanes are traced.
    Returns (visible (N,) bool, rays traced (int32))."""
    return rayquery.shadow(accel, scene, s.x, s.n, ls.wi, ls.dist, live)
