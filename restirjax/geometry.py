"""Low-level ray geometry shared by every integrator: ray origins off a surface and shadow-ray extents.

This module sits below ``rayquery``, ``integrators`` and ``restir`` (it imports only ``sampling``), so
the integrators and the ReSTIR modules build their rays from one definition without importing each
other.
"""
from __future__ import annotations

import jax.numpy as jnp

from .sampling import dot, safe_div


def offset_origin(scene, x, n, w):
    """Ray origin pushed off the surface along the side of n that w leaves from."""
    s = jnp.where(dot(n, w) >= 0, 1.0, -1.0)[:, None]
    return x + s * n * scene.eps


def shadow_t_max(scene, dist):
    """End of a shadow ray aimed from an offset origin at a point ``dist`` away (inf stays inf; ``shadow_ray``).

    Aimed at the point, the ray meets the point's own surface only at ``dist``; stopping at
    ``(dist - eps)(1 - 1e-4)`` stays short of it.
    """
    return jnp.where(jnp.isfinite(dist), jnp.maximum(dist - scene.eps, 0.0) * (1.0 - 1e-4), jnp.inf)


def shadow_ray(scene, x, n, wi, dist):
    """The shadow ray from surface point ``x`` (normal ``n``) to the point ``dist`` along ``wi`` (inf: a light at
    infinity).  Returns (origin, direction, t_max).

    The origin is offset off the surface (``offset_origin``) and the ray is **aimed from the offset origin at the
    point** ``x + dist wi``, stopping ``shadow_t_max`` short of it.  Keeping ``wi`` from the un-offset ``x`` instead
    misses the point sideways and crosses the target surface's plane at ``dist - eps |n.n_l| / cos_l`` (cos_l: the
    target's cosine).  That is inside ``t_max`` whenever ``eps |n.n_l| / cos_l > eps + 1e-4 (dist - eps)``: at
    grazing angles, and at most angles for a target nearer than about 0.1 ``scene.scale``, so a small light near
    the receivers occluded itself (pt's NEE 29 % low in tests/test_bdpt.py's near-ceiling scene).  Aimed
    at the point, the ray meets the target's plane only at the point itself.  Where the point lies within ``eps`` of
    x's own tangent plane the aimed ray would cross x's surface; there, and for infinite ``dist``, the ray keeps
    ``wi``."""
    o = offset_origin(scene, x, n, wi)
    fin = jnp.isfinite(dist)
    v = x + wi * jnp.where(fin, dist, 0.0)[..., None] - o
    reach = jnp.sqrt(dot(v, v))
    w = v * safe_div(1.0, reach)[..., None]
    aim = fin & (reach > 0) & (dot(n, w) * dot(n, wi) > 0)
    d = jnp.where(aim[..., None], w, wi)
    return o, d, shadow_t_max(scene, jnp.where(aim, reach, dist))


__all__ = ["offset_origin", "shadow_ray", "shadow_t_max"]
