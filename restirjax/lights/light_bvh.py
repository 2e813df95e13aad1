"""Light BVH sampler (Moreau et al. 2019, "Dynamic Many-Light Sampling for Real-Time Ray Tracing";
Falcor's LightBVH; restir_reference.md §3.3).

Host build (numpy) over the local lights (emissive triangles and point lights): binary tree, each node
with an AABB, total luminance flux and a bounding cone of emitter normals (``cos_o = -1``: no cone, e.g.
point lights or two-sided emitters).  Upper levels split by a binned surface-area-orientation heuristic
(Conty Estevez & Kulla 2018: cost = flux * area * M_Omega(theta_o)); nodes under ``SAOH_MIN`` lights split
at the flux-weighted median of the widest axis.  Flattened depth-first (left child = i + 1).

Traversal (JAX) at shading point (x, n): at each inner node the child importances
``I = flux * NdotL_bound * orientation_bound / max(d, max_extent)^2`` (Falcor's ``computeImportance``)
give ``p_left = I_l / (I_l + I_r)``; one uniform is rescaled per level.  At a leaf a light is picked
uniformly.  Where both children's importance bounds are 0 the choice falls back to flux, so no branch
dies and the pmfs of all lights sum to one at every shading point.  ``pmf(l | x, n)`` replays the light's root-to-leaf path from its stored bit trail, so it
reproduces the sampling probability exactly (up to float rounding).  Infinite lights (sun, sky) are
chosen with probability ``1 / (n_infinite + 1)`` each, the tree with the rest (pbrt's BVH sampler).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..sampling import dot
from ..types import pytree_dataclass, static

LEAF_SIZE = 8
N_BINS = 12
SAOH_MIN = 256  # nodes with at least this many lights use the binned SAOH split (host-time bound)
MAX_DEPTH = 62  # bit trails live in two uint32 words


@pytree_dataclass
class LightBVH:
    center: jax.Array  # (K, 3) AABB centre per node
    extent: jax.Array  # (K, 3) AABB half size
    flux: jax.Array  # (K,) total luminance flux
    axis: jax.Array  # (K, 3) bounding cone axis of emitter normals
    cos_o: jax.Array  # (K,) cosine of the cone half-angle (-1: no cone / omnidirectional)
    right: jax.Array  # (K,) int32 right child (inner nodes), -1 for leaves
    first: jax.Array  # (K,) int32 first slot in ``perm`` (leaves)
    count: jax.Array  # (K,) int32 number of lights (leaves)
    perm: jax.Array  # (n_local,) int32 light index per leaf slot
    bits_lo: jax.Array  # (n_local,) uint32 path decisions, bit k = 1: went right at depth k (k < 32)
    bits_hi: jax.Array  # (n_local,) uint32 decisions at depths 32..61
    depth_of: jax.Array  # (n_local,) int32 depth of the light's leaf
    leaf_count: jax.Array  # (n_local,) int32 lights in the light's leaf
    packed: jax.Array  # (K, 14) centre, extent, flux, axis, cos_o, sin_o, |extent|^2, max extent
    n_local: int = static(0)
    n_infinite: int = static(0)
    max_depth: int = static(0)


# ---------------------------------------------------------------------------------------------------
# Host build


def _orientation_cost(theta_o):
    """M_Omega for emitters with theta_e = pi/2 (Conty Estevez & Kulla 2018, Falcor computeOrientationCost)."""
    theta_w = np.minimum(theta_o + np.pi / 2, np.pi)
    return (2 * np.pi * (1 - np.cos(theta_o)) + np.pi / 2 * (
        2 * theta_w * np.sin(theta_o) - np.cos(theta_o - 2 * theta_w) - 2 * theta_o * np.sin(theta_o)
        + np.cos(theta_o)))


def _cone_of(axes, cosines, weights):
    """A bounding cone (axis, theta) of member cones: flux-weighted mean axis, max member angle."""
    if np.any(cosines <= -1 + 1e-6):
        return np.array([0.0, 1.0, 0.0]), np.pi
    a = (axes * np.maximum(weights, 1e-30)[:, None]).sum(0)
    na = np.linalg.norm(a)
    if na < 1e-6:
        return np.array([0.0, 1.0, 0.0]), np.pi
    a = a / na
    ang = np.arccos(np.clip(axes @ a, -1, 1)) + np.arccos(np.clip(cosines, -1, 1))
    th = float(ang.max())
    return a, (np.pi if th >= np.pi else th)


def _area(lo, hi):
    e = np.maximum(hi - lo, 0)
    return 2 * (e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0])


def build_light_bvh(lo, hi, flux, axes, cosines, n_infinite: int = 0) -> LightBVH:
    """Build from per-light AABBs (n,3), luminance flux (n,), emitter cone axis (n,3) and cos (n,)."""
    lo = np.asarray(lo, np.float64)
    hi = np.asarray(hi, np.float64)
    flux = np.maximum(np.asarray(flux, np.float64), 0.0)
    axes = np.asarray(axes, np.float64)
    cosines = np.asarray(cosines, np.float64)
    n = len(flux)
    cen = 0.5 * (lo + hi)
    nodes = []  # dicts in depth-first order
    perm = []
    bits = np.zeros(n, np.uint64)
    depth_of = np.zeros(n, np.int64)
    leaf_count = np.zeros(n, np.int64)

    def split(ids):
        c = cen[ids]
        ext = c.max(0) - c.min(0)
        if len(ids) >= SAOH_MIN and ext.max() > 0:
            best = (np.inf, None, None)
            f_ids, lo_ids, hi_ids = flux[ids], lo[ids], hi[ids]
            omni = cosines[ids] <= -1 + 1e-6
            for ax in range(3):
                if ext[ax] <= 0:
                    continue
                b = np.minimum(((c[:, ax] - c[:, ax].min()) / ext[ax] * N_BINS).astype(int), N_BINS - 1)
                # Per-bin aggregates: flux, bounds, flux-weighted axis sum, cone angle around its axis.
                bf = np.bincount(b, f_ids, N_BINS)
                cnt = np.bincount(b, minlength=N_BINS)
                blo = np.full((N_BINS, 3), np.inf)
                bhi = np.full((N_BINS, 3), -np.inf)
                np.minimum.at(blo, b, lo_ids)
                np.maximum.at(bhi, b, hi_ids)
                bax = np.zeros((N_BINS, 3))
                np.add.at(bax, b, axes[ids] * np.maximum(f_ids, 1e-30)[:, None])
                bomni = np.bincount(b, omni, N_BINS) > 0
                unit = bax / np.maximum(np.linalg.norm(bax, axis=1, keepdims=True), 1e-30)
                ang = np.arccos(np.clip((axes[ids] * unit[b]).sum(1), -1, 1)) + np.arccos(np.clip(cosines[ids], -1, 1))
                bth = np.zeros(N_BINS)
                np.maximum.at(bth, b, ang)
                for k in range(1, N_BINS):
                    nl = cnt[:k].sum()
                    if nl == 0 or nl == len(ids):
                        continue
                    cost = 0.0
                    for sel in (slice(0, k), slice(k, N_BINS)):
                        m = cnt[sel] > 0
                        a = bax[sel][m].sum(0)
                        na = np.linalg.norm(a)
                        if bomni[sel].any() or na < 1e-6:
                            th = np.pi
                        else:
                            a = a / na
                            th = float(np.max(np.arccos(np.clip(unit[sel][m] @ a, -1, 1)) + bth[sel][m]))
                        th = min(th, np.pi)
                        box = _area(blo[sel][m].min(0), bhi[sel][m].max(0))
                        cost += bf[sel].sum() * box * _orientation_cost(th)
                    cost *= ext.max() / ext[ax]  # discourage slivers (Falcor)
                    if cost < best[0]:
                        best = (cost, ax, k, b)
            if best[1] is not None:
                left = best[3] < best[2]
                return ids[left], ids[~left]
        ax = int(np.argmax(ext))
        order = ids[np.argsort(c[:, ax], kind="stable")]
        w = np.cumsum(flux[order] + 1e-30)
        m = int(np.clip(np.searchsorted(w, 0.5 * w[-1]), 1, len(order) - 1))
        return order[:m], order[m:]

    def rec(ids, depth, path):
        me = len(nodes)
        a, th = _cone_of(axes[ids], cosines[ids], flux[ids])
        l_, h_ = lo[ids].min(0), hi[ids].max(0)
        node = {"center": 0.5 * (l_ + h_), "extent": 0.5 * (h_ - l_), "flux": flux[ids].sum(),
                "axis": a, "cos_o": -1.0 if th >= np.pi else math.cos(th), "right": -1, "first": 0, "count": 0}
        nodes.append(node)
        if len(ids) <= LEAF_SIZE or depth >= MAX_DEPTH:
            node["first"], node["count"] = len(perm), len(ids)
            perm.extend(ids.tolist())
            bits[ids] = path
            depth_of[ids] = depth
            leaf_count[ids] = len(ids)
            return depth
        left, right = split(ids)
        d1 = rec(left, depth + 1, path)
        node["right"] = len(nodes)
        d2 = rec(right, depth + 1, path | np.uint64(1 << depth))
        return max(d1, d2)

    max_depth = rec(np.arange(n), 0, np.uint64(0)) if n > 0 else 0
    if n == 0:
        nodes.append({"center": np.zeros(3), "extent": np.zeros(3), "flux": 0.0, "axis": np.array([0, 1.0, 0]),
                      "cos_o": -1.0, "right": -1, "first": 0, "count": 0})
    f32 = lambda k: jnp.asarray(np.array([nd[k] for nd in nodes], np.float32))  # noqa: E731
    i32 = lambda k: jnp.asarray(np.array([nd[k] for nd in nodes], np.int32))  # noqa: E731
    one = lambda a, dt: jnp.asarray(np.asarray(a if n else [0], dt))  # noqa: E731
    g = lambda k: np.array([nd[k] for nd in nodes], np.float64).reshape(len(nodes), -1)  # noqa: E731
    co = g("cos_o")
    ext = g("extent")
    packed = np.concatenate([g("center"), ext, g("flux"), g("axis"), co, np.sqrt(np.maximum(0, 1 - co**2)),
                             (ext**2).sum(1, keepdims=True), ext.max(1, keepdims=True)], 1)
    return LightBVH(packed=jnp.asarray(packed.astype(np.float32)),
        center=f32("center"), extent=f32("extent"), flux=f32("flux"), axis=f32("axis"), cos_o=f32("cos_o"),
        right=i32("right"), first=i32("first"), count=i32("count"), perm=one(perm, np.int32),
        bits_lo=one((bits & np.uint64(0xFFFFFFFF)).astype(np.uint32), np.uint32),
        bits_hi=one((bits >> np.uint64(32)).astype(np.uint32), np.uint32),
        depth_of=one(depth_of, np.int32), leaf_count=one(np.maximum(leaf_count, 1), np.int32),
        n_local=n, n_infinite=n_infinite, max_depth=int(max_depth))


def build_for_scene(scene) -> LightBVH:
    """Light BVH over the scene's local lights (emissive triangles, then point lights)."""
    f = scene.features
    los, his, axs, coss = [], [], [], []
    if f.n_emissive:
        tv = np.asarray(scene.tri_verts)[np.asarray(scene.light_tri)]
        los.append(tv.min(1))
        his.append(tv.max(1))
        axs.append(np.asarray(scene.tri_normal)[np.asarray(scene.light_tri)])
        two = np.asarray(scene.light_two_sided) > 0
        coss.append(np.where(two, -1.0, 1.0))
    if f.n_points:
        p = np.asarray(scene.point_pos)
        los.append(p)
        his.append(p)
        axs.append(np.tile([0.0, 1.0, 0.0], (len(p), 1)))
        coss.append(np.full(len(p), -1.0))
    if not los:
        return build_light_bvh(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
                               np.zeros(0), n_infinite=int(f.has_sun) + int(f.has_env))
    flux = np.asarray(scene.light_power)[: f.n_local]
    return build_light_bvh(np.concatenate(los), np.concatenate(his), flux, np.concatenate(axs),
                           np.concatenate(coss), n_infinite=int(f.has_sun) + int(f.has_env))


