"""Ray queries: one interface (``closest_hit``, ``occluded``), backends as registered types.

- ``brute``:  every ray against every triangle (tiny scenes, e.g. Cornell boxes).
- ``bvh``:    host-built binned-SAH BVH (cached on disk) traversed in JAX (the GPU path).
- ``embree``: Embree via embreex behind ``jax.pure_callback`` (the CPU path).
- ``pallas``: the same BVH traversed by a Pallas (Triton) kernel (the NVIDIA GPU path; elsewhere it runs
  in Pallas interpret mode, for tests only).

Each backend is a subclass of ``AccelBackend`` registered in ``BACKEND_REGISTRY`` (name -> class with
``build``, ``closest_hit``, ``occluded``, ``available`` and ``why_unavailable``).  Integrators never call
these queries themselves: they go through ``restirjax.rayquery``.

``build_accel(scene, backend="auto", options=None)`` picks the Pallas kernel on NVIDIA GPUs for every scene
(``AUTO_PALLAS``; 11-19x the JAX BVH's rays/s on an H100, 0 mismatches; on the 32-triangle Cornell boxes 4-6x
brute force's frame rate at 1080p: bench/RESULTS.md); elsewhere brute force when ``not scene.features.use_bvh``,
else Embree on CPU and the JAX BVH on other accelerators (ROCm, TPU); ``auto`` on a CPU
without embreex warns (``AccelFallbackWarning``) that the much slower JAX BVH is used.  A backend chosen by name that cannot run raises ``AccelUnavailableError`` naming the
backend and the fix.  Static options (``AccelOptions``: BVH ray compaction, Embree threads) travel in
the ``Accel`` and are what its traversal reads; ``accel_info(accel)`` reports the backend and options
actually used, for a results row.
``d`` need not be unit length; ``t`` is in units of |d|.  Hits count only for t_min < t < t_max.
"""
from __future__ import annotations

import dataclasses
import warnings

import jax
import numpy as np

from . import brute, bvh, embree, pallas  # noqa: F401 - importing a backend module registers it
from .base import (BACKEND_REGISTRY, Accel, AccelBackend, AccelOptions, AccelUnavailableError, Hit,
                   register_backend, resolve_embree_threads)

BACKENDS = ("auto",) + tuple(BACKEND_REGISTRY)  # ("auto", "brute", "bvh", "embree", "pallas")
# ``auto`` picks the Pallas kernel on NVIDIA GPUs: compiled, checked against the JAX BVH (0 mismatches on 262,144
# rays of each set) and timed on an H100 and an H200 (2026-12-15, bench/RESULTS.md); since 2026-12-22 for small
# scenes too (every variant 1.6-6.2x brute force's frame rate on the Cornell boxes, H100, 1080p).  False: the JAX
# BVH there (brute force for small scenes).
AUTO_PALLAS = True

__all__ = ["Accel", "AccelBackend", "AccelFallbackWarning", "AccelOptions", "AccelUnavailableError", "BACKENDS",
           "BACKEND_REGISTRY", "Hit", "accel_info", "build_accel", "build_accel_from_tris", "closest_hit",
           "get_backend", "occluded", "register_backend", "resolve_backend", "resolve_embree_threads"]


class AccelFallbackWarning(UserWarning):
    """``backend="auto"`` chose a slower backend than the device's usual one (e.g. no embreex on CPU)."""


def get_backend(name: str) -> type[AccelBackend]:
    """The registered backend class called ``name``."""
    try:
        return BACKEND_REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown accel backend {name!r}; expected one of {BACKENDS}") from None


def _check_name(backend: str) -> None:
    if backend != "auto" and backend not in BACKEND_REGISTRY:
        raise ValueError(f"unknown accel backend {backend!r}; expected one of {BACKENDS}")


