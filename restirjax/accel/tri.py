"""Watertight ray/triangle intersection (Woop, Benthin, Wald 2013), float32, broadcasting.

The ray is sheared/permuted into a space where it runs along +z from the origin; the triangle's
vertices are transformed the same way and the three 2D edge functions decide the hit.  Each edge
function is evaluated with its two vertices in a canonical (lexicographic) order and negated when
swapped, so two triangles sharing an edge compute exactly opposite values whatever the compiler does
with FMA contraction: a ray can never slip between them.  Rays parallel to a face (det == 0), and
zero-length directions, never hit.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..types import pytree_dataclass


@pytree_dataclass
class RaySpace:
    """Per-ray precomputation: permutation (kx, ky, kz), shear (sx, sy, sz) and origin."""

    ox: jax.Array
    oy: jax.Array
    oz: jax.Array
    kx: jax.Array  # int32 in {0, 1, 2}
    ky: jax.Array
    kz: jax.Array
    sx: jax.Array
    sy: jax.Array
    sz: jax.Array
    valid: jax.Array  # bool: non-zero, finite direction


def _sel(k, x, y, z):
    return jnp.where(k == 0, x, jnp.where(k == 1, y, z))


def ray_space(o, d) -> RaySpace:
    """``o, d: (..., 3)`` -> RaySpace with fields of shape (...)."""
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    ax, ay, az = jnp.abs(dx), jnp.abs(dy), jnp.abs(dz)
    kz = jnp.where((ax >= ay) & (ax >= az), 0, jnp.where(ay >= az, 1, 2)).astype(jnp.int32)
    kx = jnp.where(kz == 2, 0, kz + 1)
    ky = jnp.where(kx == 2, 0, kx + 1)
    dkz = _sel(kz, dx, dy, dz)
    # keep the winding: swap kx and ky when the dominant component is negative
    swap = dkz < 0
    kx, ky = jnp.where(swap, ky, kx), jnp.where(swap, kx, ky)
    valid = (dkz != 0) & jnp.isfinite(dkz)
    safe = jnp.where(valid, dkz, 1.0)
    sz = jnp.where(valid, 1.0 / safe, 0.0)
    sx = jnp.where(valid, _sel(kx, dx, dy, dz) * sz, 0.0)
    sy = jnp.where(valid, _sel(ky, dx, dy, dz) * sz, 0.0)
    return RaySpace(ox=o[..., 0], oy=o[..., 1], oz=o[..., 2], kx=kx, ky=ky, kz=kz,
                    sx=sx, sy=sy, sz=sz, valid=valid)


def _transform(rs: RaySpace, vx, vy, vz):
    px, py, pz = vx - rs.ox, vy - rs.oy, vz - rs.oz
    a_kz = _sel(rs.kz, px, py, pz)
    x = _sel(rs.kx, px, py, pz) - rs.sx * a_kz
    y = _sel(rs.ky, px, py, pz) - rs.sy * a_kz
    return x, y, rs.sz * a_kz


def _edge(px, py, qx, qy):
    """px*qy - py*qx, evaluated in a canonical vertex order (exact antisymmetry)."""
    swap = (px > qx) | ((px == qx) & (py > qy))
    ax, ay = jnp.where(swap, qx, px), jnp.where(swap, qy, py)
    bx, by = jnp.where(swap, px, qx), jnp.where(swap, py, qy)
    e = ax * by - ay * bx
    return jnp.where(swap, -e, e)


def intersect(rs: RaySpace, v0, v1, v2, t_min, t_max):
    """Intersect rays with triangles (all broadcast together).

    ``v0, v1, v2``: tuples (x, y, z) of arrays broadcastable against the ray fields.
    Returns ``(hit, t, b1, b2)``; ``hit`` requires t_min < t < t_max.
    """
    ax_, ay_, az_ = _transform(rs, *v0)
    bx_, by_, bz_ = _transform(rs, *v1)
    cx_, cy_, cz_ = _transform(rs, *v2)
    u = _edge(cx_, cy_, bx_, by_)  # Cx*By - Cy*Bx  (weight of v0)
    v = _edge(ax_, ay_, cx_, cy_)  # Ax*Cy - Ay*Cx  (weight of v1)
    w = _edge(bx_, by_, ax_, ay_)  # Bx*Ay - By*Ax  (weight of v2)
    mixed = ((u < 0) | (v < 0) | (w < 0)) & ((u > 0) | (v > 0) | (w > 0))
    det = u + v + w
    ok = ~mixed & (det != 0) & rs.valid
    inv = 1.0 / jnp.where(ok, det, 1.0)
    t = (u * az_ + v * bz_ + w * cz_) * inv
    hit = ok & (t > t_min) & (t < t_max)
    return hit, t, v * inv, w * inv
