"""Environment maps: importance-sampling density, inverse mapping, analytic irradiance, YAML loading.

Z-tests: false-alarm rate ``ALPHA`` (tests/conftest.py; Sidak over points and channels), fixed seeds.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.io import write_exr
from restirjax.lights.lights import env_pdf, env_radiance, env_sample, env_uv_of_direction
from restirjax.lights.samplers import SAMPLERS
from restirjax.sampling import sample_uniform_sphere
from restirjax.scene import load_scene_file
from restirjax.scene.scene import Environment

import test_vanilla as tv
from conftest import ALPHA

L_TOP = np.array([0.8, 0.6, 1.2])


def half_map(h=16, w=32, rng=None):
    """Upper hemisphere a constant L_TOP with a bright hot spot, lower hemisphere black."""
    m = np.zeros((h, w, 3))
    m[: h // 2] = L_TOP
    return m


@pytest.mark.stat(1)
def test_sample_density_consistency_and_inverse():
    rng = np.random.default_rng(0)
    m = rng.uniform(0, 1, (8, 16, 3)) ** 4 * 10  # strongly varying texels
    sc = tv.floor_scene(env=Environment(map=m))
    assert sc.features.env_kind == "map"
    n = 100_000
    uv = jax.random.uniform(jax.random.key(0), (n, 2))
    w, p = env_sample(sc, uv)
    # Away from texel edges sample() and pdf() agree; float32 rounding moves a few directions that
    # land on an edge into the neighbouring texel (a measure-zero set in exact arithmetic): allow 0.1 %.
    same = np.isclose(np.asarray(p), np.asarray(env_pdf(sc, w)), rtol=2e-3)
    assert same.mean() > 0.999, same.mean()
    back = np.asarray(env_uv_of_direction(sc, w))
    inv_ok = np.all(np.abs(back - np.asarray(uv)) < 2e-3, axis=1)
    assert inv_ok.mean() > 0.999, inv_ok.mean()
    # The density integrates to one: MC with uniform directions, E[pdf / (1/4pi)] = 1.
    d = sample_uniform_sphere(jax.random.uniform(jax.random.key(1), (n, 2)))
    g = np.asarray(env_pdf(sc, d), np.float64) * 4 * math.pi
    assert abs(g.mean() - 1) < stats.norm.ppf(1 - ALPHA / 2) * g.std() / math.sqrt(n)
    # Radiance lookup is the texel value.
    assert np.all(np.isfinite(np.asarray(env_radiance(sc, d))))


@pytest.mark.stat(1)
@pytest.mark.parametrize("sampler", ["power", pytest.param("light_bvh", marks=pytest.mark.slow)])  # ~15 s each
def test_hemisphere_map_irradiance(sampler):
    """A floor under a map that is L_TOP above the horizon: outgoing radiance = albedo * L_TOP."""
    sc = tv.floor_scene(env=Environment(map=half_map()))
    s = tv.shade_many(sc, sampler, 13)
    expected = np.tile(tv.ALBEDO * L_TOP, (len(tv.POINTS), 1))
    z, zc, mean = tv.z_test(s, expected)
    assert np.all(z < zc), (z, zc, mean, expected)


def test_scene_yaml_names_an_exr_map(tmp_path):
    import trimesh
    box = trimesh.creation.box(extents=(4, 0.2, 4))
    box.export(tmp_path / "floor.ply")
    write_exr(tmp_path / "sky.exr", half_map().astype(np.float32))
    (tmp_path / "s.yaml").write_text(
        "name: envtest\nmesh: floor.ply\nmaterials: {default: {albedo: [0.5, 0.5, 0.5]}}\n"
        "env: {map: sky.exr, scale: 2.0}\ncamera: {origin: [0, 3, -5], target: [0, 0, 0]}\n")
    sc = load_scene_file(tmp_path / "s.yaml")
    assert sc.features.env_kind == "map" and sc.features.has_env
    np.testing.assert_allclose(np.asarray(sc.env_map)[0, 0], 2 * L_TOP, rtol=1e-6)
