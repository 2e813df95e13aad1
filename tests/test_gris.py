"""GRIS building blocks of ``restir_pt`` (restirjax/restir/gris.py; pathtracing.md §4, §7 T11), CPU, fixed seeds.

* reconnection shift: identity shift has |J| = 1 and reproduces F; base -> offset -> base returns the base's
  F, p_prev, p_rc, g_rc and rc vertex; J(x->y) J(y->x) = 1 +- 1e-3; failures (J = 0 / NaN / inf) are masked;
  an environment rc edge keeps its direction with geometric factor 1;
* finite differences: the offset/base solid-angle ratio of a 1e-3 rad patch of ω_1 equals the geometric factor;
* MIS: Talbot and pairwise weights equal §4.4's formulas (float64 oracle) and sum to 1 for every y in the
  canonical support; constant 1/M does not (positive control); m_cap 1 and 1e6 keep finite weights;
* hybrid rule: rc_roughness > 1 and rc_spec_max below every material => k = none everywhere; hand-made paths
  give the expected k; the invertibility check;
* reservoir: chi^2 of the selection frequencies against w_i / sum w; W p̂(Y) = sum w and E[F(Y) W] = sum F_i.

Statistical tests reject at ``ALPHA`` (tests/conftest.py) each.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from conftest import ALPHA
from restirjax.bsdf import bsdf_pdf, bsdf_sample
from restirjax.restir import gris
from restirjax.sampling import luminance
from restirjax.scene.scene import CameraSpec, Material, make_scene

N = 4096


def random_scene(seed=0, n_tris=24, n_mats=6, spec_lo=0.0):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-2, 2, (n_tris, 1, 3))
    verts = (c + rng.normal(0, 0.6, (n_tris, 3, 3))).reshape(-1, 3)
    faces = np.arange(3 * n_tris).reshape(-1, 3)
    spec = rng.uniform(spec_lo, 1.0, n_mats)
    spec[0] = max(spec_lo, 0.0) if spec_lo > 0 else 0.0  # one Lambertian material unless told otherwise
    mats = [Material(albedo=tuple(rng.uniform(0.2, 0.9, 3)), specular=float(spec[i]),
                     roughness=float(rng.uniform(0.05, 1.0))) for i in range(n_mats)]
    sc = make_scene(verts, faces, rng.integers(0, n_mats, n_tris), mats, CameraSpec(origin=(0, 0, -8), target=(0, 0, 0)))
    assert sc.features.has_glossy
    return sc


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _hemi(rng, n_axis, cos_min):
    """Random unit directions around ``n_axis`` (N, 3) with cos >= cos_min."""
    out = np.zeros_like(n_axis)
    todo = np.ones(len(n_axis), bool)
    while todo.any():
        d = _unit(rng.normal(size=(todo.sum(), 3)))
        d = np.where((np.sum(d * n_axis[todo], -1) < 0)[:, None], -d, d)
        ok = np.sum(d * n_axis[todo], -1) >= cos_min
        idx = np.nonzero(todo)[0][ok]
        out[idx] = d[ok]
        todo[idx] = False
    return out


def _vertex_near(rng, x_k, side_n, cos_min=0.15):
    """A scattering vertex in front of x_k (on side_n's side): position, normal facing x_k, wo, material."""
    n = len(x_k)
    pos = x_k + _hemi(rng, side_n, cos_min) * rng.uniform(0.3, 2.5, (n, 1))
    to_k = _unit(x_k - pos)
    nrm = _hemi(rng, to_k, 0.3)  # the normal sees x_k at cos >= 0.3
    wo = _hemi(rng, nrm, 0.15)
    return pos, nrm, wo


def base_config(sc, seed, n=N):
    """Random base paths x_1 -> x_2 (rc vertex, k = 2) and offset primary hits y_1 on the same side of x_2."""
    rng = np.random.default_rng(seed)
    T = sc.features.n_tris
    tri = rng.integers(0, T, n)
    u = rng.uniform(0.05, 0.95, (n, 2))
    su = np.sqrt(u[:, 0])
    bary = np.stack([su * (1 - u[:, 1]), su * u[:, 1]], -1)
    x_k, ng, _ = (np.asarray(a) for a in gris.rc_vertex(sc, jnp.asarray(tri), jnp.asarray(bary, jnp.float32)))
    x_k = x_k.astype(np.float64)
    side = np.where(rng.uniform(size=(n, 1)) < 0.5, -1.0, 1.0) * ng
    x1, n1, wo1 = _vertex_near(rng, x_k, side)
    y1, ny, woy = _vertex_near(rng, x_k, side)
    m1 = rng.integers(0, sc.features.n_materials, n)
    my = rng.integers(0, sc.features.n_materials, n)
    mk = np.asarray(sc.tri_mat)[tri]
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    # ω_k: BSDF-sampled at x_k (wo towards x_1) on half the lanes, an NEE direction on the other half
    wo_k = f32(_unit(x1 - x_k))
    n_k = f32(side)
    ws, ps = bsdf_sample(sc, jnp.asarray(mk), n_k, wo_k, f32(rng.uniform(size=(n, 3))))
    w_nee = f32(_hemi(rng, side, 0.1))
    length = rng.integers(3, 6, n)  # last edge starts at x_2 when len = 3
    nee_last = rng.uniform(size=n) < 0.5
    nee = nee_last & (length == 3)
    rc_wi = jnp.where(jnp.asarray(nee)[:, None], w_nee, ws)
    p_rc = bsdf_pdf(sc, jnp.asarray(mk), n_k, wo_k, rc_wi)
    light = np.where(nee_last, rng.choice([gris.LIGHT_TRI, gris.LIGHT_POINT, gris.LIGHT_ENV], n),
                     rng.choice([gris.LIGHT_TRI, gris.LIGHT_ENV], n))
    d1 = x_k - x1
    t = np.linalg.norm(d1, axis=-1)
    p_prev = bsdf_pdf(sc, jnp.asarray(m1), f32(n1), f32(wo1), f32(d1 / t[:, None]))
    g_rc = np.abs(np.sum(ng * d1, -1)) / t ** 3
    r = gris.empty(n).replace(
        len=jnp.asarray(length, jnp.uint8), k_rc=jnp.full((n,), 2, jnp.uint8),
        flags=gris.make_flags(jnp.asarray(nee_last), jnp.asarray(light)), src_pix=jnp.arange(n, dtype=jnp.int32),
        rc_tri=jnp.asarray(tri, jnp.int32), rc_bary=f32(bary), rc_wi=rc_wi, rc_L=f32(rng.uniform(0.1, 3.0, (n, 3))),
        p_prev=p_prev, p_rc=p_rc, g_rc=f32(g_rc), p_l=f32(rng.uniform(0.05, 5.0, n)))
    X = (f32(x1), f32(n1), jnp.asarray(m1, jnp.int32), f32(wo1))
    Y = (f32(y1), f32(ny), jnp.asarray(my, jnp.int32), f32(woy))
    return r, X, Y, x_k


_shift = jax.jit(gris.reconnect_reservoir, static_argnums=())


@pytest.fixture(scope="module")
def scene():
    return random_scene(0)


def test_identity_shift_has_unit_jacobian(scene):
    r, X, _, _ = base_config(scene, 1)
    s = _shift(scene, *X, r)
    v = np.asarray(s.valid)
    assert v.mean() > 0.9, v.mean()
    # float32 rounding of pdfs recomputed from rc_bary-derived positions: a few ulps
    np.testing.assert_allclose(np.asarray(s.J)[v], 1.0, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(s.p_prev)[v], np.asarray(r.p_prev)[v], rtol=1e-4)


def test_reconnection_round_trip(scene):
    r0, X, Y, x_k = base_config(scene, 2)
    rb = gris.apply_shift(r0, _shift(scene, *X, r0))  # the base path's own F (identity shift)
    s1 = _shift(scene, *Y, rb)  # base -> offset
    ro = gris.apply_shift(rb, s1)
    s2 = _shift(scene, *X, ro)  # offset -> base (the inverse shift reads the offset's stored p_prev, p_rc, g_rc)
    v = np.asarray(rb.valid & s1.valid)
    print("valid fraction", v.mean())
    assert v.mean() > 0.5, v.mean()
    assert np.array_equal(np.asarray(s2.valid)[v], np.ones(v.sum(), bool))
    prod = np.asarray(s1.J * s2.J)[v]
    print("max |J J^-1 - 1| =", np.abs(prod - 1).max())
    assert np.all(np.abs(prod - 1) <= 1e-3), np.abs(prod - 1).max()  # spec T11's 1e-3 (float32 pdf ratios)
    # the base's quantities come back (float32: products of ~10 rounded factors)
    np.testing.assert_allclose(np.asarray(s2.F)[v], np.asarray(rb.F)[v], rtol=1e-3)
    for f in ("p_prev", "p_rc", "g_rc"):
        np.testing.assert_allclose(np.asarray(getattr(s2, f))[v], np.asarray(getattr(rb, f))[v], rtol=1e-3, err_msg=f)
    # the rc vertex is kept; the visibility rays end at it (positions to 1e-4 scale, spec T11)
    scale = float(scene.scale)
    for s in (s1, s2):
        reach = np.linalg.norm(x_k[v] - np.asarray(s.ray_o)[v], axis=-1)
        end = np.asarray(s.ray_o, np.float64)[v] + np.asarray(s.ray_d, np.float64)[v] * reach[:, None]
        assert np.abs(end - x_k[v]).max() <= 1e-4 * scale  # aimed at x_k from the offset origin
        assert np.all(np.asarray(s.ray_tmax)[v] < reach)
    # J's three factors multiply to J; F' p̂ consistency
    np.testing.assert_allclose(np.asarray(s1.J_prev * s1.J_geom * s1.J_rc)[v], np.asarray(s1.J)[v], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ro.p_hat)[v], np.asarray(luminance(s1.F))[v], rtol=1e-6)
    # NEE at x_2 keeps its light PSS: the x_k factor is exactly 1 there
    nee = np.asarray(gris.flag_nee(r0.flags) & (r0.len == 3))
    assert np.all(np.asarray(s1.J_rc)[v & nee] == 1.0)
    assert not np.all(np.asarray(s1.J_rc)[v & ~nee] == 1.0)


