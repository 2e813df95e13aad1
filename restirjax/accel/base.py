"""``Accel``, ``Hit``, ``AccelOptions`` and the backend registry shared by every ray-query backend.

A backend is a registered type (``register_backend``): a subclass of ``AccelBackend`` with a unique
``name`` that builds an ``Accel`` from triangles and answers ``closest_hit`` / ``occluded`` on it.
``restirjax.accel`` dispatches on ``Accel.kind`` through ``BACKEND_REGISTRY``; adding a backend is one
module with one registered class (and an import in ``restirjax/accel/__init__.py``).
"""
from __future__ import annotations

import dataclasses
import os
from typing import ClassVar

import jax

from ..types import pytree_dataclass, static


class AccelUnavailableError(ValueError):
    """An explicitly chosen backend cannot be used here; the message names the backend and the fix."""


@dataclasses.dataclass(frozen=True)
class AccelOptions:
    """Static build/traversal options of a ray-query structure (hashable; part of the compiled program).

    ``backend``: ``auto`` or a registered backend name.  ``bvh_compact``: the JAX BVH compacts its live
    rays into ever smaller loops as they finish (large batches only; off: ~4x faster GPU compiles for
    ~2x slower ray queries, bench/RESULTS.md).  ``embree_threads``: Python threads per Embree query
    batch (0 = auto: ``min(2, cores this process may use)``).

    Tuning of the compaction (benchmarks and tests; every value gives bit-identical hits):
    ``bvh_compact_min_batch`` (batches at least this large compact), ``bvh_compact_factor`` (each level
    holds 1/factor of the previous level's lanes), ``bvh_compact_min_lanes`` (the last level's size).
    """

    backend: str = "auto"
    bvh_compact: bool = True
    embree_threads: int = 0
    bvh_compact_min_batch: int = 1 << 17
    bvh_compact_factor: int = 4
    bvh_compact_min_lanes: int = 1 << 13

    def __post_init__(self):
        if not isinstance(self.backend, str):
            raise ValueError(f"accel backend={self.backend!r} must be a string")
        if not isinstance(self.bvh_compact, bool):
            raise ValueError(f"accel.bvh_compact={self.bvh_compact!r} must be true or false")
        if not isinstance(self.embree_threads, int) or isinstance(self.embree_threads, bool) \
                or not 0 <= self.embree_threads <= 256:
            raise ValueError(f"accel.embree_threads={self.embree_threads!r} must be an integer in [0, 256] (0: auto)")
        for k, lo in (("bvh_compact_min_batch", 1), ("bvh_compact_factor", 2), ("bvh_compact_min_lanes", 1)):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ValueError(f"accel.{k}={v!r} must be an integer >= {lo}")

    def resolved(self, backend: str) -> AccelOptions:
        """These options as used by ``backend`` (a concrete name): auto values filled in."""
        return dataclasses.replace(self, backend=backend, embree_threads=resolve_embree_threads(self.embree_threads))


def resolve_embree_threads(n: int) -> int:
    """``n`` threads, or for 0 (auto) ``min(2, cores this process may use)``."""
    if n > 0:
        return int(n)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


@pytree_dataclass
class Hit:
    """Closest hit per ray: ``t`` (inf on miss), ``tri`` (scene triangle id, -1 on miss) and the
    barycentrics of v1 and v2 (point = (1-b1-b2)*v0 + b1*v1 + b2*v2; 0 on miss)."""

    t: jax.Array
    tri: jax.Array
    b1: jax.Array
    b2: jax.Array


@pytree_dataclass
class Accel:
    """Ray-query structure for one scene.  Array fields unused by a backend are None.

    brute:  ``tris`` (T, 9) in scene order.
    bvh:    ``tris`` (T, 9) in BVH leaf order, ``prim_id`` (T,) scene id of each, ``nodes_f`` (Nn, 12)
            child boxes [left lo, left hi, right lo, right hi] of inner nodes, ``nodes_i`` (Nn, 2)
            [right child, 0] for inner nodes, [first prim, count] for leaves; left child = i + 1.
    embree: nothing traced; ``embree_id`` names the Embree scene in the module registry.

    ``options``: the (resolved) ``AccelOptions`` it was built with; traversal reads them from here
    (static: never from the environment).
    """

    tris: jax.Array | None = None
    prim_id: jax.Array | None = None
    nodes_f: jax.Array | None = None
    nodes_i: jax.Array | None = None
    kind: str = static("brute")
    n_tris: int = static(0)
    stack_size: int = static(0)
    leaf_size: int = static(4)
    embree_id: int = static(-1)
    options: AccelOptions = static(AccelOptions())


class AccelBackend:
    """A ray-query backend (registered with ``register_backend``; never instantiated).

    ``build(tri_verts (T, 3, 3), options, key, use_cache) -> Accel`` runs on the host once per scene;
    ``closest_hit`` / ``occluded`` ``(accel, o (N, 3), d (N, 3), t_min (N,), t_max (N,))`` are traced
    inside jit.  ``available()`` says whether it can run in this process; ``why_unavailable()`` is then
    a sentence naming the problem and the fix.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""

    @classmethod
    def available(cls) -> bool:
        return True

    @classmethod
    def why_unavailable(cls) -> str | None:
        """None when available, else what failed and how to fix it."""
        return None

    # Each registered backend also defines ``build``, ``closest_hit`` and ``occluded`` (checked by
    # ``register_backend``).


BACKEND_REGISTRY: dict[str, type[AccelBackend]] = {}


def register_backend(cls: type[AccelBackend]) -> type[AccelBackend]:
    """Class decorator: add ``cls`` to ``BACKEND_REGISTRY`` under ``cls.name``."""
    if not cls.name or cls.name == "auto":
        raise ValueError(f"backend class {cls.__name__} needs a name other than 'auto'")
    missing = [m for m in ("build", "closest_hit", "occluded") if not callable(getattr(cls, m, None))]
    if missing:
        raise TypeError(f"accel backend {cls.name!r} does not define {missing} (the AccelBackend interface)")
    old = BACKEND_REGISTRY.get(cls.name)
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"accel backend {cls.name!r} is registered twice")
    BACKEND_REGISTRY[cls.name] = cls
    return cls
