"""Pure-JAX BVH traversal: batched ``lax.while_loop`` over the rays, per-ray static-depth stack.

Each step every live ray handles one node: an inner node tests both child boxes (stored in the
parent) and descends into the nearer hit child, pushing the farther one; a leaf tests its (at most
``leaf_size``) triangles and pops.  The push is written before the pop (they never both happen in one
step, and the slot above the top of stack is free), which keeps XLA from copying the stack.  Occlusion
uses the same loop and stops a ray at its first hit.  Large batches compact their live rays into
ever smaller loops as rays finish (``compaction_levels``), so the slowest rays do not keep every lane
busy.  Compaction is a static option of the accel (``AccelOptions.bvh_compact`` and its tuning fields,
read from ``accel.options``), never an environment switch.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .base import Accel, AccelBackend, AccelOptions, Hit, register_backend
from .bvh_build import cached_build
from .tri import intersect, ray_space

_BOX_EPS = 4e-7  # relative widening of t_far (Ize 2013: 1 + 2 gamma_3)
_INV_MIN = 1e-30


def build(tri_verts, key: str = "", leaf_size: int = 4, use_cache: bool = True,
          options: AccelOptions | None = None) -> Accel:
    b = cached_build(np.asarray(tri_verts, np.float32), key=key, leaf_size=leaf_size, use_cache=use_cache)
    return Accel(
        tris=jnp.asarray(b["tris"], dtype=jnp.float32),
        prim_id=jnp.asarray(b["prim_id"], dtype=jnp.int32),
        nodes_f=jnp.asarray(b["nodes_f"], dtype=jnp.float32),
        nodes_i=jnp.asarray(b["nodes_i"], dtype=jnp.int32),
        kind="bvh",
        n_tris=int(b["prim_id"].shape[0]),
        stack_size=max(1, int(b["max_depth"])),
        leaf_size=int(b["leaf_size"]),
        options=(options or AccelOptions()).resolved("bvh"),
    )


def _safe_inv(x):
    small = jnp.abs(x) < _INV_MIN
    return jnp.where(small, 1.0 / _INV_MIN, 1.0 / jnp.where(small, 1.0, x))


def _slab(ox, oy, oz, ix, iy, iz, f, base, t_lo, t_hi):
    """Box (f[:, base:base+6]) vs ray; returns (hit, entry t)."""
    tx0 = (f[:, base + 0] - ox) * ix
    tx1 = (f[:, base + 3] - ox) * ix
    ty0 = (f[:, base + 1] - oy) * iy
    ty1 = (f[:, base + 4] - oy) * iy
    tz0 = (f[:, base + 2] - oz) * iz
    tz1 = (f[:, base + 5] - oz) * iz
    tn = jnp.maximum(jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1)),
                     jnp.maximum(jnp.minimum(tz0, tz1), t_lo))
    tf = jnp.minimum(jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1)), jnp.maximum(tz0, tz1))
    tf = jnp.minimum(tf + jnp.abs(tf) * _BOX_EPS, t_hi)
    return tn <= tf, tn


def compaction_levels(n: int, options: AccelOptions | None = None) -> list[int]:
    """Static lane counts of the traversal's loops: ``[n]`` for small batches (or compaction off,
    ``options.bvh_compact = False``), else ``n, n/4, ...`` (``options``: default ``AccelOptions()``).

    Batches of at least ``bvh_compact_min_batch`` rays compact (default 2^17): each level holds
    1/``bvh_compact_factor`` of the previous level's lanes, down to ``bvh_compact_min_lanes``.  Turning
    compaction off gives ~4x faster compiles on a GPU (Sponza frame: 23 s -> 6 s on an H100) for ~2x
    slower ray queries (bench/RESULTS.md).

    Rays finish after very different step counts (a prototype on an H100: mean 32, max 418), so a
    single batched loop keeps every lane busy until the slowest ray is done.  Each level runs while
    more rays are live than the next level holds, then the live rays are compacted into it.
    """
    o = options if options is not None else AccelOptions()
    sizes = [n]
    if o.bvh_compact and n >= o.bvh_compact_min_batch:
        while sizes[-1] // o.bvh_compact_factor >= o.bvh_compact_min_lanes:
            sizes.append(-(-sizes[-1] // o.bvh_compact_factor))
    return sizes


def _traverse(accel: Accel, o, d, t_min, t_max, any_hit: bool):
    n = o.shape[0]
    nn = accel.nodes_i.shape[0]
    nt = accel.n_tris
    ls = accel.leaf_size
    ss = accel.stack_size
    t_min = t_min.astype(jnp.float32)
    t_max = t_max.astype(jnp.float32)
    rs = ray_space(o, d)
    # Per-ray constants (compacted with the state): origin, inverse direction, ray space, t_min, index.
    ray = (o[:, 0], o[:, 1], o[:, 2], _safe_inv(d[:, 0]), _safe_inv(d[:, 1]), _safe_inv(d[:, 2]), rs, t_min,
           jnp.arange(n, dtype=jnp.int32))
    alive0 = rs.valid & (t_max > t_min)  # rays that cannot hit anything start dead

    def make_body(ray):
        ox, oy, oz, ix, iy, iz, rs, t_lo, _ = ray
        rows = jnp.arange(ox.shape[0], dtype=jnp.int32)

        def body(s):
            node, sp, stack, bt, bi, bb1, bb2 = s
            live = node >= 0
            nd = jnp.clip(node, 0, nn - 1)
            ni = accel.nodes_i[nd]
            a0, cnt = ni[:, 0], ni[:, 1]
            leaf = live & (cnt > 0)
            inner = live & (cnt == 0)
            # --- leaf: test up to leaf_size triangles
            for k in range(ls):
                m = leaf & (k < cnt)
                ti = jnp.clip(a0 + k, 0, nt - 1)
                tv = accel.tris[ti]
                v0 = (tv[:, 0], tv[:, 1], tv[:, 2])
                v1 = (tv[:, 3], tv[:, 4], tv[:, 5])
                v2 = (tv[:, 6], tv[:, 7], tv[:, 8])
                hit, t, b1, b2 = intersect(rs, v0, v1, v2, t_lo, bt)
                hit = hit & m
                bt = jnp.where(hit, t, bt)
                bi = jnp.where(hit, ti, bi)
                bb1 = jnp.where(hit, b1, bb1)
                bb2 = jnp.where(hit, b2, bb2)
            # --- inner: child boxes
            f = accel.nodes_f[nd]
            hl, tl = _slab(ox, oy, oz, ix, iy, iz, f, 0, t_lo, bt)
            hr, tr = _slab(ox, oy, oz, ix, iy, iz, f, 6, t_lo, bt)
            hl, hr = hl & inner, hr & inner
            lc = nd + 1
            rc = a0
            both = hl & hr
            r_first = both & (tr < tl)
            near = jnp.where(hl & ~r_first, lc, rc)
            far = jnp.where(r_first, lc, rc)
            # push (far child) before pop; unconditional write to the free slot above the top
            # (the stack has ss + 1 slots: a ray at depth k holds at most k <= ss entries)
            stack = stack.at[rows, jnp.clip(sp, 0, ss)].set(far, mode="promise_in_bounds")
            sp = sp + both.astype(jnp.int32)
            descend = hl | hr
            pop = live & ~descend
            top = jnp.clip(sp - 1, 0, ss)
            popped = jnp.where(sp > 0, stack[rows, top], -1)
            nxt = jnp.where(descend, near, jnp.where(pop, popped, -1))
            sp = jnp.where(pop & (sp > 0), sp - 1, sp)
            if any_hit:
                nxt = jnp.where(bi >= 0, -1, nxt)
            return nxt, sp, stack, bt, bi, bb1, bb2

        return body

    state = (
        jnp.where(alive0, 0, -1).astype(jnp.int32),
        jnp.zeros(n, jnp.int32),
        jnp.zeros((n, ss + 1), jnp.int32),
        t_max,
        jnp.full(n, -1, jnp.int32),
        jnp.zeros(n, jnp.float32),
        jnp.zeros(n, jnp.float32),
    )
    sizes = compaction_levels(n, accel.options)
    if len(sizes) == 1:
        _, _, _, bt, bi, bb1, bb2 = lax.while_loop(lambda s: jnp.any(s[0] >= 0), make_body(ray), state)
        return bt, bi, bb1, bb2
    out = (t_max, jnp.full(n, -1, jnp.int32), jnp.zeros(n, jnp.float32), jnp.zeros(n, jnp.float32))
    for level, size in enumerate(sizes):
        nxt_size = sizes[level + 1] if level + 1 < len(sizes) else 0
        state = lax.while_loop(lambda s, m=nxt_size: jnp.sum(s[0] >= 0) > m, make_body(ray), state)
        # every lane's current result goes home (final for finished rays; live ones are redone later)
        orig = ray[-1]
        out = tuple(a.at[orig].set(b, mode="drop") for a, b in zip(out, state[3:]))
        if nxt_size:
            live = state[0] >= 0
            dst = jnp.where(live, jnp.cumsum(live.astype(jnp.int32)) - 1, nxt_size)

            def pack(a, fill, m=nxt_size, dst=dst):
                return jnp.full((m,) + a.shape[1:], fill, a.dtype).at[dst].set(a, mode="drop")

            ray = jax.tree.map(lambda a: pack(a, 0), ray[:-1]) + (pack(orig, n),)
            state = (pack(state[0], -1),) + tuple(pack(a, 0) for a in state[1:])
    return out


def closest_hit(accel: Accel, o, d, t_min, t_max) -> Hit:
    bt, bi, b1, b2 = _traverse(accel, o, d, t_min, t_max, any_hit=False)
    miss = bi < 0
    tri = jnp.where(miss, -1, accel.prim_id[jnp.clip(bi, 0, accel.n_tris - 1)])
    return Hit(t=jnp.where(miss, jnp.inf, bt), tri=tri.astype(jnp.int32),
               b1=jnp.where(miss, 0.0, b1), b2=jnp.where(miss, 0.0, b2))


def occluded(accel: Accel, o, d, t_min, t_max):
    return _traverse(accel, o, d, t_min, t_max, any_hit=True)[1] >= 0


@register_backend
class BvhBackend(AccelBackend):
    """Host-built binned-SAH BVH (cached on disk) traversed in JAX: the GPU path; runs everywhere."""

    name = "bvh"
    description = "pure-JAX BVH traversal (the GPU path; 50-100x slower than Embree on a CPU)"

    @classmethod
    def build(cls, tri_verts, options: AccelOptions, key: str = "", use_cache: bool = True) -> Accel:
        return build(tri_verts, key=key, use_cache=use_cache, options=options)

    closest_hit = staticmethod(closest_hit)
    occluded = staticmethod(occluded)
