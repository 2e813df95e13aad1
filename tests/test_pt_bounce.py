"""``pt.only_bounce``, the per-bounce counters (pathtracing.md §1.6, T5) and the ``cornell_glossy`` built-in.

No statistical tests here: everything is exact.  ``pt.only_bounce`` = k only selects which vertex's terms
enter the image; the paths, their random numbers and every counter are those of the full image, so with
the same seed and frame the images of k = 0 ... b plus the visible emission L_e add up to the full image
frame by frame (float32 sums in another order: relative 1e-5 of the pixel, §7 T5's tolerance).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import knobs as K
from restirjax import render
from restirjax.accel import build_accel
from restirjax.integrators.gbuffer import camera_at, primary
from restirjax.integrators.pt import VERTEX_FIELDS, PTStatic
from restirjax.pipeline import FrameState
from restirjax.scene import SCENE_NAMES, load_scene
from restirjax.scene.builtin import GLOSSY_FLOOR, GLOSSY_TALL

RES = 10
MB = 4  # static capacity: b = 3 plus one empty column (k = 4) to check


@pytest.fixture(scope="module")
def cornell():
    cfg = render.RenderConfig(variant="pt", sampler="power", width=RES, height=RES, pt=PTStatic(MB))
    sc = render.prepare(load_scene("cornell_1al"), cfg)
    return cfg, sc, build_accel(sc)


def _frame(cornell, seed, frame, **pt):
    cfg, sc, accel = cornell
    _, L, s = render.frame(cfg, sc, accel, FrameState(), render.make_params(seed, cfg, pt=pt), jnp.uint32(frame))
    return np.asarray(L, np.float64), jax.device_get(s)


_primary = jax.jit(primary, static_argnums=(2,))


def test_only_bounce_images_partition_the_full_image(cornell):
    """For 3 (seed, frame) pairs, b = 3 with RR from x_2: sum_k image(only_bounce = k) + L_e = image(-1) (rel 1e-5);
    k = 4 > b is black; counters are identical for every k; no recompile across k (a traced knob)."""
    cfg, sc, accel = cornell
    b = 3
    _frame(cornell, 0, 0, bounces=b)
    n0 = render.frame._cache_size()
    for seed, fr in ((0, 1), (5, 7), (9, 2)):
        full, s_full = _frame(cornell, seed, fr, bounces=b, rr_start=2)
        parts = []
        for k in range(b + 2):
            img, s = _frame(cornell, seed, fr, bounces=b, rr_start=2, only_bounce=k)
            assert np.array_equal(np.asarray(s.pt_vertex), np.asarray(s_full.pt_vertex)), k
            assert all(int(getattr(s, f)) == int(getattr(s_full, f)) for f in render.STAT_FIELDS), k
            parts.append(img)
        assert not np.any(parts[b + 1]), "only_bounce > b renders nothing"
        assert all(p.sum() > 0 for p in parts[:b + 1])  # every bounce carries light in the Cornell box
        cam = camera_at(sc, jnp.uint32(fr), jnp.float32(0.0))  # the frame's camera (no orbit), as gbuffer_pass
        g = _primary(sc, accel, cfg.screen, jnp.uint32(seed), jnp.uint32(fr), cam)
        le = np.asarray(g.Le, np.float64).reshape(RES, RES, 3)
        total = le + np.sum(parts, axis=0)
        # float32 sums in another order: relative 1e-5 of the pixel (+ 1e-7 absolute for black pixels)
        np.testing.assert_allclose(total, full, rtol=1e-5, atol=1e-7)
    assert render.frame._cache_size() == n0


def test_per_bounce_counters_count_what_they_say(cornell):
    """T5 on the per-bounce table (b = 3, RR from x_2, cornell_1al, 4 frames through ``render``): its sums are
    the scalar counters (shadow rays, BSDF rays, vis_queries = lanes alive), rays = camera + sum_k pt_rays_b{k};
    lanes alive never increase with k and are 0 beyond b; a lane alive at x_{k+2} came from a BSDF ray of
    x_{k+1} that survived; no roulette kills before rr_start; RR off kills nothing.  Stable key names."""
    cfg, sc, accel = cornell
    n = RES * RES
    for rr in (True, False):
        p = render.make_params(3, cfg, pt={"bounces": 3, "rr": rr, "rr_start": 2})
        r = render.render(sc, cfg, 4, seed=3, params=p, timing=False, accel=accel)
        st = r.stats
        col = {f: np.array([st[f"pt_{f}_b{k}"] for k in range(MB + 1)]) for f in VERTEX_FIELDS}
        assert set(f"pt_{f}_b{k}" for f in VERTEX_FIELDS + ("rays", "rays_per_px", "shadow_rays_per_px", "alive_pct")
                   for k in range(MB + 1)) <= set(st)
        assert f"pt_alive_b{MB + 1}" not in st
        assert col["shadow_rays"].sum() == st["shadow_rays"]
        assert col["alive"].sum() == st["vis_queries"]
        assert st["rays"] == 4 * n + sum(st[f"pt_rays_b{k}"] for k in range(MB + 1))
        assert col["alive"][0] == st["shaded"]
        assert np.all(np.diff(col["alive"]) <= 0) and col["alive"][4] == 0 and col["alive"][3] > 0
        assert np.all(col["alive"][1:] <= col["bsdf_rays"][:-1])
        assert np.all(col["shadow_rays"] <= col["alive"]) and np.all(col["bsdf_rays"] <= col["alive"])
        assert col["rr_kills"][0] == 0  # x_1 < rr_start = 2
        assert (col["rr_kills"][1:4].sum() > 0) == rr
        assert st["pt_rays_per_px_b1"] == pytest.approx((col["shadow_rays"][1] + col["bsdf_rays"][1]) / (4 * n))
        assert st["pt_alive_pct_b0"] == pytest.approx(100.0 * col["alive"][0] / (4 * n))
    # other integrators have no per-bounce keys
    cv = render.RenderConfig(variant="vanilla", width=RES, height=RES)
    rv = render.render(sc, cv, 1, timing=False, accel=accel)
    assert not any(k.startswith("pt_") for k in rv.stats)


def test_only_bounce_knob_round_trips():
    c = K.configure("pt", {"pt.only_bounce": 2}, 8, 8)
    assert c.effective["pt.only_bounce"] == 2
    assert K.configure("pt", {}, 8, 8).effective["pt.only_bounce"] == -1
    assert K.registry()["pt.only_bounce"].traced


# ---------------------------------------------------------------------------------------------------
# cornell_glossy


def test_cornell_glossy_is_cornell_3al_with_ggx_floor_and_tall_block():
    """Same geometry, lights and camera as cornell_3al; the floor's two triangles carry s 0.8 / alpha 0.1, the tall
    block's ten s 1 / alpha 0.3, nothing else is glossy.  Registered like the other built-ins."""
    g, c = load_scene("cornell_glossy"), load_scene("cornell_3al")
    assert "cornell_glossy" in SCENE_NAMES and g.name == "cornell_glossy"
    assert g.features.has_glossy and not c.features.has_glossy
    assert np.array_equal(np.asarray(g.tri_verts), np.asarray(c.tri_verts))
    assert np.array_equal(np.asarray(g.light_power), np.asarray(c.light_power))
    spec, rough = np.asarray(g.mat_specular)[np.asarray(g.tri_mat)], np.asarray(g.mat_roughness)[np.asarray(g.tri_mat)]
    glossy = np.flatnonzero(spec > 0)
    assert len(glossy) == 12
    floor, tall = glossy[:2], glossy[2:]
    np.testing.assert_allclose(spec[floor], GLOSSY_FLOOR["specular"]) and np.testing.assert_allclose(
        rough[floor], GLOSSY_FLOOR["roughness"], rtol=1e-6)
    np.testing.assert_allclose(spec[tall], GLOSSY_TALL["specular"])
    np.testing.assert_allclose(rough[tall], GLOSSY_TALL["roughness"], rtol=1e-6)
    assert np.all(np.asarray(g.tri_verts)[floor][:, :, 1] == 0.0)  # the floor (y = 0)
    assert GLOSSY_FLOOR == {"specular": 0.8, "roughness": 0.1} and GLOSSY_TALL == {"specular": 1.0, "roughness": 0.3}


def test_cornell_glossy_renders_finite_and_differs_from_cornell_3al():
    """pt b = 1, 8 x 8, 2 spp, same seed: finite, lit, and another image than cornell_3al's (the floor and the
    tall block reflect differently; mean relative difference over pixels above 1 %)."""
    imgs = {}
    for name in ("cornell_glossy", "cornell_3al"):
        c = K.configure("pt", {"pt.bounces": 1, "pt.max_bounces": 1}, 8, 8, seed=2)
        r = render.render(load_scene(name), c.cfg, 2, seed=2, params=c.params, timing=False)
        assert r.stats["nonfinite"] == 0 and np.all(np.isfinite(r.image)) and r.image.mean() > 0, name
        imgs[name] = r.image.astype(np.float64)
    a, b = imgs["cornell_glossy"], imgs["cornell_3al"]
    assert np.mean(np.abs(a - b)) / np.mean(b) > 0.01
