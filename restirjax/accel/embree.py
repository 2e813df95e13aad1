"""Embree (via embreex) behind ``jax.pure_callback``: the CPU path for large scenes.

Embree scenes live in a module-level registry keyed by an int id (the Accel's static ``embree_id``).
embreex's ``run`` traces one batch serially but releases the GIL, so a batch is split over
``accel.options.embree_threads`` Python threads (a static option, resolved at build: 0 = auto =
min(2, cores this process may use)).  embreex has no tnear argument: t_min is applied by moving the origin to
o + t_min*d and tracing (0, t_max - t_min).  Embree's (u, v) are the barycentrics of v1 and v2, and its
primID is the index into the triangle array it was given (the scene's order).
"""
from __future__ import annotations

import concurrent.futures
import hashlib
import threading

import jax
import jax.numpy as jnp
import numpy as np

from .base import (Accel, AccelBackend, AccelOptions, AccelUnavailableError, Hit, register_backend,
                   resolve_embree_threads)

try:
    from embreex import mesh_construction as _mc
    from embreex import rtcore_scene as _rs
    HAVE_EMBREE = True
    IMPORT_ERROR = ""
except Exception as _e:  # noqa: BLE001 - optional dependency
    HAVE_EMBREE = False
    IMPORT_ERROR = f"{type(_e).__name__}: {_e}"

_MIN_SPLIT = 4096  # below this many rays, one thread

_registry: dict[int, tuple] = {}
_by_key: dict[str, int] = {}
_lock = threading.Lock()
_pools: dict[int, concurrent.futures.ThreadPoolExecutor] = {}  # one pool per thread count


def _get_pool(threads: int):
    with _lock:
        if threads not in _pools:
            _pools[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="embree")
        return _pools[threads]


FIX = "install it with `pip install embreex`"


def unavailable_reason() -> str | None:
    """None when embreex imported, else what failed."""
    if HAVE_EMBREE:
        return None
    return f"the embreex package failed to import ({IMPORT_ERROR or 'HAVE_EMBREE is False'})"


def why_unavailable() -> str | None:
    """None when embreex imported, else the failure and the fix."""
    if HAVE_EMBREE:
        return None
    return f"accel=embree: {unavailable_reason()}; {FIX} or choose accel=bvh"


def build(tri_verts, key: str = "", options: AccelOptions | None = None) -> Accel:
    if not HAVE_EMBREE:
        raise AccelUnavailableError(why_unavailable())
    opts = (options or AccelOptions()).resolved("embree")
    tv = np.ascontiguousarray(np.asarray(tri_verts, np.float32).reshape(-1, 3, 3))
    key = (key or "") + ":" + hashlib.sha256(tv.tobytes()).hexdigest()[:16]
    with _lock:
        if key not in _by_key:
            scene = _rs.EmbreeScene(robust=True)  # RTC_SCENE_FLAG_ROBUST: watertight
            mesh = _mc.TriangleMesh(scene, tv)
            # embreex commits (builds Embree's BVH) on the first run: do it now, on one thread, so that
            # the threaded queries never race to commit
            scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))
            eid = len(_registry)
            _registry[eid] = (scene, mesh, tv.shape[0])
            _by_key[key] = eid
        eid = _by_key[key]
    return Accel(kind="embree", n_tris=int(tv.shape[0]), embree_id=eid, options=opts)


def scene_of(eid: int):
    """The raw ``EmbreeScene`` (for benchmarks against direct embreex calls)."""
    return _registry[eid][0]


def _prep(o, d, t_min, t_max):
    """Host arrays for embreex: origin moved to o + t_min*d, tfar = t_max - t_min; dead rays masked."""
    o = np.asarray(o, np.float32).reshape(-1, 3)
    d = np.asarray(d, np.float32).reshape(-1, 3)
    t0 = np.asarray(t_min, np.float32).reshape(-1)
    dist = np.asarray(t_max, np.float32).reshape(-1) - t0
    shifted = bool(t0.any())
    if shifted:
        o = o + t0[:, None] * d
    dead = ~(dist > 0) | ~(np.einsum("ij,ij->i", d, d) > 0)  # empty interval, zero or NaN direction
    if dead.any():
        d = d.copy()
        d[dead] = 1.0
        dist[dead] = 1e-30
    else:
        dead = None
    return np.ascontiguousarray(o), np.ascontiguousarray(d), dist, (t0 if shifted else None), dead


