"""Pallas (Triton backend) BVH traversal: one kernel per query, 32 rays per program, inside ``jax.jit``.

The BVH is the project's binned-SAH build (``bvh_build.cached_build``, <= 4 triangles a leaf) in an
Aila-Laine (2009) layout: only inner nodes are stored, each as 64 bytes holding both children's boxes
and their references (``>= 0``: an inner node; ``<= -2``: a leaf, ``-2 - (first_tri * 8 + count)``).
Triangles are 48-byte records ``v0 v1 v2 pad`` in leaf order.

Traversal ("while-while" with speculative traversal, Aila & Laine 2009): a program traces ``block``
rays as one vector (one warp: one ray a lane).  Its inner-node loop runs while some lane has not yet
found a leaf; a lane that reaches a leaf postpones it (``pend``) and, if it can, keeps traversing.  The
leaf loop then tests every lane's postponed leaf (all <= 4 triangles at once).  The traversal state
(node, stack pointer, the top ``k_reg`` stack entries, best hit) lives in registers across the
data-dependent ``lax.while_loop``s; deeper stack entries spill to a level-major global scratch buffer.
With ``rays_per_lane = n >= 1`` (``_make_queue_kernel``) a program's lanes instead work through a
lane-private queue of ``n`` rays each, a lane starting its next ray after the leaf phase in which it
finished one, so a warp does not wait for its slowest ray (the ray state is then loop-carried).
Box test and watertight triangle test are the JAX BVH's (``bvh._slab``, ``tri.intersect``), term for
term, so results equal the other backends (t to float32 rounding of the divisions: Triton's fp32
division is not correctly rounded).

On a GPU the kernel is compiled by Triton; elsewhere it runs in Pallas interpret mode (slow: tests
only).  ``jax.experimental.pallas.triton`` is imported only when a kernel is lowered for a GPU.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .base import Accel, AccelBackend, AccelOptions, Hit, register_backend
from . import tri as tri_mod
from .bvh_build import cached_build

_BOX_EPS = 4e-7  # as bvh._BOX_EPS
_INV_MIN = 1e-30  # as bvh._INV_MIN
DONE = 0x7FFFFFFF  # node: traversal finished (also the value of an empty stack slot)
POP = -1  # node: pop the stack next
NONE = -1  # pend: no postponed leaf
_LEAF_BITS = 3  # leaf ref = -2 - (first * 8 + count)
_TRI_STRIDE = 12  # floats per triangle record
_NODE_STRIDE = 16  # floats per inner node


@dataclasses.dataclass(frozen=True)
class PallasConfig:
    """Static kernel parameters (hashable).

    ``block``: rays per program (a power of two); ``num_warps``: warps per program; ``k_reg``: stack
    entries held in registers (deeper ones go to global scratch); ``node_vec``: fetch a node as four
    16-byte vectors (else 14 scalar loads); ``tri_perm``: fetch triangle coordinates in the ray's axis
    order (9 scalar loads, no selects; else 3 vector loads and selects); ``leaf_frac``: the leaf loop
    starts once this fraction of the lanes hold a postponed leaf (1.0: once no lane is searching);
    ``unroll``: inner-node steps per iteration of the inner loop (its all-lanes test runs once per
    ``unroll`` steps; a lane that is done or holds two leaves idles through the extra steps);
    ``rays_per_lane``: 0: one ray a lane, the program ends when its slowest ray does; ``n >= 1``: each
    lane traces ``n`` rays in turn, starting its next one as soon as it has finished one (a lane-private
    ray queue, so a warp's lanes stay busy; closest hit then writes t and the triangle and the
    barycentrics are computed after the kernel).
    """

    block: int = 32
    num_warps: int = 1
    k_reg: int = 8
    node_vec: bool = False
    tri_perm: bool = True
    leaf_frac: float = 1.0
    unroll: int = 1
    rays_per_lane: int = 0

    def __post_init__(self):
        if self.block < 1 or self.block & (self.block - 1):
            raise ValueError(f"block={self.block} must be a power of two")
        if self.k_reg < 1:
            raise ValueError("k_reg must be >= 1")
        if self.unroll < 1:
            raise ValueError("unroll must be >= 1")
        if self.rays_per_lane < 0:
            raise ValueError("rays_per_lane must be >= 0")


DEFAULT_CONFIG = PallasConfig()


# ----------------------------------------------------------------------------------------------- layout

def layout_from_build(b: dict) -> dict:
    """The Aila-Laine arrays from a ``bvh_build`` result: ``nodes`` (Ni, 16) float32 (references as
    int32 bit patterns), ``tris`` (T, 12) float32 in leaf order, ``prim_id`` (T,), ``max_depth``.

    Inner node record: ``[L.lo.x, L.hi.x, L.lo.y, L.hi.y, R.lo.x, R.hi.x, R.lo.y, R.hi.y,
    L.lo.z, L.hi.z, R.lo.z, R.hi.z, ref L, ref R, 0, 0]``.  A tree that is a single leaf gets a root
    whose two children are that leaf, in an unbounded box.
    """
    nf = np.asarray(b["nodes_f"], np.float32)
    ni = np.asarray(b["nodes_i"], np.int64)
    ls = int(b["leaf_size"])
    if ls >= (1 << _LEAF_BITS):
        raise ValueError(f"leaf_size={ls} does not fit the {_LEAF_BITS}-bit leaf count")
    inner = ni[:, 1] == 0
    new = np.cumsum(inner) - 1

    def ref(c):
        return np.where(inner[c], new[c], -2 - (ni[c, 0] * (1 << _LEAF_BITS) + ni[c, 1]))

    ii = np.nonzero(inner)[0]
    if len(ii) == 0:  # the root is a leaf
        f = np.array([[-1e30, -1e30, -1e30, 1e30, 1e30, 1e30] * 2], np.float32)
        rl = rr = ref(np.array([0]))
    else:
        f = nf[ii]
        rl, rr = ref(ii + 1), ref(ni[ii, 0])
    out = np.zeros((len(f), _NODE_STRIDE), np.float32)
    for j, (side, ax) in enumerate([(0, 0), (0, 1), (6, 0), (6, 1)]):  # x/y pairs of L then R
        out[:, 4 * (j // 2) + 2 * (j % 2)] = f[:, side + ax]          # lo
        out[:, 4 * (j // 2) + 2 * (j % 2) + 1] = f[:, side + 3 + ax]  # hi
    out[:, 8], out[:, 9], out[:, 10], out[:, 11] = f[:, 2], f[:, 5], f[:, 8], f[:, 11]
    refs = np.stack([rl, rr], 1).astype(np.int32)
    out[:, 12:14] = refs.view(np.float32)
    tris = np.zeros((len(b["prim_id"]), _TRI_STRIDE), np.float32)
    tris[:, :9] = np.asarray(b["tris"], np.float32).reshape(-1, 9)
    return dict(nodes=out, tris=tris, prim_id=np.asarray(b["prim_id"], np.int32),
                max_depth=int(b["max_depth"]), leaf_size=ls)


def build(tri_verts, key: str = "", use_cache: bool = True, options: AccelOptions | None = None) -> Accel:
    b = cached_build(np.asarray(tri_verts, np.float32), key=key, leaf_size=4, use_cache=use_cache)
    lay = layout_from_build(b)
    return Accel(
        tris=jnp.asarray(lay["tris"]),
        prim_id=jnp.asarray(lay["prim_id"]),
        nodes_f=jnp.asarray(lay["nodes"]),
        nodes_i=None,
        kind="pallas",
        n_tris=int(lay["prim_id"].shape[0]),
        stack_size=max(1, lay["max_depth"]),
        leaf_size=lay["leaf_size"],
        options=(options or AccelOptions()).resolved("pallas"),
    )


# ----------------------------------------------------------------------------------------------- kernel

def _sel(k, x, y, z):
    return jnp.where(k == 0, x, jnp.where(k == 1, y, z))


def _safe_inv(x):
    small = jnp.abs(x) < _INV_MIN
    return jnp.where(small, 1.0 / _INV_MIN, 1.0 / jnp.where(small, 1.0, x))


def _edge(px, py, qx, qy):
    """As ``tri._edge``: px*qy - py*qx in a canonical vertex order (exact antisymmetry)."""
    swap = (px > qx) | ((px == qx) & (py > qy))
    ax, ay = jnp.where(swap, qx, px), jnp.where(swap, qy, py)
    bx, by = jnp.where(swap, px, qx), jnp.where(swap, py, qy)
    e = ax * by - ay * bx
    return jnp.where(swap, -e, e)


def _any(m):
    return jnp.max(m.astype(jnp.int32)) > 0


def _count(m):
    return jnp.sum(m.astype(jnp.int32))


class _Mem:
    """Masked gathers/scatters: Triton's masked load/store on a GPU; clamped indices in interpret mode."""

    def __init__(self, interpret: bool):
        self.interpret = interpret
        if not interpret:
            from jax.experimental.pallas import triton as plgpu  # GPU lowering only
            self.plgpu = plgpu

    def load(self, ref, idx, mask, other):
        if self.interpret:
            return jnp.where(mask, ref[jnp.where(mask, idx, 0)], other)
        return self.plgpu.load(ref.at[idx], mask=mask, other=other)

    def load4(self, ref, row, mask, other):
        """Row ``row`` (B,) of a (M, 4) ref -> four (B,) arrays (one 16-byte load a lane)."""
        if self.interpret:
            v = ref[jnp.where(mask, row, 0), :]
            v = jnp.where(mask[:, None], v, other)
        else:
            v = self.plgpu.load(ref.at[row, :], mask=mask[:, None], other=other)
        b = row.shape[0]
        return [p.reshape(b) for p in jnp.split(v, 4, axis=1)]

    def store(self, ref, idx, val, mask):
        if self.interpret:  # masked-off lanes write out of bounds (dropped), never onto another lane's slot
            ref[...] = ref[...].at[jnp.where(mask, idx, ref.shape[0])].set(val, mode="drop")
        else:
            self.plgpu.store(ref.at[idx], val, mask=mask)


