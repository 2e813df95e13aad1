"""Host-side binned-SAH BVH builder (numpy, level-synchronous and vectorised) with a disk cache.

All nodes of one tree level are split at once: primitives are kept in a permutation where every node
owns a contiguous range, centroids are binned per node and axis with ``bincount`` / ``ufunc.at``, the
SAH cost of every bin boundary comes from prefix scans, and a stable sort partitions the ranges.  The
tree is then renumbered depth-first (left child = i + 1) and flattened into arrays.
"""
from __future__ import annotations

import hashlib
import logging
import os
import pathlib
import time

import numpy as np

log = logging.getLogger(__name__)

BUILD_VERSION = 3
N_BINS = 16
MEDIAN_DEPTH = 48  # below this depth, split by object median (bounds the tree depth)


def cache_dir() -> pathlib.Path:
    root = os.environ.get("RESTIRJAX_CACHE")
    if root:
        return pathlib.Path(root) / "bvh"
    return pathlib.Path.home() / ".cache" / "restirjax" / "bvh"


def _box_area(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _seg_reduce(a, offsets, fn):
    return fn.reduceat(a, offsets, axis=0)


def build_bvh(tri_verts: np.ndarray, leaf_size: int = 4, n_bins_max: int = N_BINS) -> dict:
    """Build a BVH over ``tri_verts (T, 3, 3)``.  Returns a dict of flat numpy arrays (see Accel)."""
    tv = np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    n = tv.shape[0]
    if n == 0:
        raise ValueError("cannot build a BVH over zero triangles")
    lo = tv.min(axis=1)
    hi = tv.max(axis=1)
    cen = 0.5 * (lo + hi)
    perm = np.arange(n, dtype=np.int64)

    # node records in creation (BFS) order
    cap = 2 * n + 1
    start = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    node_lo = np.zeros((cap, 3), np.float32)
    node_hi = np.zeros((cap, 3), np.float32)
    count[0] = n
    node_lo[0], node_hi[0] = lo.min(0), hi.max(0)
    nn = 1
    depth = 0
    active = np.array([0] if n > leaf_size else [], np.int64)
    levels = [np.array([0], np.int64)]
    while len(active):
        starts = start[active]
        counts = count[active]
        k = len(active)
        offs = np.concatenate([[0], np.cumsum(counts)[:-1]])
        m = int(counts.sum())
        seg = np.repeat(np.arange(k), counts)
        local = np.arange(m) - offs[seg]
        pos = starts[seg] + local
        prims = perm[pos]
        c = cen[prims]
        plo, phi = lo[prims], hi[prims]
        cmin = _seg_reduce(c, offs, np.minimum)
        cmax = _seg_reduce(c, offs, np.maximum)
        ext = cmax - cmin

        best_cost = np.full(k, np.inf)
        best_axis = np.zeros(k, np.int64)
        best_bin = np.zeros(k, np.int64)
        bins_axis = []
        if depth < MEDIAN_DEPTH:
            # fewer bins once the typical node is small (most of the work is in the deep levels)
            n_bins = int(min(n_bins_max, max(4, np.percentile(counts, 75))))
            for a in range(3):
                scale = np.where(ext[:, a] > 0, n_bins / np.where(ext[:, a] > 0, ext[:, a], 1.0), 0.0)
                b = np.clip(((c[:, a] - cmin[seg, a]) * scale[seg]).astype(np.int64), 0, n_bins - 1)
                bins_axis.append(b)
                key = seg * n_bins + b
                cnt = np.bincount(key, minlength=k * n_bins).reshape(k, n_bins)
                blo = np.empty((k * n_bins, 3), np.float32)
                bhi = np.empty((k * n_bins, 3), np.float32)
                for j in range(3):
                    col = np.full(k * n_bins, np.inf, np.float32)
                    np.minimum.at(col, key, plo[:, j])
                    blo[:, j] = col
                    col = np.full(k * n_bins, -np.inf, np.float32)
                    np.maximum.at(col, key, phi[:, j])
                    bhi[:, j] = col
                blo = blo.reshape(k, n_bins, 3)
                bhi = bhi.reshape(k, n_bins, 3)
                llo = np.minimum.accumulate(blo, axis=1)[:, :-1]
                lhi = np.maximum.accumulate(bhi, axis=1)[:, :-1]
                rlo = np.minimum.accumulate(blo[:, ::-1], axis=1)[:, ::-1][:, 1:]
                rhi = np.maximum.accumulate(bhi[:, ::-1], axis=1)[:, ::-1][:, 1:]
                lc = np.cumsum(cnt, axis=1)[:, :-1]
                rc = counts[:, None] - lc
                with np.errstate(invalid="ignore"):
                    la = np.where(lc > 0, _box_area(llo, lhi), 0.0)
                    ra = np.where(rc > 0, _box_area(rlo, rhi), 0.0)
                cost = (la * lc + ra * rc).astype(np.float64)
                cost = np.where((lc > 0) & (rc > 0), cost, np.inf)
                ib = np.argmin(cost, axis=1)
                cb = cost[np.arange(k), ib]
                better = cb < best_cost
                best_cost = np.where(better, cb, best_cost)
                best_axis = np.where(better, a, best_axis)
                best_bin = np.where(better, ib, best_bin)
        use_sah = np.isfinite(best_cost)
        if bins_axis:
            bsel = np.choose(best_axis[seg], bins_axis)
            side_sah = bsel > best_bin[seg]
        else:
            side_sah = np.zeros(m, bool)
        side_med = local >= (counts[seg] // 2)
        if not use_sah.all():
            # object median along the longest centroid axis for nodes without a SAH split
            ax_l = np.argmax(ext, axis=1)
            keyv = c[np.arange(m), ax_l[seg]]
            order_m = np.lexsort((keyv, seg))
            rank = np.empty(m, np.int64)
            rank[order_m] = np.arange(m)
            side_med = (rank - offs[seg]) >= (counts[seg] // 2)
        side = np.where(use_sah[seg], side_sah, side_med)
        order = np.argsort(seg * 2 + side.astype(np.int64), kind="stable")
        new_prims = prims[order]
        perm[pos] = new_prims
        n_l = np.bincount(seg, weights=~side, minlength=k).astype(np.int64)
        child_counts = np.stack([n_l, counts - n_l], 1).reshape(-1)
        child_starts = np.stack([starts, starts + n_l], 1).reshape(-1)
        c_offs = np.concatenate([[0], np.cumsum(child_counts)[:-1]])
        clo = _seg_reduce(lo[new_prims], c_offs, np.minimum)
        chi = _seg_reduce(hi[new_prims], c_offs, np.maximum)
        ids = nn + np.arange(2 * k)
        left[active] = ids[0::2]
        right[active] = ids[1::2]
        start[ids] = child_starts
        count[ids] = child_counts
        node_lo[ids] = clo
        node_hi[ids] = chi
        nn += 2 * k
        depth += 1
        levels.append(ids)
        active = ids[child_counts > leaf_size]

    left, right, start, count = left[:nn], right[:nn], start[:nn], count[:nn]
    blo, bhi = node_lo[:nn].astype(np.float64), node_hi[:nn].astype(np.float64)
    inner = left >= 0
    # subtree sizes bottom-up, then depth-first numbering top-down
    size = np.ones(nn, np.int64)
    for ids in reversed(levels):
        ids = ids[inner[ids]]
        size[ids] = 1 + size[left[ids]] + size[right[ids]]
    dfs = np.zeros(nn, np.int64)
    for ids in levels:
        ids = ids[inner[ids]]
        dfs[left[ids]] = dfs[ids] + 1
        dfs[right[ids]] = dfs[ids] + 1 + size[left[ids]]
    # pad boxes a little so that f32 slab tests stay conservative
    ext = np.maximum(bhi - blo, 0.0)
    pad = 1e-6 * ext + 1e-6 * np.abs(np.concatenate([blo, bhi], 1)).max(1, keepdims=True) + 1e-30
    blo_p, bhi_p = blo - pad, bhi + pad
    nodes_f = np.zeros((nn, 12), np.float32)
    nodes_i = np.zeros((nn, 2), np.int32)
    ii = np.nonzero(inner)[0]
    nodes_f[dfs[ii], 0:3] = blo_p[left[ii]]
    nodes_f[dfs[ii], 3:6] = bhi_p[left[ii]]
    nodes_f[dfs[ii], 6:9] = blo_p[right[ii]]
    nodes_f[dfs[ii], 9:12] = bhi_p[right[ii]]
    nodes_i[dfs[ii], 0] = dfs[right[ii]]
    lf = np.nonzero(~inner)[0]
    nodes_i[dfs[lf], 0] = start[lf]
    nodes_i[dfs[lf], 1] = count[lf]
    max_depth = depth
    return dict(nodes_f=nodes_f, nodes_i=nodes_i, prim_id=perm.astype(np.int32),
                tris=tv[perm].reshape(-1, 9), max_depth=np.int64(max_depth),
                leaf_size=np.int64(leaf_size))


def cached_build(tri_verts: np.ndarray, key: str = "", leaf_size: int = 4, use_cache: bool = True) -> dict:
    tv = np.ascontiguousarray(np.asarray(tri_verts, np.float32))
    if not key:
        key = hashlib.sha256(tv.tobytes()).hexdigest()[:16]
    fname = cache_dir() / f"{key}_n{tv.shape[0]}_l{leaf_size}_v{BUILD_VERSION}.npz"
    if use_cache and fname.exists():
        try:
            with np.load(fname) as z:
                out = {k: z[k] for k in z.files}
            if out["prim_id"].shape[0] == tv.shape[0]:
                out["tris"] = tv.reshape(-1, 3, 3)[out["prim_id"]].reshape(-1, 9)
                log.info("BVH cache hit %s", fname)
                return out
        except Exception as e:  # noqa: BLE001 - a broken cache file is rebuilt
            log.warning("ignoring unreadable BVH cache %s: %s", fname, e)
    t0 = time.perf_counter()
    out = build_bvh(tv, leaf_size=leaf_size)
    log.info("built BVH over %d triangles (%d nodes, depth %d) in %.2fs", tv.shape[0],
             out["nodes_i"].shape[0], int(out["max_depth"]), time.perf_counter() - t0)
    if use_cache:
        try:
            fname.parent.mkdir(parents=True, exist_ok=True)
            tmp = fname.with_suffix(f".tmp{os.getpid()}.npz")
            np.savez(tmp, **{k: v for k, v in out.items() if k != "tris"})
            os.replace(tmp, fname)
        except OSError as e:
            log.warning("could not write BVH cache %s: %s", fname, e)
    return out
