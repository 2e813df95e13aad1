"""``Accel`` and ``Hit`` pytrees shared by every ray-query backend."""
from __future__ import annotations

import jax

from ..types import pytree_dataclass, static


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