def _ray_setup(ox, oy, oz, dx, dy, dz, t_lo):
    """tri.ray_space and the slab test's inverse direction for (B,) ray columns -> (ray tuple, valid)."""
    i32 = jnp.int32
    ax, ay, az = jnp.abs(dx), jnp.abs(dy), jnp.abs(dz)
    kz = jnp.where((ax >= ay) & (ax >= az), 0, jnp.where(ay >= az, 1, 2)).astype(i32)
    kx = jnp.where(kz == 2, 0, kz + 1).astype(i32)
    ky = jnp.where(kx == 2, 0, kx + 1).astype(i32)
    dkz = _sel(kz, dx, dy, dz)
    swap = dkz < 0
    kx, ky = jnp.where(swap, ky, kx), jnp.where(swap, kx, ky)
    valid = (dkz != 0) & (jnp.abs(dkz) < jnp.inf)
    sz = jnp.where(valid, 1.0 / jnp.where(valid, dkz, 1.0), 0.0)
    sx = jnp.where(valid, _sel(kx, dx, dy, dz) * sz, 0.0)
    sy = jnp.where(valid, _sel(ky, dx, dy, dz) * sz, 0.0)
    okx, oky, okz = _sel(kx, ox, oy, oz), _sel(ky, ox, oy, oz), _sel(kz, ox, oy, oz)
    ix, iy, iz = _safe_inv(dx), _safe_inv(dy), _safe_inv(dz)
    return (ox, oy, oz, ix, iy, iz, t_lo, kx, ky, kz, sx, sy, sz, okx, oky, okz), valid