def resolve_backend(backend: str, use_bvh: bool = True, warn: bool = True) -> str:
    """The concrete backend name for ``backend`` (``auto``: by scene size and device).

    An explicitly named backend that cannot run raises ``AccelUnavailableError`` (with the fix);
    ``auto`` never fails: on a CPU without embreex it warns and uses the JAX BVH.
    """
    _check_name(backend)
    if backend != "auto":
        cls = BACKEND_REGISTRY[backend]
        if not cls.available():
            raise AccelUnavailableError(cls.why_unavailable() or f"accel={backend}: not available here")
        return backend
    if AUTO_PALLAS and jax.default_backend() != "cpu" and pallas.on_nvidia_gpu():
        return "pallas"  # small scenes too: 4-6x brute force on the Cornell boxes at 1080p (AUTO_PALLAS)
    if not use_bvh:
        return "brute"
    if jax.default_backend() == "cpu":
        emb = BACKEND_REGISTRY["embree"]
        if emb.available():
            return "embree"
        if warn:
            warnings.warn(f"accel=auto on CPU: {embree.unavailable_reason()}, so the pure-JAX BVH (accel=bvh) is "
                          f"used, 50-100x slower than Embree on a CPU; {embree.FIX} for the fast CPU path",
                          AccelFallbackWarning, stacklevel=3)
        return "bvh"
    return "bvh"


def _merge(backend: str, options: AccelOptions | None) -> AccelOptions:
    """One ``AccelOptions`` from the ``backend`` argument and ``options`` (they must not disagree)."""
    _check_name(backend)
    if options is None:
        return AccelOptions(backend=backend)
    if not isinstance(options, AccelOptions):
        raise TypeError(f"options must be an AccelOptions, not {type(options).__name__}")
    _check_name(options.backend)
    if backend != "auto" and options.backend not in ("auto", backend):
        raise ValueError(f"build_accel(backend={backend!r}) disagrees with options.backend={options.backend!r}")
    if backend != "auto":
        options = dataclasses.replace(options, backend=backend)
    return options


def build_accel_from_tris(tri_verts, backend: str = "auto", key: str = "", use_bvh: bool | None = None,
                          use_cache: bool = True, options: AccelOptions | None = None) -> Accel:
    """Build from raw ``(T, 3, 3)`` triangles (``key``: cache key, e.g. a scene content hash)."""
    opts = _merge(backend, options)
    tv = np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    if tv.shape[0] == 0:
        raise ValueError("cannot build an accel over zero triangles")
    if use_bvh is None:
        from ..scene.scene import BRUTE_FORCE_MAX_TRIS
        use_bvh = tv.shape[0] > BRUTE_FORCE_MAX_TRIS
    kind = resolve_backend(opts.backend, use_bvh)
    return BACKEND_REGISTRY[kind].build(tv, opts, key=key, use_cache=use_cache)


def build_accel(scene, backend: str = "auto", options: AccelOptions | None = None, use_cache: bool = True) -> Accel:
    """Build the ray-query structure for ``scene`` (host side, once per scene).

    ``backend`` (or ``options.backend``): ``auto`` or a name in ``BACKEND_REGISTRY``; ``options``: the
    static ``AccelOptions`` (default ``AccelOptions()``); the result carries them, resolved.
    """
    opts = _merge(backend, options)  # validate the names before touching the scene
    return build_accel_from_tris(np.asarray(scene.tri_verts), key=scene.content_hash,
                                 use_bvh=bool(scene.features.use_bvh), use_cache=use_cache, options=opts)


def accel_info(accel: Accel) -> dict:
    """Plain values describing the backend that runs and its options (after ``auto`` resolution), for a
    results row: ``{"accel_backend": str, "accel.bvh_compact": bool, "accel.embree_threads": int}``."""
    o = accel.options
    return {"accel_backend": str(accel.kind), "accel.bvh_compact": bool(o.bvh_compact),
            "accel.embree_threads": int(resolve_embree_threads(o.embree_threads))}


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
    return get_backend(accel.kind).closest_hit(accel, *_check(o, d, t_min, t_max))


def occluded(accel: Accel, o, d, t_min, t_max) -> jax.Array:
    """True where any triangle is hit with t in (t_min, t_max)."""
    return get_backend(accel.kind).occluded(accel, *_check(o, d, t_min, t_max))
