"""T7 (pathtracing.md §7): the Lambert + GGX lobe of ``restirjax.bsdf`` on its own (no renderer).

* energy conservation: the directional albedo rho(w_o) = E[f cos / p] (BSDF sampling, albedo 1) is <= 1 + 5 sigma
  for alpha in {0.01, 0.05, 0.2, 0.5, 1}, s in {0, 0.5, 1}, theta_o in {0, 30, 60, 80, 89} deg;
* s = 0: f cos / p is the albedo in every sample (exact up to float32 rounding);
* rho by BSDF sampling equals rho by uniform hemisphere sampling (|z| <= 5, alpha >= 0.05);
* chi^2 of ``bsdf_sample`` against ``bsdf_pdf`` (Mitsuba's test: histogram over (cos theta, phi) against the
  pdf integrated per bin, low bins pooled, one bin for the samples that end the lane);
* reciprocity |f(w_o, w_i) - f(w_i, w_o)| <= 1e-6 f (bit-exact in fact: ``bsdf_eval`` is symmetric by construction);
* T6's sampler extremes: u in {0, 1 - 2^-24}^3 at grazing and normal w_o give finite directions, pdfs and weights.

Statistical tests and their false-alarm rates (fixed seeds): energy conservation, 75 one-sided 5-sigma
tests (normal approximation: 75 x 2.9e-7 = 2e-5 < ALPHA); BSDF vs uniform sampling, 60 two-sided 5-sigma
tests (60 x 5.7e-7 = 3e-5 < ALPHA); chi^2, 19 cases Sidak-corrected to ALPHA (tests/conftest.py).
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from restirjax.sampling import to_world

from conftest import ALPHA

ALPHAS = (0.01, 0.05, 0.2, 0.5, 1.0)
SPECS = (0.0, 0.5, 1.0)
THETAS = (0.0, 30.0, 60.0, 80.0, 89.0)
N_SAMPLES = 1 << 18  # the fast lane; the slow test runs §7's 2^20
N_CHI2 = 1 << 19
NRM = np.array([0.0, 0.0, 1.0])


def lobes(cases, albedo=1.0):
    """A stand-in scene (the fields ``restirjax.bsdf`` reads) with one material per (alpha, s) case."""
    a = np.array([c[0] for c in cases], np.float32)
    s = np.array([c[1] for c in cases], np.float32)
    return types.SimpleNamespace(features=types.SimpleNamespace(has_glossy=True),
                                 mat_albedo=jnp.full((len(cases), 3), albedo, jnp.float32),
                                 mat_roughness=jnp.asarray(a), mat_specular=jnp.asarray(s))


def wo_at(theta_deg, phi=0.0):
    t = math.radians(theta_deg)
    return np.array([math.sin(t) * math.cos(phi), math.sin(t) * math.sin(phi), math.cos(t)])


def _bcast(v, n):
    return jnp.broadcast_to(jnp.asarray(v, jnp.float32), (n, 3))


def _albedo_estimates(scene, mats, wos, key, n, uniform: bool):
    """Per case (row of ``mats`` / ``wos``): mean and standard error of f cos / p (channel 0) over ``n`` samples
    of BSDF sampling, or of uniform hemisphere sampling (p = 1 / 2 pi)."""
    chunk = 1 << 16

    @jax.jit
    def one(mat, wo, k):
        m = jnp.full((chunk,), mat, jnp.int32)
        nrm, w = _bcast(NRM, chunk), _bcast(wo, chunk)
        u = jax.random.uniform(k, (chunk, 3))
        if uniform:
            z = u[:, 0]
            r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
            phi = 2.0 * jnp.pi * u[:, 1]
            wi = to_world(jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], -1), nrm)
            p = jnp.full((chunk,), 1.0 / (2.0 * jnp.pi))
        else:
            wi, p = bsdf_sample(scene, m, nrm, w, u)
        f = bsdf_eval(scene, m, nrm, w, wi)[:, 0]
        c = jnp.maximum(wi[:, 2], 0.0)
        x = jnp.where(p > 0, f * c / jnp.where(p > 0, p, 1.0), 0.0)
        return jnp.sum(x.astype(jnp.float32)), jnp.sum((x * x).astype(jnp.float32)), x

    out = []
    for i, (mat, wo) in enumerate(zip(mats, wos)):
        s1 = s2 = 0.0
        for c in range(n // chunk):
            a, b, _ = one(mat, wo, jax.random.fold_in(key, 1000 * i + c))
            s1, s2 = s1 + float(a), s2 + float(b)
        mean = s1 / n
        out.append((mean, math.sqrt(max(s2 / n - mean * mean, 0.0) / n)))
    return out


GRID = list(itertools.product(ALPHAS, SPECS))


@pytest.mark.stat(1)
@pytest.mark.parametrize("n", [N_SAMPLES, pytest.param(1 << 20, marks=pytest.mark.slow)])
def test_energy_conservation_and_sampling_agrees_with_uniform(n):
    """Directional albedo of the 75 (alpha, s, theta_o) cases by BSDF sampling (n samples each): <= 1 + 5 sigma;
    s = 0 gives rho = 1 (the albedo, every sample); for alpha >= 0.05 equal to the uniform-hemisphere estimate
    within 5 sigma (alpha = 0.01: fewer than ~100 of 2^20 uniform samples land in the lobe, too few for a z)."""
    scene = lobes(GRID)
    mats, wos, cases = [], [], []
    for (i, (a, s)), th in itertools.product(enumerate(GRID), THETAS):
        mats.append(i), wos.append(wo_at(th)), cases.append((a, s, th))
    bs = _albedo_estimates(scene, mats, wos, jax.random.key(7), n, uniform=False)
    for (a, s, th), (m, se) in zip(cases, bs):
        assert m <= 1.0 + 5.0 * se + 1e-6, (a, s, th, m, se)  # 1e-6: float32 sums of 2^20 terms near 1
        if s == 0.0:
            assert abs(m - 1.0) < 1e-5 and se < 1e-6, (a, th, m, se)  # f cos / p == albedo in every sample
    sel = [k for k, (a, s, th) in enumerate(cases) if a >= 0.05]
    un = _albedo_estimates(scene, [mats[k] for k in sel], [wos[k] for k in sel], jax.random.key(8), n, uniform=True)
    for k, (mu, su) in zip(sel, un):
        mb, sb = bs[k]
        z = (mb - mu) / math.sqrt(sb * sb + su * su + 1e-30)
        assert abs(z) <= 5.0, (cases[k], mb, mu, z)


def test_s0_weight_is_the_albedo_in_every_sample():
    """The cosine lobe alone: f cos / p = albedo exactly (float32 rounding: relative 1e-6), whatever alpha."""
    scene = lobes([(a, 0.0) for a in ALPHAS], albedo=0.37)
    n = 4096
    key = jax.random.key(3)
    @jax.jit
    def weights(m, wo, u):
        nrm, wo = _bcast(NRM, n), _bcast(wo, n)
        wi, p = bsdf_sample(scene, m, nrm, wo, u)
        return p, bsdf_eval(scene, m, nrm, wo, wi) * (wi[:, 2:3] / jnp.where(p > 0, p, 1.0)[:, None])

    for i, th in itertools.product(range(len(ALPHAS)), THETAS):
        p, w = weights(jnp.full((n,), i, jnp.int32), jnp.asarray(wo_at(th), jnp.float32),
                       jax.random.uniform(jax.random.fold_in(key, i), (n, 3)))
        ok = np.asarray(p > 0)
        w = np.asarray(w)[ok]
        assert ok.mean() > 0.999
        np.testing.assert_allclose(w, 0.37, rtol=2e-6)


# ---------------------------------------------------------------------------------------------------
# chi^2 (Mitsuba's test of a sampling routine against its density)

CHI2_CASES = [(a, s, th) for a, s, th in itertools.product((0.1, 0.3, 1.0), (0.5, 1.0), (0.0, 45.0, 80.0))] + [
    (0.3, 0.0, 45.0)]
N_COS, N_PHI, GL = 16, 32, 8  # bins over (cos theta in [0, 1], phi in [0, 2 pi)); Gauss-Legendre nodes per bin axis


def _bin_integrals(scene, mat, wo):
    """Integral of ``bsdf_pdf`` over each (cos theta, phi) bin of the upper hemisphere (Gauss-Legendre, GL x GL
    nodes per bin; d omega = d cos theta d phi)."""
    x, w = np.polynomial.legendre.leggauss(GL)
    ce = np.linspace(0.0, 1.0, N_COS + 1)
    pe = np.linspace(0.0, 2.0 * np.pi, N_PHI + 1)
    c = (0.5 * (ce[:-1, None] + ce[1:, None]) + 0.5 * np.diff(ce)[:, None] * x[None]).reshape(-1)
    p = (0.5 * (pe[:-1, None] + pe[1:, None]) + 0.5 * np.diff(pe)[:, None] * x[None]).reshape(-1)
    C, P = np.meshgrid(c, p, indexing="ij")
    sn = np.sqrt(np.maximum(0.0, 1.0 - C * C))
    wi = np.stack([sn * np.cos(P), sn * np.sin(P), C], -1).reshape(-1, 3)
    n = len(wi)
    pdf = np.asarray(bsdf_pdf(scene, jnp.full((n,), mat, jnp.int32), _bcast(NRM, n), _bcast(wo, n),
                              jnp.asarray(wi, jnp.float32)), np.float64).reshape(N_COS, GL, N_PHI, GL)
    ww = np.einsum("i,j->ij", w, w)[None, :, None, :]
    jac = 0.25 * (1.0 / N_COS) * (2.0 * np.pi / N_PHI)
    return np.sum(pdf * ww, axis=(1, 3)) * jac


def _sampler(scene, n=N_CHI2):
    return jax.jit(lambda m, w, u: bsdf_sample(scene, m, _bcast(NRM, n), _bcast(w, n), u))


def _chi2_pvalue(scene, i, wo, key, n=N_CHI2, pdf_scene=None, sample=None):
    """p-value of Pearson's chi^2: ``n`` samples of material ``i`` binned over (cos theta, phi) against n x the
    integral of the pdf (of ``pdf_scene``, default the same scene) per bin; bins expecting < 5 pooled; one more
    bin for the samples that end the lane (p = 0 or below the surface), expecting n (1 - integral over H^2)."""
    wi, p = (sample or _sampler(scene, n))(jnp.full((n,), i, jnp.int32), jnp.asarray(wo, jnp.float32),
                                           jax.random.uniform(key, (n, 3)))
    wi, p = np.asarray(wi, np.float64), np.asarray(p)
    valid = (p > 0) & (wi[:, 2] > 0)
    ci = np.clip((wi[valid, 2] * N_COS).astype(int), 0, N_COS - 1)
    ph = np.mod(np.arctan2(wi[valid, 1], wi[valid, 0]), 2.0 * np.pi)
    pj = np.clip((ph / (2.0 * np.pi) * N_PHI).astype(int), 0, N_PHI - 1)
    obs = np.bincount(ci * N_PHI + pj, minlength=N_COS * N_PHI).astype(np.float64)
    exp = _bin_integrals(pdf_scene if pdf_scene is not None else scene, i, wo).reshape(-1) * n
    obs = np.append(obs, (~valid).sum())
    exp = np.append(exp, max(n - exp.sum(), 0.0))
    low = exp < 5.0
    o = np.append(obs[~low], obs[low].sum())
    e = np.append(exp[~low], exp[low].sum())
    keep = e > 0
    if np.any(o[~keep] > 0):
        return 0.0  # samples where the pdf integrates to 0
    o, e = o[keep], e[keep]
    return float(stats.chi2.sf(float(np.sum((o - e) ** 2 / e)), len(o) - 1))


@pytest.mark.stat(1)
def test_chi2_sampling_matches_pdf():
    """19 cases (alpha 0.1 / 0.3 / 1 x s 0.5 / 1 x theta_o 0 / 45 / 80 deg, and the cosine lobe), 2^19 samples
    each; Sidak over the cases at ALPHA.  Power check (not a false-alarm test): a pdf whose alpha is 10 % off
    (0.33 for a sampler at 0.3) is rejected."""
    scene = lobes([(a, s) for a, s, _ in CHI2_CASES])
    alpha_case = 1.0 - (1.0 - ALPHA) ** (1.0 / len(CHI2_CASES))
    sample = _sampler(scene)  # one compiled sampler for every case
    for i, (a, s, th) in enumerate(CHI2_CASES):
        pval = _chi2_pvalue(scene, i, wo_at(th), jax.random.key(100 + i), sample=sample)
        assert pval > alpha_case, (a, s, th, pval)
    off = lobes([(0.33, 1.0)])
    assert _chi2_pvalue(lobes([(0.3, 1.0)]), 0, wo_at(45.0), jax.random.key(99), pdf_scene=off) < 1e-6


# ---------------------------------------------------------------------------------------------------
# reciprocity; sampler extremes (T6)


def test_reciprocity():
    """f(w_o, w_i) = f(w_i, w_o) for 2^14 random pairs per (alpha, s) (the bound 1e-6 f of §7; the evaluation is
    symmetric, so the values are equal bit for bit)."""
    scene = lobes(GRID)
    n = 1 << 14
    k1, k2 = jax.random.split(jax.random.key(11))

    def hemi(k):
        u = jax.random.uniform(k, (n, 2), minval=0.0, maxval=1.0)
        z = u[:, 0]
        r = jnp.sqrt(1.0 - z * z)
        return jnp.stack([r * jnp.cos(2 * jnp.pi * u[:, 1]), r * jnp.sin(2 * jnp.pi * u[:, 1]), z], -1)

    wo, wi = hemi(k1), hemi(k2)
    nrm = _bcast(NRM, n)
    ev = jax.jit(lambda m, a, b: bsdf_eval(scene, m, nrm, a, b))
    for i in range(len(GRID)):
        m = jnp.full((n,), i, jnp.int32)
        a = np.asarray(ev(m, wo, wi))
        b = np.asarray(ev(m, wi, wo))
        assert np.all(np.isfinite(a)) and np.all(a >= 0)
        assert np.all(np.abs(a - b) <= 1e-6 * np.maximum(a, b)), (GRID[i], np.max(np.abs(a - b) / np.maximum(a, 1e-30)))
        assert np.array_equal(a, b), GRID[i]


def test_sampler_extremes_are_finite():
    """T6: u in {0, 1 - 2^-24}^3 (the extreme float32 uniforms the streams can return) for every (alpha, s) and
    w_o at 0, 60, 89.9 deg and 1e-4 rad from grazing: finite direction of unit length, finite pdf >= 0, finite f,
    and a finite weight f cos / p wherever p > 0."""
    scene = lobes(GRID)
    hi = np.float32(1.0 - 2.0 ** -24)
    us = np.array(list(itertools.product((0.0, hi), repeat=3)), np.float32)
    n = len(us)

    @jax.jit
    def run(m, wo):
        wo = _bcast(wo, n)
        wi, p = bsdf_sample(scene, m, _bcast(NRM, n), wo, jnp.asarray(us))
        return wi, p, bsdf_eval(scene, m, _bcast(NRM, n), wo, wi)

    for i, th in itertools.product(range(len(GRID)), (0.0, 60.0, 89.9, 90.0 - math.degrees(1e-4))):
        wi, p, f = (np.asarray(x) for x in run(jnp.full((n,), i, jnp.int32), jnp.asarray(wo_at(th, 0.3), jnp.float32)))
        assert np.all(np.isfinite(wi)) and np.allclose(np.linalg.norm(wi, axis=-1), 1.0, atol=1e-5), (GRID[i], th)
        assert np.all(np.isfinite(p)) and np.all(p >= 0) and np.all(np.isfinite(f)), (GRID[i], th)
        w = f * (np.maximum(wi[:, 2], 0.0) / np.where(p > 0, p, 1.0))[:, None]
        assert np.all(np.isfinite(w[p > 0])), (GRID[i], th)


# ---------------------------------------------------------------------------------------------------
# the s = 1 furnace (T7's last item)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_glossy_furnace_stays_below_the_max_albedo_series():
    """tests/test_pt's closed cube with a pure-GGX wall material (s = 1, alpha 0.3, unit emission): the image
    mean of 256 frames at b = 4 (RR off) stays below sum_{k=0}^{b+1} rho_max^k, rho_max the largest directional
    albedo over theta_o in {0, 10, ..., 80, 85, 88, 89, 89.9} deg (2^18 samples, + 5 sigma; +1 % because the
    true maximum may lie between grid points), one-sided at 5 sigma (2.9e-7 < ALPHA).  Also finite; lanes alive never increase along the
    path (GGX samples below the surface end it)."""
    from restirjax import render
    from restirjax.accel import build_accel
    from restirjax.integrators.pt import VERTEX_FIELDS, PTStatic

    import test_pt as tp

    a, b = 0.3, 4
    thetas = list(range(0, 81, 10)) + [85.0, 88.0, 89.0, 89.9]
    est = _albedo_estimates(lobes([(a, 1.0)]), [0] * len(thetas), [wo_at(t) for t in thetas], jax.random.key(5),
                            1 << 18, uniform=False)
    rho_max = 1.01 * max(m + 5 * se for m, se in est)
    assert rho_max < 1.0
    sc0 = tp.furnace()
    sc0 = sc0.replace(mat_specular=jnp.ones_like(sc0.mat_specular), mat_roughness=jnp.full_like(sc0.mat_roughness, a))
    sc0 = dataclasses.replace(sc0, features=dataclasses.replace(sc0.features, has_glossy=True))
    cfg = render.RenderConfig(variant="pt", sampler="power", width=tp.RES, height=tp.RES, pt=PTStatic(b))
    sc = render.prepare(sc0, cfg)
    p = render.make_params(9, cfg, pt={"bounces": b, "rr": False})
    (m, _lo, _hi, nf), tot = tp.frame_means(cfg, sc, build_accel(sc), p, jnp.uint32(0))
    m = np.asarray(m, np.float64)
    bound = sum(rho_max ** k for k in range(b + 2))
    assert int(np.sum(nf)) == 0
    assert m.mean() <= bound + 5.0 * m.std(ddof=1) / math.sqrt(len(m)), (m.mean(), bound, rho_max)
    assert m.mean() > 1.0  # the walls do reflect
    alive = np.asarray(tot.pt_vertex)[VERTEX_FIELDS.index("alive")]
    # GGX samples below the surface end their lane (no RR here): alive falls, but never rises
    assert alive[0] == tp.FRAMES * tp.N_PX and np.all(np.diff(alive) <= 0) and alive[b] > 0, alive