def _make_kernel(cfg: PallasConfig, any_hit: bool, n_pad: int, g_levels: int, leaf_size: int,
                 interpret: bool):
    B, K = cfg.block, cfg.k_reg
    mem = _Mem(interpret)
    i32 = jnp.int32
    leaf_thr = max(1, min(B, int(np.ceil(cfg.leaf_frac * B))))

    def kernel(ox_r, oy_r, oz_r, dx_r, dy_r, dz_r, t0_r, t1_r, node_r, tri_r, pid_r, *outs):
        if any_hit:
            (occ_r, *rest) = outs
        else:
            (t_r, i_r, b1_r, b2_r, *rest) = outs
        st_r = rest[0] if g_levels else None
        lane = pl_program_id() * B + lax.iota(i32, B)
        ox, oy, oz = ox_r[...], oy_r[...], oz_r[...]
        dx, dy, dz = dx_r[...], dy_r[...], dz_r[...]
        t_lo, t_hi = t0_r[...], t1_r[...]

        ray, valid = _ray_setup(ox, oy, oz, dx, dy, dz, t_lo)
        ix, iy, iz, kx, ky, kz, sx, sy, sz, okx, oky, okz = ray[3:6] + ray[7:]

        def tri_test(ti, m, tmax):
            """tri.intersect for triangle ``ti`` of each lane; returns (hit, t, v, w, inv)."""
            if cfg.tri_perm:
                base = ti * _TRI_STRIDE
                pts = []
                for vo in (0, 3, 6):
                    qx = mem.load(tri_r, base + vo + kx, m, 0.0) - okx
                    qy = mem.load(tri_r, base + vo + ky, m, 0.0) - oky
                    qz = mem.load(tri_r, base + vo + kz, m, 0.0) - okz
                    pts.append((qx - sx * qz, qy - sy * qz, sz * qz))
            else:
                r0 = mem.load4(tri_r, ti * 3, m, 0.0)
                r1 = mem.load4(tri_r, ti * 3 + 1, m, 0.0)
                r2 = mem.load4(tri_r, ti * 3 + 2, m, 0.0)
                vs = ((r0[0], r0[1], r0[2]), (r0[3], r1[0], r1[1]), (r1[2], r1[3], r2[0]))
                pts = []
                for vx, vy, vz in vs:
                    px, py, pz = vx - ox, vy - oy, vz - oz
                    a_kz = _sel(kz, px, py, pz)
                    pts.append((_sel(kx, px, py, pz) - sx * a_kz, _sel(ky, px, py, pz) - sy * a_kz, sz * a_kz))
            (ax_, ay_, az_), (bx_, by_, bz_), (cx_, cy_, cz_) = pts
            u = _edge(cx_, cy_, bx_, by_)
            v = _edge(ax_, ay_, cx_, cy_)
            w = _edge(bx_, by_, ax_, ay_)
            mixed = ((u < 0) | (v < 0) | (w < 0)) & ((u > 0) | (v > 0) | (w > 0))
            det = u + v + w
            ok = ~mixed & (det != 0) & m
            inv = 1.0 / jnp.where(ok, det, 1.0)
            t = (u * az_ + v * bz_ + w * cz_) * inv
            hit = ok & (t > t_lo) & (t < tmax)
            return hit, t, v, w, inv

        # ---- stack: s[0] is the top; entries deeper than K live in st_r[level * n_pad + lane]
        def push(stk, sp, m, val):
            if g_levels:
                spill = m & (sp >= K)
                mem.store(st_r, (sp - K) * n_pad + lane, stk[K - 1], spill)
            new = (val,) + stk[:-1]
            stk = tuple(jnp.where(m, a, b) for a, b in zip(new, stk))
            return stk, sp + m.astype(i32)

        def pop(stk, sp, m):
            top = stk[0]
            if g_levels:
                fm = m & (sp > K)
                fill = mem.load(st_r, (sp - 1 - K) * n_pad + lane, fm, DONE)
            else:
                fill = jnp.full((B,), DONE, i32)
            new = stk[1:] + (fill,)
            stk = tuple(jnp.where(m, a, b) for a, b in zip(new, stk))
            return top, stk, sp - (m & (sp > 0)).astype(i32)

        def slab(lo_x, hi_x, lo_y, hi_y, lo_z, hi_z, tmax):
            tx0, tx1 = (lo_x - ox) * ix, (hi_x - ox) * ix
            ty0, ty1 = (lo_y - oy) * iy, (hi_y - oy) * iy
            tz0, tz1 = (lo_z - oz) * iz, (hi_z - oz) * iz
            tn = jnp.maximum(jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1)),
                             jnp.maximum(jnp.minimum(tz0, tz1), t_lo))
            tf = jnp.minimum(jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1)), jnp.maximum(tz0, tz1))
            tf = jnp.minimum(tf + jnp.abs(tf) * _BOX_EPS, tmax)
            return tn <= tf, tn

        def fetch_node(node, m):
            if cfg.node_vec:
                r = node * 4
                a = mem.load4(node_r, r, m, 0.0)
                b = mem.load4(node_r, r + 1, m, 0.0)
                c = mem.load4(node_r, r + 2, m, 0.0)
                d = mem.load4(node_r, r + 3, m, 0.0)
                f = a + b + c + d[:2]
            else:
                base = node * _NODE_STRIDE
                f = [mem.load(node_r, base + j, m, 0.0) for j in range(14)]
            rl = lax.bitcast_convert_type(f[12], i32)
            rr = lax.bitcast_convert_type(f[13], i32)
            return f, rl, rr

        def is_inner(n):
            return (n >= 0) & (n != DONE)

        # carry: node, pend, sp, stack (K), bt, bi
        def inner_cond(s):
            node, pend = s[0], s[1]
            searching = (pend == NONE) & (node != DONE)
            c = _any(searching)
            if leaf_thr < B:
                c = c & (_count(pend != NONE) < leaf_thr)
            return c

        def inner_step(s):
            node, pend, sp, stk, bt, bi = s
            mq = node == POP
            top, stk, sp = pop(stk, sp, mq)
            node = jnp.where(mq, top, node)
            mi = is_inner(node)
            f, rl, rr = fetch_node(node, mi)
            hl, tl = slab(f[0], f[1], f[2], f[3], f[8], f[9], bt)
            hr, tr = slab(f[4], f[5], f[6], f[7], f[10], f[11], bt)
            hl, hr = hl & mi, hr & mi
            both = hl & hr
            r_first = both & (tr < tl)
            near = jnp.where(hl & ~r_first, rl, rr)
            far = jnp.where(r_first, rl, rr)
            stk, sp = push(stk, sp, both, far)
            node = jnp.where(mi, jnp.where(hl | hr, near, POP), node)
            mp = (node <= -2) & (pend == NONE)  # postpone the first leaf found
            pend = jnp.where(mp, node, pend)
            node = jnp.where(mp, POP, node)
            return node, pend, sp, stk, bt, bi

        def inner_body(s):
            for _ in range(cfg.unroll):
                s = inner_step(s)
            return s

        def leaf_cond(s):
            return _any(s[1] != NONE)

        def leaf_body(s):
            node, pend, sp, stk, bt, bi = s
            m = pend != NONE
            code = -2 - pend
            first = code >> _LEAF_BITS
            cnt = code & ((1 << _LEAF_BITS) - 1)
            if any_hit:
                found = jnp.zeros((B,), jnp.bool_)
            for k in range(leaf_size):
                mk = m & (k < cnt)
                ti = first + k
                hit, t, _, _, _ = tri_test(ti, mk, bt)
                if any_hit:
                    found = found | hit
                else:
                    bt = jnp.where(hit, t, bt)
                    bi = jnp.where(hit, ti, bi)
            if any_hit:
                bi = jnp.where(found, 1, bi)
                node = jnp.where(found, DONE, node)
                m = m & ~found
                pend = jnp.where(found, NONE, pend)
            nl = m & (node <= -2)  # a second leaf found while speculating: test it next
            pend = jnp.where(nl, node, jnp.where(m, NONE, pend))
            node = jnp.where(nl, POP, node)
            return node, pend, sp, stk, bt, bi

        def outer_cond(s):
            return _any((s[0] != DONE) | (s[1] != NONE))

        def outer_body(s):
            s = lax.while_loop(inner_cond, inner_body, s)
            return lax.while_loop(leaf_cond, leaf_body, s)

        alive = valid & (t_hi > t_lo)
        s0 = (jnp.where(alive, 0, DONE).astype(i32), jnp.full((B,), NONE, i32), jnp.zeros((B,), i32),
              tuple(jnp.full((B,), DONE, i32) for _ in range(K)), t_hi, jnp.full((B,), -1, i32))
        node, pend, sp, stk, bt, bi = lax.while_loop(outer_cond, outer_body, s0)
        if any_hit:
            occ_r[...] = (bi >= 0).astype(i32)
            return
        hitm = bi >= 0
        _, _, v, w, inv = tri_test(bi, hitm, jnp.full((B,), jnp.inf, jnp.float32))
        t_r[...] = jnp.where(hitm, bt, jnp.inf)
        i_r[...] = jnp.where(hitm, mem.load(pid_r, bi, hitm, 0), -1)
        b1_r[...] = jnp.where(hitm, v * inv, 0.0)
        b2_r[...] = jnp.where(hitm, w * inv, 0.0)

    return kernel


