"""Vanilla NEE against independent truth: Lambert's polygon formula, point-light and sky irradiance.

Each test shades fixed points on a Lambertian floor with ``shade_vanilla`` over K independent frames
and Z-tests the mean against the analytic value.  False-alarm rate: ``ALPHA`` (tests/conftest.py) per
test (Sidak-corrected over the points and channels tested), fixed seeds.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.accel import build_accel
from restirjax.integrators.gbuffer import GBuffer
from restirjax.integrators.vanilla import shade_vanilla
from restirjax.lights.samplers import SAMPLERS, prepare_scene
from restirjax.scene.scene import CameraSpec, Environment, Material, make_scene

from conftest import ALPHA  # family-wise false-alarm rate of each Z-test

ALBEDO = 0.5
K = 4096  # frames per point


def quad(p0, p1, p2, p3):
    """Two triangles (p0 p1 p2), (p0 p2 p3): normal = (p1 - p0) x (p2 - p0)."""
    return [p0, p1, p2, p3], [[0, 1, 2], [0, 2, 3]]


def floor_scene(emitter=None, point=None, env=None, radiance=(4.0, 2.0, 1.0)):
    verts, faces, fmat = [], [], []
    v, f = quad((-10, 0, -10), (-10, 0, 10), (10, 0, 10), (10, 0, -10))  # normal +y
    verts += v
    faces += f
    fmat += [0, 0]
    mats = [Material(albedo=(ALBEDO,) * 3)]
    if emitter is not None:
        v, f = quad(*emitter)
        faces += [[a + len(verts) for a in t] for t in f]
        verts += v
        fmat += [1, 1]
        mats.append(Material(albedo=(0, 0, 0), emission=radiance))
    pls = [] if point is None else [point]
    return make_scene(np.array(verts, float), np.array(faces), np.array(fmat), mats,
                      CameraSpec(origin=(0, 5, -5), target=(0, 0, 0)), point_lights=pls, env=env)


def lambert_irradiance(x, n, poly):
    """Irradiance at x (normal n) from a unit-radiance polygon (Lambert 1760): 1/2 sum Theta_i n.g_i."""
    e = 0.0
    m = len(poly)
    for i in range(m):
        a = np.asarray(poly[i], float) - x
        b = np.asarray(poly[(i + 1) % m], float) - x
        a /= np.linalg.norm(a)
        b /= np.linalg.norm(b)
        g = np.cross(a, b)
        theta = math.acos(np.clip(np.dot(a, b), -1, 1))
        e += theta * np.dot(n, g / np.linalg.norm(g))
    return 0.5 * abs(e)


POINTS = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, -0.5], [-2.0, 0.0, 3.0], [4.0, 0.0, 4.0]])


def gbuffer_at(points):
    n = len(points)
    x = jnp.asarray(points, jnp.float32)
    up = jnp.tile(jnp.array([[0.0, 1.0, 0.0]]), (n, 1))
    wo = jnp.tile(jnp.array([[0.0, 0.7071068, -0.7071068]]), (n, 1))
    return GBuffer(hit=jnp.ones(n, bool), x=x, n=up, tri=jnp.zeros(n, jnp.int32), mat=jnp.zeros(n, jnp.int32),
                   wo=wo, depth=jnp.ones(n), Le=jnp.zeros((n, 3)))


@jax.jit(static_argnums=(2,))
def _shade_many(scene, accel, sampler, g, seed):
    def one(fi):
        L, _, _ = shade_vanilla(scene, accel, g, sampler, seed, fi)
        return L
    return jax.lax.map(one, jnp.arange(K, dtype=jnp.uint32), batch_size=256)


def shade_many(scene, sampler, seed):
    """K frames of shade_vanilla at POINTS, as float64 (K, points, 3)."""
    scene = prepare_scene(scene, sampler)
    return np.asarray(_shade_many(scene, build_accel(scene), sampler, gbuffer_at(POINTS), jnp.uint32(seed)),
                      np.float64)


def samplers(quick=()):
    """SAMPLERS as parameters, those not in ``quick`` marked slow: each compiles its own kernel (~20 s
    on two busy cores), the quick lane keeps a few."""
    return [pytest.param(s, marks=() if s in quick else pytest.mark.slow) for s in SAMPLERS]


def z_test(samples, expected):
    mean = samples.mean(0)
    se = samples.std(0, ddof=1) / math.sqrt(samples.shape[0])
    z = np.abs(mean - expected) / np.maximum(se, 1e-12)
    n_tests = expected.size
    z_crit = stats.norm.ppf(1 - (1 - (1 - ALPHA) ** (1 / n_tests)) / 2)  # Sidak
    return z, z_crit, mean


@pytest.mark.stat(1)
@pytest.mark.parametrize("sampler", samplers(quick=("light_bvh",)))
def test_rect_emitter_matches_lambert(sampler):
    rect = [(-1, 3, -1), (1, 3, -1), (1, 3, 1.5), (-1, 3, 1.5)]  # normal (x,z cross) -> -y (faces floor)
    L = np.array([4.0, 2.0, 1.0])
    scene = floor_scene(emitter=rect, radiance=tuple(L))
    assert scene.features.n_emissive == 2
    s = shade_many(scene, sampler, 7)
    expected = np.array([ALBEDO / math.pi * lambert_irradiance(p, np.array([0, 1, 0.0]), rect) * L for p in POINTS])
    z, zc, mean = z_test(s, expected)
    assert np.all(np.isfinite(s))
    assert np.all(z < zc), (z, zc, mean, expected)


def test_point_light_inverse_square():
    I = np.array([10.0, 20.0, 5.0])
    pos = np.array([0.5, 2.0, 0.3])
    scene = floor_scene(point=(tuple(pos), tuple(I)))
    s = shade_many(scene, "power", 3)
    d = pos - POINTS
    r2 = (d * d).sum(1)
    cos = d[:, 1] / np.sqrt(r2)
    expected = ALBEDO / math.pi * I[None] * (cos / r2)[:, None]
    # A delta light makes the estimator deterministic; 1e-4: a float32 rsqrt/normalise chain (~10 ulp).
    np.testing.assert_allclose(s[0], expected, rtol=1e-4)
    assert np.all(s.max(0) == s.min(0))


@pytest.mark.stat(1)
@pytest.mark.parametrize("sampler", samplers(quick=("power", "light_bvh")))
def test_constant_sky_irradiance(sampler):
    Lsky = np.array([0.3, 0.5, 1.0])
    scene = floor_scene(env=Environment(zenith=tuple(Lsky)))
    assert scene.features.has_env and scene.features.env_kind == "constant"
    s = shade_many(scene, sampler, 11)
    expected = np.tile(ALBEDO * Lsky, (len(POINTS), 1))  # (albedo/pi) * pi * L
    z, zc, mean = z_test(s, expected)
    assert np.all(z < zc), (z, zc, mean, expected)