# ---------------------------------------------------------------------------------------------------
# Traversal and pmf (JAX)


def _node_rows(b: LightBVH, node):
    """Gather the packed float record of ``node`` (N,) -> (N, 14) in one gather."""
    return b.packed[jnp.clip(node, 0, b.packed.shape[0] - 1)]


def importance(b: LightBVH, node, x, n):
    """Falcor's node importance at shading points x (N,3) with normals n (N,3) (one-sided receivers).

    Written without inverse trigonometry: every angle bound is an identity on (cos, sin) pairs.
    """
    r = _node_rows(b, node)
    cx, cy, cz = r[:, 0] - x[:, 0], r[:, 1] - x[:, 1], r[:, 2] - x[:, 2]
    flux, ax, ay, az, cos_o, sin_o, r2, emax = (r[:, k] for k in range(6, 14))
    d2 = cx * cx + cy * cy + cz * cz
    inside = d2 <= r2
    d2s = jnp.where(d2 > 0, d2, 1.0)
    inv_d = jax.lax.rsqrt(d2s)
    sin_b2 = jnp.clip(r2 / d2s, 0.0, 1.0)
    sin_b = jnp.sqrt(sin_b2)
    cos_b = jnp.sqrt(1.0 - sin_b2)
    # NdotL bound: cos(max(0, theta_l - theta_b)), theta_l = angle(n, c - x).
    cos_l = jnp.clip((n[:, 0] * cx + n[:, 1] * cy + n[:, 2] * cz) * inv_d, -1.0, 1.0)
    sin_l = jnp.sqrt(jnp.maximum(0.0, 1.0 - cos_l * cos_l))
    ndotl = jnp.where(cos_l >= cos_b, 1.0, jnp.clip(cos_l * cos_b + sin_l * sin_b, 0.0, 1.0))
    ndotl = jnp.where(inside, 1.0, ndotl)
    # Orientation bound: cos(max(0, theta - theta_o - theta_b)) clipped at 0 (theta_e = pi/2).
    cos_t = jnp.clip(-(ax * cx + ay * cy + az * cz) * inv_d, -1.0, 1.0)
    sin_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - cos_t * cos_t))
    cos_x = cos_o * cos_b - sin_o * sin_b  # theta_x = theta_o + theta_b
    sin_x = sin_o * cos_b + cos_o * sin_b
    full = (cos_o <= -1.0) | inside | (sin_x < 0) | ((sin_x <= 0) & (cos_x < 0))
    orient = jnp.where(cos_t >= cos_x, 1.0, jnp.maximum(0.0, cos_t * cos_x + sin_t * sin_x))
    orient = jnp.where(full, 1.0, orient)
    dc2 = jnp.maximum(d2, emax * emax)
    return flux * ndotl * orient / jnp.where(dc2 > 0, dc2, 1.0)