def _make_queue_kernel(cfg: PallasConfig, any_hit: bool, n_lanes: int, g_levels: int, leaf_size: int,
                       interpret: bool):
    """``rays_per_lane = R >= 1``: a program's lane ``l`` traces rays ``l, l + B, ..., l + (R-1) B`` of
    its block one after another; a lane that has finished writes its result and loads its next ray
    after each leaf phase.  Closest hit writes t and the leaf-order triangle (-1: miss)."""
    B, K, R = cfg.block, cfg.k_reg, cfg.rays_per_lane
    mem = _Mem(interpret)
    i32 = jnp.int32
    leaf_thr = max(1, min(B, int(np.ceil(cfg.leaf_frac * B))))

    def kernel(ox_r, oy_r, oz_r, dx_r, dy_r, dz_r, t0_r, t1_r, node_r, tri_r, *outs):
        if any_hit:
            (occ_r, *rest) = outs
        else:
            (t_r, i_r, *rest) = outs
        st_r = rest[0] if g_levels else None
        li = lax.iota(i32, B)
        lane = pl_program_id() * B + li

        def tri_test(ray, ti, m, tmax):
            ox, oy, oz, ix, iy, iz, t_lo, kx, ky, kz, sx, sy, sz, okx, oky, okz = ray
            base = ti * _TRI_STRIDE
            pts = []
            for vo in (0, 3, 6):
                qx = mem.load(tri_r, base + vo + kx, m, 0.0) - okx
                qy = mem.load(tri_r, base + vo + ky, m, 0.0) - oky
                qz = mem.load(tri_r, base + vo + kz, m, 0.0) - okz
                pts.append((qx - sx * qz, qy - sy * qz, sz * qz))
            (ax_, ay_, az_), (bx_, by_, bz_), (cx_, cy_, cz_) = pts
            u = _edge(cx_, cy_, bx_, by_)
            v = _edge(ax_, ay_, cx_, cy_)
            w = _edge(bx_, by_, ax_, ay_)
            mixed = ((u < 0) | (v < 0) | (w < 0)) & ((u > 0) | (v > 0) | (w > 0))
            det = u + v + w
            ok = ~mixed & (det != 0) & m
            inv = 1.0 / jnp.where(ok, det, 1.0)
            t = (u * az_ + v * bz_ + w * cz_) * inv
            return ok & (t > t_lo) & (t < tmax), t

        def push(stk, sp, m, val):
            if g_levels:
                spill = m & (sp >= K)
                mem.store(st_r, (sp - K) * n_lanes + lane, stk[K - 1], spill)
            new = (val,) + stk[:-1]
            stk = tuple(jnp.where(m, a, b) for a, b in zip(new, stk))
            return stk, sp + m.astype(i32)

        def pop(stk, sp, m):
            top = stk[0]
            if g_levels:
                fm = m & (sp > K)
                fill = mem.load(st_r, (sp - 1 - K) * n_lanes + lane, fm, DONE)
            else:
                fill = jnp.full((B,), DONE, i32)
            new = stk[1:] + (fill,)
            stk = tuple(jnp.where(m, a, b) for a, b in zip(new, stk))
            return top, stk, sp - (m & (sp > 0)).astype(i32)

        def slab(ray, lo_x, hi_x, lo_y, hi_y, lo_z, hi_z, tmax):
            ox, oy, oz, ix, iy, iz, t_lo = ray[:7]
            tx0, tx1 = (lo_x - ox) * ix, (hi_x - ox) * ix
            ty0, ty1 = (lo_y - oy) * iy, (hi_y - oy) * iy
            tz0, tz1 = (lo_z - oz) * iz, (hi_z - oz) * iz
            tn = jnp.maximum(jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1)),
                             jnp.maximum(jnp.minimum(tz0, tz1), t_lo))
            tf = jnp.minimum(jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1)), jnp.maximum(tz0, tz1))
            tf = jnp.minimum(tf + jnp.abs(tf) * _BOX_EPS, tmax)
            return tn <= tf, tn

        def fetch_node(node, m):
            if cfg.node_vec:
                r = node * 4
                f = []
                for q in range(4):
                    f += mem.load4(node_r, r + q, m, 0.0)
            else:
                base = node * _NODE_STRIDE
                f = [mem.load(node_r, base + j, m, 0.0) for j in range(14)]
            return f, lax.bitcast_convert_type(f[12], i32), lax.bitcast_convert_type(f[13], i32)

        # state: j (the lane's ray slot), ray (16), node, pend, sp, stack (K), bt, bi
        def inner_cond(s):
            node, pend = s[2], s[3]
            c = _any((pend == NONE) & (node != DONE))
            if leaf_thr < B:
                c = c & (_count(pend != NONE) < leaf_thr)
            return c

        def inner_step(s):
            j, ray, node, pend, sp, stk, bt, bi = s
            mq = node == POP
            top, stk, sp = pop(stk, sp, mq)
            node = jnp.where(mq, top, node)
            mi = (node >= 0) & (node != DONE)
            f, rl, rr = fetch_node(node, mi)
            hl, tl = slab(ray, f[0], f[1], f[2], f[3], f[8], f[9], bt)
            hr, tr = slab(ray, f[4], f[5], f[6], f[7], f[10], f[11], bt)
            hl, hr = hl & mi, hr & mi
            both = hl & hr
            r_first = both & (tr < tl)
            near = jnp.where(hl & ~r_first, rl, rr)
            far = jnp.where(r_first, rl, rr)
            stk, sp = push(stk, sp, both, far)
            node = jnp.where(mi, jnp.where(hl | hr, near, POP), node)
            mp = (node <= -2) & (pend == NONE)
            pend = jnp.where(mp, node, pend)
            node = jnp.where(mp, POP, node)
            return j, ray, node, pend, sp, stk, bt, bi

        def inner_body(s):
            for _ in range(cfg.unroll):
                s = inner_step(s)
            return s

        def leaf_cond(s):
            return _any(s[3] != NONE)

        def leaf_body(s):
            j, ray, node, pend, sp, stk, bt, bi = s
            m = pend != NONE
            code = -2 - pend
            first = code >> _LEAF_BITS
            cnt = code & ((1 << _LEAF_BITS) - 1)
            found = jnp.zeros((B,), jnp.bool_)
            for k in range(leaf_size):
                ti = first + k
                hit, t = tri_test(ray, ti, m & (k < cnt), bt)
                if any_hit:
                    found = found | hit
                else:
                    bt = jnp.where(hit, t, bt)
                    bi = jnp.where(hit, ti, bi)
            if any_hit:
                bi = jnp.where(found, 1, bi)
                node = jnp.where(found, DONE, node)
                m = m & ~found
                pend = jnp.where(found, NONE, pend)
            nl = m & (node <= -2)
            pend = jnp.where(nl, node, jnp.where(m, NONE, pend))
            node = jnp.where(nl, POP, node)
            return j, ray, node, pend, sp, stk, bt, bi

        def refill(s):
            j, ray, node, pend, sp, stk, bt, bi = s
            fin = (node == DONE) & (pend == NONE) & (j < R)
            wm = fin & (j >= 0)
            idx = li + B * j
            if any_hit:
                mem.store(occ_r, idx, (bi >= 0).astype(i32), wm)
            else:
                mem.store(t_r, idx, jnp.where(bi >= 0, bt, jnp.inf), wm)
                mem.store(i_r, idx, bi, wm)
            j = jnp.where(fin, j + 1, j)
            lm = fin & (j < R)
            idx = li + B * j
            cols = [mem.load(r, idx, lm, 0.0) for r in (ox_r, oy_r, oz_r, dx_r, dy_r, dz_r, t0_r, t1_r)]
            new, valid = _ray_setup(*cols[:7])
            ray = tuple(jnp.where(lm, a, b) for a, b in zip(new, ray))
            alive = valid & (cols[7] > cols[6])
            node = jnp.where(lm, jnp.where(alive, 0, DONE), node)
            sp = jnp.where(lm, 0, sp)
            stk = tuple(jnp.where(lm, DONE, e) for e in stk)
            bt = jnp.where(lm, cols[7], bt)
            bi = jnp.where(lm, -1, bi)
            return j, ray, node, pend, sp, stk, bt, bi

        def outer_cond(s):
            return _any(s[0] < R)

        def outer_body(s):
            s = lax.while_loop(inner_cond, inner_body, s)
            s = lax.while_loop(leaf_cond, leaf_body, s)
            return lax.cond(_any((s[2] == DONE) & (s[3] == NONE) & (s[0] < R)), refill, lambda s: s, s)

        zf = jnp.zeros((B,), jnp.float32)
        zi = jnp.zeros((B,), i32)
        ray0 = tuple(zi if k in (7, 8, 9) else zf for k in range(16))
        s0 = (jnp.full((B,), -1, i32), ray0, jnp.full((B,), DONE, i32), jnp.full((B,), NONE, i32), zi,
              tuple(jnp.full((B,), DONE, i32) for _ in range(K)), zf, jnp.full((B,), -1, i32))
        lax.while_loop(outer_cond, outer_body, refill(s0))

    return kernel