def _split_run(fn, n, threads, *arrays):
    if n < _MIN_SPLIT or threads <= 1:
        return [fn(*arrays)]
    bounds = np.linspace(0, n, threads + 1).astype(int)
    futs = [_get_pool(threads).submit(fn, *[a[b0:b1] for a in arrays]) for b0, b1 in zip(bounds[:-1], bounds[1:])]
    return [f.result() for f in futs]


def _closest_host(eid, threads, o, d, t_min, t_max):
    scene = _registry[int(eid)][0]
    shape = np.shape(t_min)
    oo, dd, dist, t0, dead = _prep(o, d, t_min, t_max)

    def run(a, b, c):
        r = scene.run(a, b, dists=c, output=1)
        return r["primID"], r["tfar"], r["u"], r["v"]

    parts = _split_run(run, oo.shape[0], threads, oo, dd, dist)
    if len(parts) == 1:
        tri, t, b1, b2 = parts[0]
    else:
        tri, t, b1, b2 = (np.concatenate(x) for x in zip(*parts))
    # on a miss embreex leaves primID = -1, u = v = 0 and tfar = the input tfar
    miss = tri < 0
    if dead is not None:
        miss |= dead
        tri[dead] = -1
        b1[dead] = 0.0
        b2[dead] = 0.0
    t = np.where(miss, np.float32(np.inf), t if t0 is None else t + t0)
    return (t.reshape(shape), tri.astype(np.int32, copy=False).reshape(shape),
            b1.reshape(shape), b2.reshape(shape))


def _occluded_host(eid, threads, o, d, t_min, t_max):
    scene = _registry[int(eid)][0]
    shape = np.shape(t_min)
    oo, dd, dist, _, dead = _prep(o, d, t_min, t_max)
    parts = _split_run(lambda a, b, c: scene.run(a, b, dists=c, query="OCCLUDED"), oo.shape[0], threads, oo, dd, dist)
    occ = (parts[0] if len(parts) == 1 else np.concatenate(parts)) != -1
    if dead is not None:
        occ &= ~dead
    return occ.reshape(shape)


def closest_hit(accel: Accel, o, d, t_min, t_max) -> Hit:
    shape = t_min.shape
    out = (jax.ShapeDtypeStruct(shape, jnp.float32), jax.ShapeDtypeStruct(shape, jnp.int32),
           jax.ShapeDtypeStruct(shape, jnp.float32), jax.ShapeDtypeStruct(shape, jnp.float32))
    eid, threads = accel.embree_id, resolve_embree_threads(accel.options.embree_threads)
    t, tri, b1, b2 = jax.pure_callback(lambda *a: _closest_host(eid, threads, *a), out, o, d, t_min, t_max,
                                       vmap_method="broadcast_all")
    return Hit(t=t, tri=tri, b1=b1, b2=b2)


def occluded(accel: Accel, o, d, t_min, t_max):
    eid, threads = accel.embree_id, resolve_embree_threads(accel.options.embree_threads)
    return jax.pure_callback(lambda *a: _occluded_host(eid, threads, *a), jax.ShapeDtypeStruct(t_min.shape, jnp.bool_),
                             o, d, t_min, t_max, vmap_method="broadcast_all")


@register_backend
class EmbreeBackend(AccelBackend):
    """Embree through embreex behind ``jax.pure_callback``: the CPU path (needs the embreex package)."""

    name = "embree"
    description = "Embree via embreex behind jax.pure_callback (the CPU path)"

    @classmethod
    def available(cls) -> bool:
        return HAVE_EMBREE  # read at call time (tests monkeypatch the module flag)

    @classmethod
    def why_unavailable(cls) -> str | None:
        return why_unavailable()

    @classmethod
    def build(cls, tri_verts, options: AccelOptions, key: str = "", use_cache: bool = True) -> Accel:
        return build(tri_verts, key=key, options=options)

    closest_hit = staticmethod(closest_hit)
    occluded = staticmethod(occluded)
