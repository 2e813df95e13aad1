"""Brute-force ray queries: every ray against every triangle, chunked over rays (tiny scenes)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from .base import Accel, AccelBackend, AccelOptions, Hit, register_backend
from .tri import intersect, ray_space

_ELEMS_PER_CHUNK = 1 << 18  # rays x triangles per chunk


def build(tri_verts, options: AccelOptions | None = None) -> Accel:
    tv = jnp.asarray(tri_verts, dtype=jnp.float32).reshape(-1, 9)
    opts = (options or AccelOptions()).resolved("brute")
    return Accel(tris=tv, kind="brute", n_tris=int(tv.shape[0]), options=opts)


def _chunked(fn, n_tris, o, d, t_min, t_max):
    n = o.shape[0]
    c = max(1, min(n, _ELEMS_PER_CHUNK // max(n_tris, 1), 8192))
    n_pad = -(-n // c) * c
    pad = n_pad - n

    def p(a, fill):
        if pad == 0:
            return a
        return jnp.concatenate([a, jnp.full((pad,) + a.shape[1:], fill, a.dtype)])

    xs = (p(o, 0.0).reshape(-1, c, 3), p(d, 0.0).reshape(-1, c, 3),
          p(t_min, 0.0).reshape(-1, c), p(t_max, 0.0).reshape(-1, c))
    out = lax.map(lambda x: fn(*x), xs)
    return jax.tree.map(lambda a: a.reshape((n_pad,) + a.shape[2:])[:n], out)


def _all_hits(accel, o, d, t_min, t_max):
    tv = accel.tris
    rs = ray_space(o[:, None, :], d[:, None, :])
    v = [tuple(tv[None, :, 3 * k + j] for j in range(3)) for k in range(3)]
    return intersect(rs, *v, t_min[:, None], t_max[:, None])


def closest_hit(accel: Accel, o, d, t_min, t_max) -> Hit:
    def fn(o, d, t0, t1):
        hit, t, b1, b2 = _all_hits(accel, o, d, t0, t1)
        tt = jnp.where(hit, t, jnp.inf)
        i = jnp.argmin(tt, axis=1).astype(jnp.int32)
        pick = lambda a: jnp.take_along_axis(a, i[:, None], axis=1)[:, 0]  # noqa: E731
        any_hit = pick(hit)
        return Hit(t=jnp.where(any_hit, pick(tt), jnp.inf), tri=jnp.where(any_hit, i, -1),
                   b1=jnp.where(any_hit, pick(b1), 0.0), b2=jnp.where(any_hit, pick(b2), 0.0))

    return _chunked(fn, accel.n_tris, o, d, t_min, t_max)


def occluded(accel: Accel, o, d, t_min, t_max):
    def fn(o, d, t0, t1):
        return jnp.any(_all_hits(accel, o, d, t0, t1)[0], axis=1)

    return _chunked(fn, accel.n_tris, o, d, t_min, t_max)


@register_backend
class BruteBackend(AccelBackend):
    """Every ray against every triangle (tiny scenes); pure JAX, runs everywhere."""

    name = "brute"
    description = "brute force: every ray against every triangle (tiny scenes)"

    @classmethod
    def build(cls, tri_verts, options: AccelOptions, key: str = "", use_cache: bool = True) -> Accel:
        return build(tri_verts, options)

    closest_hit = staticmethod(closest_hit)
    occluded = staticmethod(occluded)