def test_reconnection_failures_are_masked(scene):
    r, X, Y, x_k = base_config(scene, 3, n=8)
    y_x, y_n, y_m, y_wo = Y
    x_k32 = jnp.asarray(x_k, jnp.float32)
    y_x = y_x.at[0].set(x_k32[0])  # y == x_k: distance 0
    y_n = y_n.at[1].set(-y_n[1])  # x_k below y's surface: cos <= 0
    r = r.replace(p_prev=r.p_prev.at[2].set(0.0),  # J = inf
                  rc_L=r.rc_L.at[3].set(jnp.nan),  # F' NaN
                  g_rc=r.g_rc.at[4].set(0.0),  # J = inf
                  len=r.len.at[5].set(0))  # empty reservoir
    s = _shift(scene, y_x, y_n, y_m, y_wo, r)
    assert not np.any(np.asarray(s.valid)[:6])
    for leaf in jax.tree.leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    assert np.all(np.asarray(s.J)[:6] == 0) and np.all(np.asarray(s.ray_tmax)[:6] == 0)


def test_env_rc_edge_keeps_direction(scene):
    r0, X, Y, _ = base_config(scene, 4, n=256)
    rng = np.random.default_rng(5)
    d = jnp.asarray(_hemi(rng, np.asarray(X[1], np.float64), 0.2), jnp.float32)  # escaping ω_1 above x_1
    r0 = r0.replace(flags=gris.make_flags(jnp.zeros(256, bool), jnp.full(256, gris.LIGHT_ENV), jnp.ones(256, bool)), len=jnp.full((256,), 2, jnp.uint8),
                    rc_wi=d, rc_tri=jnp.full((256,), -1, jnp.int32),
                    p_prev=bsdf_pdf(scene, X[2], X[1], X[3], d), g_rc=jnp.ones(256))
    Yd = (Y[0], jnp.asarray(_hemi(rng, np.asarray(d, np.float64), 0.2), jnp.float32), Y[2], Y[3])  # y sees d
    rb = gris.apply_shift(r0, _shift(scene, *X, r0))
    s1 = _shift(scene, *Yd, rb)
    s2 = _shift(scene, *X, gris.apply_shift(rb, s1))
    v = np.asarray(rb.valid & s1.valid)
    assert v.mean() > 0.5
    np.testing.assert_array_equal(np.asarray(s1.wi)[v], np.asarray(d)[v])
    assert np.all(np.asarray(s1.J_geom)[v] == 1) and np.all(np.asarray(s1.J_rc)[v] == 1)
    assert np.all(np.isinf(np.asarray(s1.ray_tmax)[v]))
    np.testing.assert_allclose(np.asarray(s1.J * s2.J)[v], 1.0, atol=1e-3)  # spec T11's tolerance
    np.testing.assert_allclose(np.asarray(s2.F)[v], np.asarray(rb.F)[v], rtol=1e-3)


