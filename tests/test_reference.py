"""The cached cornell_1al reference against an independent plain-numpy Monte-Carlo estimator.

The numpy estimator shares nothing with the renderer but the scene's triangles and camera numbers:
its own camera rays, Moller-Trumbore intersection, area-uniform light sampling without MIS or BSDF
sampling.  Both estimate the same DI quantity (emission seen + one-bounce direct light).  Test:
per 8x8-pixel block and channel, a two-sample Z-test of the block means; Sidak-corrected to a
family-wise false-alarm rate of 0.01, fixed seeds.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

from restirjax.reference import ensure_reference
from restirjax.scene import load_scene

RES = 64
BLOCK = 8
ALPHA = 0.01
NP_SPP = 48
REF_SPP = 256


def _intersect(o, d, tris):
    """Closest hit (t, tri) of rays (N,3) against triangles (T,3,3); Moller-Trumbore in float64."""
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("ntk,tk->nt", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o[:, None, :] - v0[None]
    u = np.einsum("ntk,ntk->nt", s, p) * inv
    q = np.cross(s, e1[None])
    v = np.einsum("nk,ntk->nt", d, q) * inv
    t = np.einsum("tk,ntk->nt", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    t = np.where(hit, t, np.inf)
    idx = np.argmin(t, axis=1)
    return t[np.arange(len(o)), idx], np.where(np.isfinite(t.min(1)), idx, -1)


def numpy_di(scene, res, spp, seed):
    rng = np.random.default_rng(seed)
    tris = np.asarray(scene.tri_verts, np.float64)
    ng = np.asarray(scene.tri_normal, np.float64)
    mat = np.asarray(scene.tri_mat)
    albedo = np.asarray(scene.mat_albedo, np.float64)
    emis = np.asarray(scene.mat_emission, np.float64)
    lt = np.asarray(scene.light_tri)
    la = np.asarray(scene.tri_area, np.float64)[lt]
    area_total = la.sum()
    # Camera from the Cornell facts: (278, 273, -800) looking +z, up +y, vfov 39.3077 deg, right = -x.
    eye = np.array([278.0, 273.0, -800.0])
    th = math.tan(math.radians(39.3077) / 2)
    jj, ii = np.meshgrid(np.arange(res), np.arange(res))
    ii, jj = ii.ravel(), jj.ravel()
    out = np.zeros((spp, res * res, 3))
    for s in range(spp):
        jx, jy = rng.random(res * res), rng.random(res * res)
        sx = (2 * (jj + jx) / res - 1) * th
        sy = (1 - 2 * (ii + jy) / res) * th
        d = np.stack([-sx, sy, np.ones_like(sx)], 1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(eye, d.shape)
        t, tri = _intersect(o, d, tris)
        hit = tri >= 0
        x = o + np.where(hit, t, 0)[:, None] * d
        n = ng[np.maximum(tri, 0)]
        n = np.where((np.einsum("nk,nk->n", n, -d) >= 0)[:, None], n, -n)
        m = mat[np.maximum(tri, 0)]
        L = np.where((hit & (np.einsum("nk,nk->n", ng[np.maximum(tri, 0)], -d) > 0))[:, None], emis[m], 0.0)
        # Light sample: triangle by area, point uniform on it.
        k = np.searchsorted(np.cumsum(la) / area_total, rng.random(len(o)), side="right").clip(0, len(lt) - 1)
        lv = tris[lt[k]]
        a, b = rng.random(len(o)), rng.random(len(o))
        sa = np.sqrt(a)
        y = lv[:, 0] + (sa * (1 - b))[:, None] * (lv[:, 1] - lv[:, 0]) + (sa * b)[:, None] * (lv[:, 2] - lv[:, 0])
        w = y - x
        r = np.linalg.norm(w, axis=1)
        w /= np.maximum(r, 1e-12)[:, None]
        cos_x = np.einsum("nk,nk->n", n, w)
        cos_l = -np.einsum("nk,nk->n", ng[lt[k]], w)
        live = hit & (cos_x > 0) & (cos_l > 0)
        ts, _ = _intersect(x + n * 1e-2, w, tris)
        vis = ts >= r * (1 - 1e-5) - 2e-2
        le = emis[mat[lt[k]]]
        contrib = le * (albedo[m] / math.pi) * (cos_x * cos_l / (r * r) * area_total)[:, None]
        L = L + np.where((live & vis)[:, None], contrib, 0.0)
        out[s] = L
    return out.reshape(spp, res, res, 3)


def block(a):
    h = a.shape[-3] // BLOCK
    return a.reshape(*a.shape[:-3], h, BLOCK, h, BLOCK, 3).mean(axis=(-4, -2))


def test_reference_matches_numpy_bruteforce(results_dir):
    scene = load_scene("cornell_1al")
    ref, var, path = ensure_reference(scene, RES, RES, spp=REF_SPP, results_dir=results_dir)
    assert path.exists() and np.all(np.isfinite(ref))
    # Cached: a second call reads the file instead of rendering.
    ref2, _, path2 = ensure_reference(scene, RES, RES, spp=REF_SPP, results_dir=results_dir)
    assert path2 == path and np.array_equal(ref, ref2)

    samples = numpy_di(scene, RES, NP_SPP, seed=1234)
    np_mean = block(samples.mean(0))
    # Per-block variance of the mean: the pixel samples inside a block are independent.
    np_var = block(samples.var(0, ddof=1)) / (BLOCK * BLOCK) / NP_SPP
    ref_var = block(var) / (BLOCK * BLOCK) / REF_SPP
    z = np.abs(block(ref) - np_mean) / np.sqrt(np_var + ref_var + 1e-20)
    z_crit = stats.norm.ppf(1 - (1 - (1 - ALPHA) ** (1 / z.size)) / 2)
    assert np.all(z < z_crit), (z.max(), z_crit)
    # Not a vacuous test: the image has real signal and the two means are close in aggregate.
    assert ref.mean() > 0.05
    assert abs(ref.mean() / samples.mean() - 1) < 0.02
