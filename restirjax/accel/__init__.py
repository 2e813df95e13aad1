"""Ray queries: one interface (``closest_hit``, ``occluded``), three backends chosen per scene/device.

- ``brute``:  every ray against every triangle (tiny scenes, e.g. Cornell boxes).
- ``bvh``:    host-built binned-SAH BVH (cached on disk) traversed in JAX (the GPU path).
- ``embree``: Embree via embreex behind ``jax.pure_callback`` (the CPU path).

``build_accel(scene, backend="auto")`` picks brute force when ``not scene.features.use_bvh``, else
Embree on CPU and the JAX BVH elsewhere.  ``d`` need not be unit length; ``t`` is in units of |d|.
Hits count only for t_min < t < t_max.
"""
from __future__ import annotations

import jax
import numpy as np

from . import brute, bvh, embree
from .base import Accel, Hit

BACKENDS = ("auto", "brute", "bvh", "embree")

__all__ = ["Accel", "Hit", "BACKENDS", "build_accel", "build_accel_from_tris", "closest_hit", "occluded"]


def _resolve(backend: str, use_bvh: bool) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown accel backend {backend!r}; expected one of {BACKENDS}")
    if backend != "auto":
        return backend
    if not use_bvh:
        return "brute"
    if jax.default_backend() == "cpu" and embree.HAVE_EMBREE:
        return "embree"
    return "bvh"


def build_accel_from_tris(tri_verts, backend: str = "auto", key: str = "", use_bvh: bool | None = None,
                          use_cache: bool = True) -> Accel:
    """Build from raw ``(T, 3, 3)`` triangles (``key``: cache key, e.g. a scene content hash)."""
    tv = np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    if tv.shape[0] == 0:
        raise ValueError("cannot build an accel over zero triangles")
    if use_bvh is None:
        from ..scene.scene import BRUTE_FORCE_MAX_TRIS
        use_bvh = tv.shape[0] > BRUTE_FORCE_MAX_TRIS
    kind = _resolve(backend, use_bvh)
    if kind == "brute":
        return brute.build(tv)
    if kind == "bvh":
        return bvh.build(tv, key=key, use_cache=use_cache)
    return embree.build(tv, key=key)


def build_accel(scene, backend: str = "auto", use_cache: bool = True) -> Accel:
    """Build the ray-query structure for ``scene`` (host side, once per scene)."""
    _resolve(backend, True)  # validate the name before touching the scene
    return build_accel_from_tris(np.asarray(scene.tri_verts), backend=backend, key=scene.content_hash,
                                 use_bvh=bool(scene.features.use_bvh), use_cache=use_cache)


_MODULES = {"brute": brute, "bvh": bvh, "embree": embree}


def _check(o, d, t_min, t_max):
    import jax.numpy as jnp
    o = jnp.asarray(o, jnp.float32)
    d = jnp.asarray(d, jnp.float32)
    n = o.shape[0]
    t_min = jnp.broadcast_to(jnp.asarray(t_min, jnp.float32), (n,))
    t_max = jnp.broadcast_to(jnp.asarray(t_max, jnp.float32), (n,))
    return o, d, t_min, t_max


def closest_hit(accel: Accel, o, d, t_min, t_max) -> Hit:
    """Closest hit with t in (t_min, t_max) per ray; miss: t = inf, tri = -1, b1 = b2 = 0."""
    return _MODULES[accel.kind].closest_hit(accel, *_check(o, d, t_min, t_max))


def occluded(accel: Accel, o, d, t_min, t_max) -> jax.Array:
    """True where any triangle is hit with t in (t_min, t_max)."""
    return _MODULES[accel.kind].occluded(accel, *_check(o, d, t_min, t_max))
