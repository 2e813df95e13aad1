"""Emissive samplers: pmf(sampled index) equals the returned pmf; frequencies match (chi-square).

Chi-square false-alarm rate: 0.01 per sampler (one test each, fixed seed).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.lights.samplers import SAMPLERS, light_pmf, sample_light
from restirjax.scene.scene import CameraSpec, Material, make_scene

N_DRAWS = 200_000
ALPHA = 0.01


def many_lights_scene(n=20, seed=0):
    rng = np.random.default_rng(seed)
    verts, faces, fmat, mats = [[-5, 0, -5], [5, 0, -5], [0, 0, 5]], [[0, 2, 1]], [0], [Material()]
    for i in range(n):
        c = rng.uniform(-3, 3, 3)
        s = rng.uniform(0.05, 0.5)
        base = len(verts)
        verts += [c, c + [s, 0, 0], c + [0, 0, s]]
        faces.append([base, base + 1, base + 2])
        mats.append(Material(emission=tuple(rng.uniform(0.1, 10, 3))))
        fmat.append(len(mats) - 1)
    pts = [(tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(0.5, 5, 3))) for _ in range(5)]
    return make_scene(np.array(verts, float), np.array(faces), np.array(fmat), mats,
                      CameraSpec(origin=(0, 2, -8), target=(0, 0, 0)), point_lights=pts)


@pytest.mark.parametrize("kind", SAMPLERS)
def test_pmf_consistency_and_chi2(kind):
    scene = many_lights_scene()
    nl = scene.features.n_lights
    u = jax.random.uniform(jax.random.key(5), (N_DRAWS,))
    x = jnp.zeros((N_DRAWS, 3))
    idx, pmf = jax.jit(sample_light, static_argnums=0)(kind, scene, x, x, u)
    pmf_eval = light_pmf(kind, scene, x, x, idx)
    np.testing.assert_allclose(np.asarray(pmf), np.asarray(pmf_eval), rtol=1e-6)
    all_pmf = np.asarray(light_pmf(kind, scene, x[:nl], x[:nl], jnp.arange(nl)), np.float64)
    assert abs(all_pmf.sum() - 1) < 1e-5  # float32 sum of 25 terms
    counts = np.bincount(np.asarray(idx), minlength=nl)
    expected = all_pmf * N_DRAWS
    assert np.all(counts[expected == 0] == 0)
    chi2 = ((counts - expected) ** 2 / np.where(expected > 0, expected, 1))[expected > 0].sum()
    p = stats.chi2.sf(chi2, df=(expected > 0).sum() - 1)
    assert p > ALPHA, (chi2, p)


def test_power_proportional_to_flux_and_uniform_is_flat():
    scene = many_lights_scene()
    nl = scene.features.n_lights
    ii = jnp.arange(nl)
    z = jnp.zeros((nl, 3))
    p = np.asarray(light_pmf("power", scene, z, z, ii))
    w = np.asarray(scene.light_power, np.float64)
    np.testing.assert_allclose(p, w / w.sum(), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(light_pmf("uniform", scene, z, z, ii)), 1 / nl, rtol=1e-6)


def test_extreme_uniforms_stay_in_range():
    scene = many_lights_scene()
    u = jnp.array([0.0, 1e-30, 0.5, 1.0 - 2.0**-24, 1.0])
    z = jnp.zeros((5, 3))
    for kind in SAMPLERS:
        idx, pmf = sample_light(kind, scene, z, z, u)
        assert np.all((np.asarray(idx) >= 0) & (np.asarray(idx) < scene.features.n_lights))
        assert np.all(np.asarray(pmf) > 0)


def test_unknown_sampler_is_a_clear_error():
    scene = many_lights_scene()
    with pytest.raises(ValueError, match="sampler='bvh' is not one of"):
        sample_light("bvh", scene, jnp.zeros((1, 3)), jnp.zeros((1, 3)), jnp.zeros(1))