def _child_weights(b: LightBVH, left, right, x, n):
    """Importances of both children; where both are 0 (the parent's bound was looser), fall back to
    flux, then to 1/2, so that no branch dies: the pmfs of all lights then sum to one at every (x, n)."""
    il = importance(b, left, x, n)
    ir = importance(b, right, x, n)
    dead = il + ir <= 0
    il = jnp.where(dead, b.flux[left], il)
    ir = jnp.where(dead, b.flux[right], ir)
    dead = il + ir <= 0
    return jnp.where(dead, 1.0, il), jnp.where(dead, 1.0, ir)


def _p_tree(b: LightBVH, local_only: bool = False):
    if local_only:
        return 1.0
    return 1.0 / (b.n_infinite + 1) if b.n_local > 0 else 0.0


def sample(b: LightBVH, x, n, u, local_only: bool = False):
    """Returns (light index int32, pmf). Infinite lights occupy indices n_local.. n_local + n_inf - 1.

    ``local_only``: sample the tree alone (probability 1), never an infinite light.
    """
    shape = u.shape
    p_tree = _p_tree(b, local_only)
    if b.n_local == 0:
        k = jnp.minimum((u * b.n_infinite).astype(jnp.int32), b.n_infinite - 1)
        return k, jnp.full(shape, 1.0 / b.n_infinite)
    in_tree = u < p_tree
    u_t = jnp.clip(u / p_tree, 0.0, 1.0 - 2.0**-24)
    n_nodes = b.right.shape[0]

    def step(_, carry):
        node, p, uu = carry
        inner = b.right[node] >= 0
        left = jnp.clip(node + 1, 0, n_nodes - 1)
        right = jnp.clip(b.right[node], 0, n_nodes - 1)
        il, ir = _child_weights(b, left, right, x, n)
        pl = il / (il + ir)
        go_l = uu < pl
        q = jnp.where(go_l, pl, 1.0 - pl)
        uu_n = jnp.where(go_l, uu / jnp.where(pl > 0, pl, 1.0), (uu - pl) / jnp.where(pl < 1, 1.0 - pl, 1.0))
        uu_n = jnp.clip(uu_n, 0.0, 1.0 - 2.0**-24)
        p_n = p * q
        return (jnp.where(inner, jnp.where(go_l, left, right), node), jnp.where(inner, p_n, p),
                jnp.where(inner, uu_n, uu))

    node0 = jnp.zeros(shape, jnp.int32)
    node, p, uu = jax.lax.fori_loop(0, b.max_depth, step, (node0, jnp.ones(shape), u_t))
    cnt = jnp.maximum(b.count[node], 1)
    j = jnp.minimum((uu * cnt).astype(jnp.int32), cnt - 1)
    light = b.perm[jnp.clip(b.first[node] + j, 0, b.n_local - 1)]
    p_local = p * p_tree / cnt
    if b.n_infinite == 0 or local_only:
        return light, p_local
    k = b.n_local + jnp.minimum(((u - p_tree) / (1.0 - p_tree) * b.n_infinite).astype(jnp.int32),
                                b.n_infinite - 1)
    return (jnp.where(in_tree, light, jnp.clip(k, b.n_local, b.n_local + b.n_infinite - 1)),
            jnp.where(in_tree, p_local, (1.0 - p_tree) / b.n_infinite))


