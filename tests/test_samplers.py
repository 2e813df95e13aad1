"""Emissive samplers: pmfs sum to one, pmf(sampled index) equals the returned pmf, frequencies match.

Chi-square tests: family-wise false-alarm rate ``ALPHA`` (tests/conftest.py) per sampler (Sidak over
the shading points), fixed seeds.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.lights import light_bvh as lbvh
from restirjax.lights import pdf_mipmap as pmm
from restirjax.lights.samplers import SAMPLERS, light_pmf, prepare_scene, sample_light
from restirjax.scene.scene import CameraSpec, Environment, Material, Sun, make_scene

from conftest import ALPHA

N_DRAWS = 100_000
# Shading points (x, n) inside the light cloud, above it and below it, facing up and sideways.
POINTS = [((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)), ((2.5, -4.0, 1.0), (0.0, 1.0, 0.0)),
          ((-1.0, 1.0, -2.0), (1.0, 0.0, 0.0)), ((0.5, 5.0, 0.5), (0.0, -1.0, 0.0))]


def many_lights_scene(n=60, n_points=5, seed=0, sky=False, power_zero=0):
    rng = np.random.default_rng(seed)
    verts, faces, fmat, mats = [[-9, -6, -9], [9, -6, -9], [0, -6, 9]], [[0, 2, 1]], [0], [Material()]
    for i in range(n):
        c = rng.uniform(-3, 3, 3)
        a, b = rng.normal(size=3), rng.normal(size=3)
        s = rng.uniform(0.05, 0.5)
        base = len(verts)
        verts += [c, c + s * a / np.linalg.norm(a), c + s * b / np.linalg.norm(b)]
        faces.append([base, base + 1, base + 2])
        mats.append(Material(emission=tuple(rng.uniform(0.1, 10, 3)), two_sided_emission=bool(i % 7 == 0)))
        fmat.append(len(mats) - 1)
    pts = [(tuple(rng.uniform(-3, 3, 3)), tuple(rng.uniform(0.5, 5, 3))) for _ in range(n_points)]
    kw = {}
    if sky:
        kw = dict(sun=Sun(direction=(0.2, 1, 0.1), radiance=(100, 100, 90)), env=Environment(zenith=(0.3, 0.4, 1)))
    sc = make_scene(np.array(verts, float), np.array(faces), np.array(fmat), mats,
                    CameraSpec(origin=(0, 2, -8), target=(0, 0, 0)), point_lights=pts, **kw)
    if power_zero:  # lights whose power is exactly zero (a sampler must never draw them by flux)
        sc = sc.replace(light_power=sc.light_power.at[:power_zero].set(0.0), content_hash=sc.content_hash + "z")
    return sc


def _at(point, count):
    x, n = point
    return jnp.tile(jnp.asarray([x], jnp.float32), (count, 1)), jnp.tile(jnp.asarray([n], jnp.float32), (count, 1))


_sample = jax.jit(sample_light, static_argnums=(0, 5))
_pmf = jax.jit(light_pmf, static_argnums=0)


@pytest.mark.stat(1)
@pytest.mark.parametrize("sky", [False, True])
@pytest.mark.parametrize("kind", SAMPLERS)
def test_pmf_sums_to_one_and_matches_frequencies(kind, sky):
    scene = prepare_scene(many_lights_scene(sky=sky), kind)
    nl = scene.features.n_lights
    z_crit_p = 1 - (1 - ALPHA) ** (1 / len(POINTS))  # Sidak per-point significance
    for k, pt in enumerate(POINTS):
        x, n = _at(pt, N_DRAWS)
        u = jax.random.uniform(jax.random.key(100 + k), (N_DRAWS,))
        idx, p = _sample(kind, scene, x, n, u)
        np.testing.assert_allclose(np.asarray(p), np.asarray(_pmf(kind, scene, x, n, idx)), rtol=1e-5)
        xa, na = _at(pt, nl)
        all_p = np.asarray(_pmf(kind, scene, xa, na, jnp.arange(nl)), np.float64)
        assert abs(all_p.sum() - 1) < 1e-5, all_p.sum()  # float32 products/sums over <= 70 lights
        counts = np.bincount(np.asarray(idx), minlength=nl)
        assert np.all(counts[all_p == 0] == 0)
        exp = all_p * N_DRAWS
        keep = exp > 0
        chi2 = ((counts[keep] - exp[keep]) ** 2 / exp[keep]).sum()
        pval = stats.chi2.sf(chi2, df=keep.sum() - 1)
        assert pval > z_crit_p, (kind, pt, chi2, pval)


def test_power_and_mipmap_proportional_to_flux_uniform_flat():
    scene = many_lights_scene()
    nl = scene.features.n_lights
    x, n = _at(POINTS[0], nl)
    w = np.asarray(scene.light_power, np.float64)
    for kind in ("power", "pdf_mipmap"):
        sc = prepare_scene(scene, kind)
        np.testing.assert_allclose(np.asarray(light_pmf(kind, sc, x, n, jnp.arange(nl))), w / w.sum(), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(light_pmf("uniform", scene, x, n, jnp.arange(nl))), 1 / nl, rtol=1e-6)


def test_pdf_mipmap_tree_is_rtxdi_zcurve_pyramid():
    """Each node of our 4-ary tree equals the sum of the 2^k x 2^k texel block of RTXDI's Z-curve mip."""
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, 50)
    mm = pmm.build_pdf_mipmap(p)
    side = 2 ** mm.depth
    tex = np.zeros((side, side))
    x, y = pmm.zcurve_to_texel(np.arange(len(p)))
    tex[y, x] = p
    assert np.array_equal(pmm.texel_to_zcurve(x, y), np.arange(len(p)))
    for k in range(mm.depth + 1):
        b = 2**k
        mip = tex.reshape(side // b, b, side // b, b).sum((1, 3))
        nx, ny = pmm.zcurve_to_texel(np.arange(4 ** (mm.depth - k)))
        np.testing.assert_allclose(np.asarray(mm.levels[k]), mip[ny, nx], rtol=1e-5)


def test_extremes_one_light_many_lights_zero_power_all_behind():
    # One light.
    s1 = many_lights_scene(n=1, n_points=0)
    # Zero-power lights get pmf 0 under power/mipmap and are never drawn by any flux-based sampler.
    s0 = many_lights_scene(n=30, n_points=0, power_zero=10)
    for scene in (s1, s0):
        for kind in SAMPLERS:
            sc = prepare_scene(scene, kind)
            x, n = _at(POINTS[0], 4096)
            u = jax.random.uniform(jax.random.key(7), (4096,))
            idx, p = _sample(kind, sc, x, n, u)
            assert np.all(np.isfinite(np.asarray(p)))
            if scene is s0 and kind in ("power", "pdf_mipmap"):
                assert np.all(np.asarray(idx) >= 10)
            if scene is s0 and kind == "light_bvh":  # in-leaf choice is uniform (Falcor): drawn, pmf > 0
                assert np.all(np.asarray(p) > 0)
    # Every light behind the surface: every bound is 0, the BVH falls back to flux, pmfs still sum to 1.
    sb = prepare_scene(many_lights_scene(n=20, n_points=0), "light_bvh")
    x, n = _at(((0.0, -60.0, 0.0), (0.0, -1.0, 0.0)), sb.features.n_lights)
    p_all = np.asarray(light_pmf("light_bvh", sb, x, n, jnp.arange(sb.features.n_lights)), np.float64)
    assert np.all(np.isfinite(p_all)) and abs(p_all.sum() - 1) < 1e-5


@pytest.mark.slow
def test_light_bvh_scales_to_1e5_lights():
    rng = np.random.default_rng(0)
    n = 100_000
    c = rng.uniform(-50, 50, (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    b = lbvh.build_light_bvh(c - 0.01, c + 0.01, rng.uniform(0.1, 1, n), nrm, np.ones(n))
    assert b.max_depth <= lbvh.MAX_DEPTH
    x = jnp.zeros((2048, 3))
    nn = jnp.tile(jnp.array([[0.0, 1.0, 0.0]]), (2048, 1))
    idx, p = jax.jit(lbvh.sample)(b, x, nn, jax.random.uniform(jax.random.key(1), (2048,)))
    q = jax.jit(lbvh.pmf)(b, x, nn, idx)
    assert np.all(np.asarray(p) > 0)
    np.testing.assert_allclose(np.asarray(p), np.asarray(q), rtol=1e-4)  # ~20 float32 products


def test_extreme_uniforms_stay_in_range():
    scene = many_lights_scene(sky=True)
    u = jnp.array([0.0, 1e-30, 0.5, 1.0 - 2.0**-24])
    x, n = _at(POINTS[0], 4)
    for kind in SAMPLERS:
        sc = prepare_scene(scene, kind)
        idx, pmf = sample_light(kind, sc, x, n, u)
        assert np.all((np.asarray(idx) >= 0) & (np.asarray(idx) < scene.features.n_lights))
        assert np.all(np.asarray(pmf) > 0)


def test_unknown_sampler_is_a_clear_error():
    scene = many_lights_scene()
    with pytest.raises(ValueError, match="sampler='bvh' is not one of"):
        sample_light("bvh", scene, jnp.zeros((1, 3)), jnp.zeros((1, 3)), jnp.zeros(1))


@pytest.mark.parametrize("kind", SAMPLERS)
def test_local_only_domain(kind):
    """RTXDI's local-light candidates: the distribution over emissive triangles and points only."""
    scene = prepare_scene(many_lights_scene(sky=True), kind)
    f = scene.features
    x, n = _at(POINTS[1], f.n_lights)
    p_all = np.asarray(light_pmf(kind, scene, x, n, jnp.arange(f.n_lights), local_only=True), np.float64)
    assert np.all(p_all[f.n_local:] == 0)
    assert abs(p_all.sum() - 1) < 1e-5
    xs, ns = _at(POINTS[1], 4096)
    idx, p = _sample(kind, scene, xs, ns, jax.random.uniform(jax.random.key(2), (4096,)), True)
    assert np.all(np.asarray(idx) < f.n_local)
    np.testing.assert_allclose(np.asarray(p), p_all[np.asarray(idx)], rtol=1e-5)