def pl_program_id():
    from jax.experimental import pallas as pl
    return pl.program_id(0)


def _interpret_default() -> bool:
    return jax.default_backend() != "gpu"


def _traverse(accel: Accel, o, d, t_min, t_max, any_hit: bool, cfg: PallasConfig | None = None,
              interpret: bool | None = None):
    from jax.experimental import pallas as pl

    cfg = cfg or DEFAULT_CONFIG
    if interpret is None:
        interpret = _interpret_default()
    n = o.shape[0]
    B, R = cfg.block, cfg.rays_per_lane
    per_prog = B * max(1, R)
    n_pad = max(per_prog, -(-n // per_prog) * per_prog)
    n_prog = n_pad // per_prog
    pad = n_pad - n
    f32 = jnp.float32

    def p(a, fill=0.0):
        a = a.astype(f32)
        return a if pad == 0 else jnp.concatenate([a, jnp.full((pad,), fill, f32)])

    cols = [p(o[:, j]) for j in range(3)] + [p(d[:, j]) for j in range(3)] + [p(t_min), p(t_max)]
    g_levels = max(0, accel.stack_size + 1 - cfg.k_reg)
    n_lanes = n_prog * B  # a lane's spilled stack entries: st[level * n_lanes + lane]
    nodes = accel.nodes_f
    tris = accel.tris
    nodes = nodes.reshape(-1, 4) if cfg.node_vec else nodes.reshape(-1)
    tris = tris.reshape(-1) if (cfg.tri_perm or R) else tris.reshape(-1, 4)
    pid = accel.prim_id

    def full(a):
        return pl.BlockSpec(a.shape, lambda i, nd=a.ndim: (0,) * nd)

    ray = pl.BlockSpec((per_prog,), lambda i: (i,))
    if any_hit:
        out_shape = [jax.ShapeDtypeStruct((n_pad,), jnp.int32)]
    elif R:
        out_shape = [jax.ShapeDtypeStruct((n_pad,), f32), jax.ShapeDtypeStruct((n_pad,), jnp.int32)]
    else:
        out_shape = [jax.ShapeDtypeStruct((n_pad,), f32), jax.ShapeDtypeStruct((n_pad,), jnp.int32),
                     jax.ShapeDtypeStruct((n_pad,), f32), jax.ShapeDtypeStruct((n_pad,), f32)]
    out_specs = [ray] * len(out_shape)
    if g_levels:
        out_shape.append(jax.ShapeDtypeStruct((g_levels * n_lanes,), jnp.int32))
        out_specs.append(pl.BlockSpec((g_levels * n_lanes,), lambda i: (0,)))
    if R:
        kernel = _make_queue_kernel(cfg, any_hit, n_lanes, g_levels, accel.leaf_size, interpret)
        ins = (*cols, nodes, tris)
    else:
        kernel = _make_kernel(cfg, any_hit, n_lanes, g_levels, accel.leaf_size, interpret)
        ins = (*cols, nodes, tris, pid)
    kw = {}
    if not interpret:
        from jax.experimental.pallas import triton as plgpu
        kw["compiler_params"] = plgpu.CompilerParams(num_warps=cfg.num_warps, num_stages=1)
    outs = pl.pallas_call(
        kernel, grid=(n_prog,), in_specs=[ray] * 8 + [full(x) for x in ins[8:]],
        out_specs=out_specs, out_shape=out_shape, interpret=interpret,
        name="rt_anyhit" if any_hit else "rt_closest", **kw,
    )(*ins)
    if any_hit:
        return outs[0][:n] > 0
    if R:
        return _finish_closest(accel, o, d, outs[0][:n], outs[1][:n])
    t, tri, b1, b2 = (x[:n] for x in outs[:4])
    return Hit(t=t, tri=tri, b1=b1, b2=b2)


def _finish_closest(accel: Accel, o, d, t, li) -> Hit:
    """Hit from the kernel's t and leaf-order triangle: the triangle id and the barycentrics of
    ``tri.intersect`` on the hit triangle."""
    hit = li >= 0
    j = jnp.where(hit, li, 0)
    v = accel.tris[j]
    rs = tri_mod.ray_space(o.astype(jnp.float32), d.astype(jnp.float32))
    _, _, b1, b2 = tri_mod.intersect(rs, (v[:, 0], v[:, 1], v[:, 2]), (v[:, 3], v[:, 4], v[:, 5]),
                                     (v[:, 6], v[:, 7], v[:, 8]), -jnp.inf, jnp.inf)
    return Hit(t=jnp.where(hit, t, jnp.inf), tri=jnp.where(hit, accel.prim_id[j], -1),
               b1=jnp.where(hit, b1, 0.0), b2=jnp.where(hit, b2, 0.0))


def closest_hit(accel: Accel, o, d, t_min, t_max, cfg: PallasConfig | None = None,
                interpret: bool | None = None) -> Hit:
    return _traverse(accel, o, d, t_min, t_max, False, cfg, interpret)


def occluded(accel: Accel, o, d, t_min, t_max, cfg: PallasConfig | None = None, interpret: bool | None = None):
    return _traverse(accel, o, d, t_min, t_max, True, cfg, interpret)


def on_nvidia_gpu() -> bool:
    """True when JAX's default backend is an NVIDIA (CUDA) GPU."""
    try:
        if jax.default_backend() != "gpu":
            return False
        dev = jax.devices()[0]
        ver = str(getattr(dev.client, "platform_version", "")).lower()
        return "rocm" not in ver and ("cuda" in ver or "nvidia" in str(dev.device_kind).lower())
    except Exception:  # noqa: BLE001 - no usable device: not NVIDIA
        return False


@register_backend
class PallasBackend(AccelBackend):
    """The binned-SAH BVH traversed by a Pallas kernel (Triton on NVIDIA GPUs; interpret mode elsewhere)."""

    name = "pallas"
    description = ("Pallas (Triton) BVH traversal kernel: the NVIDIA GPU path; elsewhere it runs in Pallas "
                   "interpret mode (very slow: tests only)")

    @classmethod
    def build(cls, tri_verts, options: AccelOptions, key: str = "", use_cache: bool = True) -> Accel:
        return build(tri_verts, key=key, use_cache=use_cache, options=options)

    closest_hit = staticmethod(closest_hit)
    occluded = staticmethod(occluded)