def pmf(b: LightBVH, x, n, index, local_only: bool = False):
    """Probability that ``sample`` picks light ``index`` at (x, n): replays its bit trail."""
    shape = jnp.shape(index)
    p_tree = _p_tree(b, local_only)
    n_total = b.n_local if local_only else b.n_local + b.n_infinite
    valid = (index >= 0) & (index < n_total)
    p_inf = jnp.where(index >= b.n_local, (1.0 - p_tree) / max(b.n_infinite, 1), 0.0) if not local_only else 0.0
    if b.n_local == 0:
        return jnp.where(valid, p_inf, 0.0)
    li = jnp.clip(index, 0, b.n_local - 1)
    lo, hi, depth = b.bits_lo[li], b.bits_hi[li], b.depth_of[li]
    n_nodes = b.right.shape[0]

    def step(k, carry):
        node, p = carry
        active = k < depth
        left = jnp.clip(node + 1, 0, n_nodes - 1)
        right = jnp.clip(b.right[node], 0, n_nodes - 1)
        word = jnp.where(k < 32, lo, hi)
        sh = jnp.where(k < 32, k, k - 32).astype(jnp.uint32)
        go_r = ((word >> sh) & jnp.uint32(1)) == 1
        il, ir = _child_weights(b, left, right, x, n)
        q = jnp.where(go_r, ir, il) / (il + ir)
        return jnp.where(active, jnp.where(go_r, right, left), node), jnp.where(active, p * q, p)

    _, p = jax.lax.fori_loop(0, b.max_depth, step, (jnp.zeros(shape, jnp.int32), jnp.ones(shape)))
    p_local = p * p_tree / b.leaf_count[li]
    return jnp.where(valid, jnp.where(index < b.n_local, p_local, p_inf), 0.0)
