"""BSDF: the Lambert + GGX mixture's sampling density, and vanilla NEE on a glossy floor.

The glossy NEE test compares ``shade_vanilla`` (light sample + BSDF sample, power-heuristic MIS)
with an independent numpy estimate of the same integral by area sampling of the emitter, with the
BSDF written again in numpy.  Z-tests: false-alarm rate ``ALPHA`` (tests/conftest.py; Sidak over points
and channels), fixed seeds.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from restirjax.sampling import sample_uniform_sphere
from restirjax.scene.scene import CameraSpec, Material, make_scene

import test_vanilla as tv
from conftest import ALPHA

SPEC, ROUGH, ALBEDO = 0.6, 0.25, 0.5


def glossy_scene():
    rect = [(-1, 3, -1), (1, 3, -1), (1, 3, 1.5), (-1, 3, 1.5)]
    verts = [(-10, 0, -10), (-10, 0, 10), (10, 0, 10), (10, 0, -10)] + rect
    faces = [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
    mats = [Material(albedo=(ALBEDO,) * 3, specular=SPEC, roughness=ROUGH),
            Material(albedo=(0, 0, 0), emission=(4.0, 2.0, 1.0))]
    sc = make_scene(np.array(verts, float), np.array(faces), np.array([0, 0, 1, 1]), mats,
                    CameraSpec(origin=(0, 5, -5), target=(0, 0, 0)))
    return sc, rect


def test_glossy_feature_is_derived():
    sc, _ = glossy_scene()
    assert sc.features.has_glossy


@pytest.mark.stat(1)
def test_sample_pdf_matches_pdf_and_integrates_to_valid_fraction():
    sc, _ = glossy_scene()
    n = 200_000
    nrm = jnp.tile(jnp.array([[0.0, 1.0, 0.0]]), (n, 1))
    wo = jnp.tile(jnp.array([[0.0, 0.6, -0.8]]), (n, 1))
    mat = jnp.zeros(n, jnp.int32)
    wi, p = bsdf_sample(sc, mat, nrm, wo, jax.random.uniform(jax.random.key(0), (n, 3)))
    valid = np.asarray((p > 0) & (wi[:, 1] > 0))
    np.testing.assert_allclose(np.asarray(p)[valid], np.asarray(bsdf_pdf(sc, mat, nrm, wo, wi))[valid], rtol=1e-4)
    # MC over the sphere: integral of pdf = probability that a sample is valid (above the surface).
    w = sample_uniform_sphere(jax.random.uniform(jax.random.key(1), (n, 2)))
    g = np.asarray(bsdf_pdf(sc, mat, nrm, wo, w), np.float64) * 4 * math.pi
    z = abs(g.mean() - valid.mean()) / math.sqrt(g.var() / n + valid.var() / n)
    assert z < stats.norm.ppf(1 - ALPHA / 2), (g.mean(), valid.mean())
    f = np.asarray(bsdf_eval(sc, mat, nrm, wo, w))
    assert np.all(np.isfinite(f)) and np.all(f >= 0)


def _ggx_numpy(n, wo, wi, albedo, s, alpha):
    """Reference BSDF in float64 numpy (same model as restirjax.bsdf, written independently)."""
    ci, co = wi @ n, wo @ n
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    ch = h @ n
    a2 = alpha * alpha
    d = a2 / (math.pi * (ch * ch * (a2 - 1) + 1) ** 2)
    g1 = lambda c: 2 * c / (c + np.sqrt(a2 + (1 - a2) * c * c))  # noqa: E731
    f = 0.04 + 0.96 * (1 - np.clip((wo * h).sum(-1), 0, 1)) ** 5
    spec = d * g1(ci) * g1(co) * f / (4 * ci * co)
    out = (1 - s) * albedo / math.pi + s * spec
    return np.where((ci > 0) & (co > 0), out, 0.0)


@pytest.mark.slow
@pytest.mark.stat(1)
def test_vanilla_glossy_matches_numpy_area_sampling():
    sc, rect = glossy_scene()
    s = tv.shade_many(sc, "power", 21)  # (K, points, 3)
    rng = np.random.default_rng(9)
    n = np.array([0.0, 1.0, 0.0])
    wo = np.array([0.0, 0.7071068, -0.7071068])
    L = np.array([4.0, 2.0, 1.0])
    m = 400_000
    p0, p1, p3 = (np.array(rect[i], float) for i in (0, 1, 3))
    y = p0 + rng.random((m, 1)) * (p1 - p0) + rng.random((m, 1)) * (p3 - p0)
    area = np.linalg.norm(np.cross(p1 - p0, p3 - p0))
    exp, se_ref = [], []
    for x in tv.POINTS:
        d = y - x
        r2 = (d * d).sum(1)
        w = d / np.sqrt(r2)[:, None]
        g = _ggx_numpy(n, wo, w, ALBEDO, SPEC, ROUGH) * (w @ n) * w[:, 1] / r2 * area  # cos_l = w.y (normal -y)
        exp.append(g.mean() * L)
        se_ref.append(g.std() / math.sqrt(m) * L)
    exp, se_ref = np.array(exp), np.array(se_ref)
    se = np.sqrt(s.var(0, ddof=1) / s.shape[0] + se_ref**2)
    z = np.abs(s.mean(0) - exp) / np.maximum(se, 1e-12)
    z_crit = stats.norm.ppf(1 - (1 - (1 - ALPHA) ** (1 / z.size)) / 2)
    assert np.all(z < z_crit), (z, s.mean(0), exp)