def _solid_angle(o, a, b, c):
    """Solid angle of triangle (a, b, c) seen from o (Van Oosterom & Strackee 1983), float64."""
    A, B, C = a - o, b - o, c - o
    la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (A, B, C))
    num = np.abs(np.sum(A * np.cross(B, C), -1))
    den = la * lb * lc + np.sum(A * B, -1) * lc + np.sum(A * C, -1) * lb + np.sum(B * C, -1) * la
    return 2.0 * np.arctan2(num, den)


def test_geometric_factor_finite_difference(scene):
    n = 512
    r, X, Y, x_k = base_config(scene, 6, n=n)
    s = _shift(scene, *Y, r)
    v = np.asarray(s.valid)
    x1 = np.asarray(X[0], np.float64)
    y1 = np.asarray(Y[0], np.float64)
    ng = np.asarray(scene.tri_normal, np.float64)[np.asarray(r.rc_tri)]
    w1 = _unit(x_k - x1)
    e1 = _unit(np.cross(w1, np.where(np.abs(w1[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])))
    e2 = np.cross(w1, e1)
    delta = 1e-3  # rad (spec T11)

    def hit(w):  # the plane of x_k's triangle along w from x_1
        t = np.sum((x_k - x1) * ng, -1) / np.sum(w * ng, -1)
        return x1 + t[:, None] * w

    # central differences: the quad hit by ω_1 tilted by +-delta about e1 and e2 is centred on x_k to first order,
    # so the solid-angle ratio of the finite patch differs from the differential one at second order only
    A, B, C, D = (hit(math.cos(delta) * w1 + math.sin(delta) * sg * e) for sg, e in ((1, e1), (1, e2), (-1, e1), (-1, e2)))

    def quad(o):
        return _solid_angle(o, A, B, C) + _solid_angle(o, A, C, D)

    ratio = quad(y1) / quad(x1)
    J_geom = np.asarray(s.J_geom, np.float64)
    err = np.abs(ratio[v] / J_geom[v] - 1)
    print("FD geometric factor: max rel err", err.max(), "median", np.median(err))
    assert v.mean() > 0.5
    assert err.max() < 0.01  # spec T11: 1 % (second-order patch error plus float32 rounding of J_geom)


def _onb(n):
    """sampling.onb in float64 (Duff et al. 2017)."""
    sg = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sg + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sg * n[:, 0] ** 2 * a, sg * b, -sg * n[:, 0]], -1)
    bb = np.stack([b, sg + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return t, bb


def _cos_warp(u, n):
    t, b = _onb(n)
    r, phi = np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
    z = np.sqrt(np.maximum(0.0, 1 - u[:, 0]))
    return (r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b + z[:, None] * n


def _cos_warp_inv(w, n):
    t, b = _onb(n)
    lx, ly = np.sum(w * t, -1), np.sum(w * b, -1)
    return np.stack([lx * lx + ly * ly, np.mod(np.arctan2(ly, lx) / (2 * np.pi), 1.0)], -1)


def test_pss_jacobian_of_the_first_two_factors_lambertian(scene):
    """With Lambertian y_1 and x_1 (cosine sampling has a closed-form inverse), the PSS map u_1 -> ω_1 -> x_2 ->
    ω'_1 -> u'_1 is explicit: its numeric 2x2 Jacobian determinant must equal J_prev * J_geom (the product the
    reconnection's first two factors claim).  (The third, p_b(ω_2 | x_2, toward y_1)/p_rc, is the same warp argument
    at x_2 with ω_2 fixed.)"""
    assert float(scene.mat_specular[0]) == 0.0
    n = 512
    r, X, Y, x_k = base_config(scene, 8, n=n)
    X = (X[0], X[1], jnp.zeros(n, jnp.int32), X[3])
    Y = (Y[0], Y[1], jnp.zeros(n, jnp.int32), Y[3])
    d = x_k - np.asarray(X[0], np.float64)
    r = r.replace(p_prev=bsdf_pdf(scene, X[2], X[1], X[3], jnp.asarray(_unit(d), jnp.float32)))
    s = _shift(scene, *Y, r)
    v = np.asarray(s.valid)
    x1, n1 = np.asarray(X[0], np.float64), np.asarray(X[1], np.float64)
    y1, ny = np.asarray(Y[0], np.float64), np.asarray(Y[1], np.float64)
    ng = np.asarray(scene.tri_normal, np.float64)[np.asarray(r.rc_tri)]

    def phi(u):  # base PSS u_1 at x_1 -> offset PSS u'_1 at y_1 (x_2 on x_k's plane)
        w = _cos_warp(u, n1)
        t = np.sum((x_k - x1) * ng, -1) / np.sum(w * ng, -1)
        x2 = x1 + t[:, None] * w
        return _cos_warp_inv(_unit(x2 - y1), ny)

    u0 = _cos_warp_inv(_unit(d), n1)
    h = 1e-5
    cols = []
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        du = phi(u0 + e) - phi(u0 - e)
        du[:, 1] = np.mod(du[:, 1] + 0.5, 1.0) - 0.5  # the azimuth wraps at 1
        cols.append(du / (2 * h))
    det = np.abs(cols[0][:, 0] * cols[1][:, 1] - cols[0][:, 1] * cols[1][:, 0])
    ok = v & (u0[:, 0] > 1e-3) & (u0[:, 0] < 1 - 1e-3)  # away from the warp's pole and rim (FD conditioning)
    J12 = np.asarray(s.J_prev * s.J_geom, np.float64)
    err = np.abs(det[ok] / J12[ok] - 1)
    print("PSS 2x2 Jacobian vs J_prev*J_geom: max rel err", err.max(), "median", np.median(err), "lanes", ok.sum())
    assert ok.mean() > 0.5
    assert err.max() < 0.01  # central differences O(h^2) + float32 rounding of the J factors


# ------------------------------------------------------------------------------------------------------------------
# MIS
# ------------------------------------------------------------------------------------------------------------------

def _mis_inputs(seed, n, k):
    rng = np.random.default_rng(seed)
    M = rng.uniform(0.0, 40.0, (n, k)) * (rng.uniform(size=(n, k)) > 0.2)  # zeros included
    p = np.exp(rng.uniform(-8, 8, (n, k))) * (rng.uniform(size=(n, k)) > 0.3)
    M[:, 0] = rng.uniform(0.5, 40.0, n)  # the canonical technique is always present (defensive, §4.5 (2))
    p[:, 0] = np.exp(rng.uniform(-8, 8, n))
    return M, p


def test_talbot_weights_are_the_formula_and_sum_to_one():
    M, p = _mis_inputs(0, 20000, 2)  # {current, previous}
    m = np.asarray(gris.talbot_mis(jnp.asarray(M, jnp.float32), jnp.asarray(p, jnp.float32)), np.float64)
    ref = M * p / np.sum(M * p, -1, keepdims=True)  # §4.4, float64
    np.testing.assert_allclose(m, ref, rtol=1e-5, atol=1e-7)  # float32 products and one division
    s = np.asarray(gris.effective_sum(jnp.asarray(m, jnp.float32), jnp.asarray(p, jnp.float32)))
    np.testing.assert_allclose(s, 1.0, atol=1e-6)  # a float32 sum of two weights
    # more techniques (temporal + several sources) behave the same
    M5, p5 = _mis_inputs(1, 5000, 5)
    m5 = gris.talbot_mis(jnp.asarray(M5, jnp.float32), jnp.asarray(p5, jnp.float32))
    np.testing.assert_allclose(np.asarray(jnp.sum(m5, -1)), 1.0, atol=1e-6)


@pytest.mark.parametrize("K", [1, 3, 6])
def test_pairwise_weights_are_the_formula_and_sum_to_one(K):
    M, p = _mis_inputs(10 + K, 20000, K + 1)
    Mc, pc, Mn, pn = M[:, 0], p[:, 0], M[:, 1:], p[:, 1:]
    mc, mn = (np.asarray(a, np.float64) for a in gris.pairwise_mis(*(jnp.asarray(a, jnp.float32) for a in (Mc, pc, Mn, pn))))
    b = (Mc / K * pc)[:, None]
    a = Mn * pn
    ref_n = a / (a + b) / (K + 1)
    ref_c = (1 + np.sum(b / (b + a), -1)) / (K + 1)
    np.testing.assert_allclose(mn, ref_n, rtol=1e-5, atol=1e-7)  # float32 rounding of each pair ratio
    np.testing.assert_allclose(mc, ref_c, rtol=1e-5)
    tot = mc + np.sum(np.where(pn > 0, mn, 0.0), -1)
    np.testing.assert_allclose(tot, 1.0, atol=1e-5)  # a float32 sum of K + 1 weights
    # fewer active neighbours (K per lane = the active count): still a partition of unity
    act = np.random.default_rng(K).uniform(size=Mn.shape) < 0.6
    mc2, mn2 = gris.pairwise_mis(*(jnp.asarray(a, jnp.float32) for a in (Mc, pc, Mn, pn)), active=jnp.asarray(act))
    np.testing.assert_allclose(np.asarray(mc2 + jnp.sum(mn2, -1)), 1.0, atol=1e-5)
    assert np.all(np.asarray(mn2)[~act] == 0)


def test_constant_mis_is_not_a_partition_of_unity():
    """Positive control: 1/M weights ignore which techniques can produce y, so their effective sum is < 1."""
    M, p = _mis_inputs(3, 20000, 4)
    m = gris.constant_mis(jnp.asarray(M, jnp.float32))
    s = np.asarray(gris.effective_sum(m, jnp.asarray(p, jnp.float32)))
    np.testing.assert_allclose(np.asarray(jnp.sum(m, -1)), 1.0, atol=1e-6)  # they sum to 1 over all techniques...
    bad = np.abs(s - 1) > 1e-3
    print("constant MIS: lanes whose effective sum != 1:", bad.mean(), "min", s.min())
    assert bad.mean() > 0.2 and s.min() < 0.5  # ... but not over those that can produce y


@pytest.mark.parametrize("m_cap", [1.0, 1e6])
def test_m_cap_extremes_keep_finite_weights(m_cap):
    rng = np.random.default_rng(7)
    n = 20000
    Mc = rng.uniform(1.0, 1e3, n).astype(np.float32)
    prev = gris.empty(n).replace(M=jnp.asarray(rng.uniform(0, 1e9, n), jnp.float32))
    Mp = np.asarray(gris.cap_history(prev, jnp.asarray(Mc), m_cap).M)
    assert np.all(Mp <= m_cap * Mc * (1 + 1e-6))
    p = np.exp(rng.uniform(-40, 40, (n, 2))).astype(np.float32)  # p̂ over 1e-17 ... 1e17
    p[rng.uniform(size=n) < 0.2, 1] = 0
    M = np.stack([Mc, Mp], -1)
    m = np.asarray(gris.talbot_mis(jnp.asarray(M), jnp.asarray(p)))
    assert np.all(np.isfinite(m)) and np.all((m >= 0) & (m <= 1))
    np.testing.assert_allclose(m.sum(-1), 1.0, atol=1e-6)
    mc, mn = gris.pairwise_mis(jnp.asarray(Mc), jnp.asarray(p[:, 0]), jnp.asarray(Mp[:, None]), jnp.asarray(p[:, 1:]))
    assert np.all(np.isfinite(np.asarray(mc))) and np.all(np.isfinite(np.asarray(mn)))
    np.testing.assert_allclose(np.asarray(mc + mn[:, 0]), 1.0, atol=1e-6)


def test_heuristic_matches_power_heuristic():
    from restirjax.sampling import power_heuristic
    rng = np.random.default_rng(0)
    a, b = (jnp.asarray(rng.uniform(0, 3, 1000) * (rng.uniform(size=1000) > 0.1), jnp.float32) for _ in range(2))
    assert np.array_equal(np.asarray(gris.h_beta(a, b, 2.0)), np.asarray(power_heuristic(a, b)))
    np.testing.assert_allclose(np.asarray(gris.h_beta(a, b, 3.0) + gris.h_beta(b, a, 3.0))[np.asarray(a + b) > 0], 1.0,
                               rtol=1e-6)  # float32 rounding


# ------------------------------------------------------------------------------------------------------------------
# Hybrid rule
# ------------------------------------------------------------------------------------------------------------------

def _random_paths(sc, seed, n=2048, V=8):
    rng = np.random.default_rng(seed)
    pos = jnp.asarray(rng.uniform(-3, 3, (n, V, 3)), jnp.float32)
    mat = jnp.asarray(rng.integers(0, sc.features.n_materials, (n, V)), jnp.int32)
    length = jnp.asarray(rng.integers(3, V, n), jnp.int32)
    return pos, mat, length


def test_no_rough_vertex_means_pure_replay():
    sc = random_scene(1, spec_lo=0.3)  # every material has specular >= 0.3 (roughness <= 1)
    spec_min = float(np.min(np.asarray(sc.mat_specular)))
    assert float(np.max(np.asarray(sc.mat_roughness))) <= 1.0
    pos, mat, length = _random_paths(sc, 0)
    d_rc = gris.rc_distance_abs(sc, 0.0025)
    k = gris.select_rc_vertex(sc, pos, mat, length, spec_min - 0.01, 1.01, d_rc)
    assert np.all(np.asarray(k) == gris.K_NONE)
    # positive control: the defaults (rc_spec_max 0.5, rc_roughness 0.2) do find vertices in the same paths
    k2 = np.asarray(gris.select_rc_vertex(sc, pos, mat, length, 0.5, 0.2, d_rc))
    assert np.mean(k2 >= 2) > 0.5 and np.all((k2 == 0) | ((k2 >= 2) & (k2 <= np.asarray(length) - 1)))


def test_rc_vertex_rule_by_hand():
    sc = make_scene(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]), np.array([0]),
                    [Material(specular=0.0), Material(specular=0.9, roughness=0.05), Material(specular=0.9, roughness=0.5)],
                    CameraSpec(origin=(0, 0, -3), target=(0, 0, 0)))
    D, G, R = 0, 1, 2  # diffuse, glossy-smooth (not rough), glossy-rough (rough via roughness)
    far = [[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3], [0, 0, 4], [0, 0, 5]]
    near = [[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 2.001], [0, 0, 3], [0, 0, 4]]
    cases = [  # (positions, materials of x_0..x_5, len, expected k)
        (far, [D, D, D, D, D, D], 5, 2),  # x_1, x_2 rough and far apart
        (far, [D, G, D, D, D, D], 5, 3),  # x_1 smooth: (x_1, x_2) fails, (x_2, x_3) holds
        (far, [D, D, G, R, D, D], 5, 4),  # x_2 smooth: first pair with both rough is (x_3, x_4)
        (near, [D, D, D, D, D, D], 5, 2),
        (near, [D, G, D, D, D, D], 5, 4),  # (x_2, x_3) too short: t_3 = 0.001 < d_rc
        (far, [D, D, G, G, G, D], 5, 0),  # x_5 is the light vertex: not a candidate
        (far, [D, G, G, D, D, D], 4, 0),  # (x_3, x_4): x_4 is the last vertex when len = 4
    ]
    pos = jnp.asarray([c[0] for c in cases], jnp.float32)
    mat = jnp.asarray([c[1] for c in cases], jnp.int32)
    length = jnp.asarray([c[2] for c in cases], jnp.int32)
    k = gris.select_rc_vertex(sc, pos, mat, length, 0.5, 0.2, 0.01)
    assert np.asarray(k).tolist() == [c[3] for c in cases]
    # invertibility: the base itself reproduces its k
    x_k = jnp.take_along_axis(pos, jnp.clip(k, 0, 5)[:, None, None], axis=1)[:, 0]
    assert np.all(np.asarray(gris.hybrid_invertible(sc, pos, mat, length, k, x_k, 0.5, 0.2, 0.01)))
    # offsets that break it: an earlier replayed pair qualifies; y_{k-1} not rough; y_{k-1} too close to x_k
    base = jnp.asarray([far], jnp.float32)
    mb = jnp.asarray([[D, G, G, D, D, D]], jnp.int32)  # k = 4 (pairs (1,2), (2,3) fail)
    kb = gris.select_rc_vertex(sc, base, mb, jnp.asarray([5]), 0.5, 0.2, 0.01)
    assert int(kb[0]) == 4
    xk = base[:, 4]
    offs = [
        (base, jnp.asarray([[D, D, D, D, D, D]], jnp.int32), False),  # replayed (y_1, y_2) qualifies -> k would be 2
        (base, jnp.asarray([[D, G, R, D, D, D]], jnp.int32), False),  # replayed (y_2, y_3) qualifies -> k would be 3
        (base, jnp.asarray([[D, G, G, G, D, D]], jnp.int32), False),  # y_3 not rough
        (base.at[:, 3].set(xk - jnp.asarray([0, 0, 0.001])), mb, False),  # |y_3 - x_4| < d_rc
        (base.at[:, 1].set(jnp.asarray([[1.0, 1.0, 1.0]])), mb, True),  # different replayed positions, same k
    ]
    for p_o, m_o, want in offs:
        ok = gris.hybrid_invertible(sc, p_o, m_o, jnp.asarray([5]), kb, xk, 0.5, 0.2, 0.01)
        assert bool(ok[0]) == want, (m_o, want)
    # pure replay (k none) is invertible only if the offset has no qualifying vertex either
    none = jnp.asarray([gris.K_NONE])
    mg = jnp.asarray([[D, G, G, G, G, D]], jnp.int32)
    assert bool(gris.hybrid_invertible(sc, base, mg, jnp.asarray([5]), none, xk, 0.5, 0.2, 0.01)[0])
    assert not bool(gris.hybrid_invertible(sc, base, mb, jnp.asarray([5]), none, xk, 0.5, 0.2, 0.01)[0])


# ------------------------------------------------------------------------------------------------------------------
# Reservoir
# ------------------------------------------------------------------------------------------------------------------

WEIGHTS = np.array([0.5, 2.0, 0.0, 1.0, 4.0, 0.25, 3.0, 1.25])


def _candidates(n, F):
    return [gris.empty(n).replace(len=jnp.full((n,), 3, jnp.uint8), src_pix=jnp.full((n,), i, jnp.int32),
                                  F=jnp.broadcast_to(jnp.asarray(F[i], jnp.float32), (n, 3)))
            for i in range(len(F))]


@jax.jit
def _stream_all(cands, w, p_hat, u):
    r = gris.empty(cands[0].len.shape[0])
    for i, c in enumerate(cands):
        r = gris.stream(r, c, w[i], p_hat[i], u[:, i])
    return gris.finalize(r)


@pytest.mark.stat(1)
def test_stream_selects_proportionally_to_weight():
    n = 200_000
    F = np.ones((len(WEIGHTS), 3))
    u = jax.random.uniform(jax.random.key(0), (n, len(WEIGHTS)))
    w = jnp.asarray(WEIGHTS, jnp.float32)
    r = _stream_all(_candidates(n, F), jnp.broadcast_to(w[:, None], (len(w), n)), jnp.broadcast_to(w[:, None], (len(w), n)), u)
    counts = np.bincount(np.asarray(r.src_pix), minlength=len(WEIGHTS))
    assert counts[WEIGHTS == 0].sum() == 0  # a zero weight is never selected
    nz = WEIGHTS > 0
    expect = n * WEIGHTS[nz] / WEIGHTS.sum()
    chi2 = float(np.sum((counts[nz] - expect) ** 2 / expect))
    crit = stats.chi2.ppf(1 - ALPHA, nz.sum() - 1)
    print(f"chi2 = {chi2:.2f} (df {nz.sum() - 1}, critical {crit:.2f} at false-alarm {ALPHA})")
    assert chi2 < crit
    np.testing.assert_array_equal(np.asarray(r.M), len(WEIGHTS))


@pytest.mark.stat(1)
def test_contribution_weight_is_unbiased():
    rng = np.random.default_rng(1)
    n, C = 100_000, 6
    F = rng.uniform(0.0, 2.0, (C, 3)) * np.array([[1.0, 0.2, 3.0]])  # colours off the luminance axis
    p_hat = luminance(jnp.asarray(F, jnp.float32))  # target lum(F), source density 1: w_i = p̂_i
    w = jnp.broadcast_to(p_hat[:, None], (C, n))
    u = jax.random.uniform(jax.random.key(1), (n, C))
    r = _stream_all(_candidates(n, F), w, w, u)
    # W p̂(Y) = Σ w exactly up to float32 rounding of a sum of 6 terms and one division
    np.testing.assert_allclose(np.asarray(r.W * r.p_hat), float(jnp.sum(p_hat)), rtol=1e-6)
    est = np.asarray(r.F * r.W[:, None], np.float64)
    z = (est.mean(0) - F.sum(0)) / (est.std(0) / math.sqrt(n))
    crit = stats.norm.ppf(1 - (1 - (1 - ALPHA) ** (1 / 3)) / 2)  # Sidak over the 3 channels
    print("E[F(Y) W] z per channel:", z)
    assert np.all(np.abs(z) < crit)


def test_finalize_zero_target_and_bad_weights():
    n = 4
    c = _candidates(n, np.ones((1, 3)))[0]
    r = gris.stream(gris.empty(n), c, jnp.asarray([1.0, jnp.nan, jnp.inf, -1.0]), jnp.asarray([0.0, 1, 1, 1]),
                    jnp.zeros(n))
    assert np.asarray(r.w_sum).tolist() == [1.0, 0.0, 0.0, 0.0]  # NaN / inf / negative weights count as 0
    f = gris.finalize(r)
    assert np.asarray(f.W).tolist() == [0.0] * 4  # lane 0 kept a path with p̂ = 0: W = 0, emptied
    assert not np.any(np.asarray(f.valid))
    assert np.asarray(gris.clamp_m(r.replace(M=jnp.asarray([1.0, 5, 30, 100])), 20.0).M).tolist() == [1, 5, 20, 20]
