"""The structural-equivalence claim (the notebook's restir_2d ≡ restir_3d), made a test.

restir_3d's world cells at ``footprint_px = 16`` reproduce restir_2d's 16-px screen-tile pool layout
exactly when the geometry lets them: a fronto-parallel plane whose hash-grid cells are aligned with
the screen tiles (``aligned_plane``: every tile's pixels fall in one cell, checked below).  There the
two variants must be equivalent: a TOST on the paired per-seed err% (same camera rays and fresh
candidates per seed) with a ±5 % margin at ``ALPHA`` (tests/conftest.py) — at 32×32 px and 10 seeds
the 99 % CI of the difference is ~±0.25 pp on a ~10 % err, so 5 % is the finest margin this size
resolves.

The positive control: on ``cornell_32pl`` a screen tile straddles surfaces at different depths that
world cells keep apart, so the layouts differ and the same comparison finds restir_3d better beyond
noise (paired t at ``ALPHA``): our ladder step 04's matrix-wide result, where the notebook's
|2d − 3d| ≤ 0.03 pp does not reproduce.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from restirjax.accel import build_accel
from restirjax.integrators.gbuffer import camera_at, primary
from restirjax.pipeline import Screen
from restirjax.metrics.image import compute_metrics
from restirjax.render import RenderConfig, make_params, render
from restirjax.restir import hashgrid
from restirjax.restir.config import PRESETS
from restirjax.scene import load_scene
from restirjax.scene.scene import CameraSpec, Material, make_scene

from conftest import ALPHA  # both tests here must reject: their false failure is a miss (power), not ALPHA

RES = 32  # 2 x 2 screen tiles of 16 px
SEEDS = 10
LEVEL = 14  # hash-grid level of the aligned cells


def aligned_plane():
    """A lit plane at z0 seen head-on, its world cells (level 14, size = scale * 2^-4) = the screen tiles."""
    a = 4.0
    scale = np.float32(np.linalg.norm([2 * a, 2 * a, 0.0]))  # make_scene's bounding-box diagonal
    size = float(scale * np.float32(2.0**-18) * np.float32(2.0**LEVEL))
    z0 = 0.5 * size  # mid-cell in z: no hit point sits on a cell boundary
    vfov = 20.0
    dist = size / np.tan(np.radians(vfov / 2))  # 16 px of a 32 px image span one cell on the plane
    rng = np.random.default_rng(7)
    lights = [((float(x), float(y), z0 - 0.3 - 0.4 * rng.random()), tuple(map(float, 0.05 + 0.2 * rng.random(3))))
              for x, y in rng.uniform(-1.2 * size, 1.2 * size, (12, 2))]
    v = [[-a, -a, z0], [a, -a, z0], [a, a, z0], [-a, a, z0]]
    return make_scene(np.array(v), np.array([[0, 1, 2], [0, 2, 3]]), np.zeros(2, int), [Material()],
                      CameraSpec(origin=(0, 0, z0 - dist), target=(0, 0, z0), vfov_deg=vfov), point_lights=lights,
                      name="aligned_plane")


def _errs(scene, variant, ref):
    st = dataclasses.replace(PRESETS[variant][0], candidate_visibility=False)
    cfg = RenderConfig(variant=variant, width=RES, height=RES, restir=st)
    out = []
    for s in range(SEEDS):
        r = render(scene, cfg, 4, seed=s + 1, warmup=16, timing=False, params=make_params(s + 1, cfg))
        assert r.stats["nonfinite"] == 0
        out.append(compute_metrics(r.image, ref, flip=False)["err_pct"])
    return np.array(out)


def _paired(scene):
    ref = render(scene, RenderConfig(variant="vanilla", sampler="power", width=RES, height=RES), 512, seed=999,
                 timing=False).image
    e2, e3 = _errs(scene, "restir_2d", ref), _errs(scene, "restir_3d", ref)
    return e2, e3 - e2


def test_aligned_cells_are_the_screen_tiles():
    scene = aligned_plane()
    cam = camera_at(scene, jnp.uint32(0), jnp.float32(0.0))
    g = primary(scene, build_accel(scene), Screen(RES, RES), jnp.uint32(1), jnp.uint32(0), cam)
    base = scene.scale * 2.0**-18
    level = hashgrid.level_of(16.0 * hashgrid.pixel_size(cam, g.depth, RES), base)
    c = np.asarray(hashgrid.cell_coords(g.x, level, base))
    idx = np.arange(RES * RES)
    tile = (idx // RES // 16) * 2 + idx % RES // 16
    assert np.asarray(g.hit).all() and set(np.unique(np.asarray(level))) == {LEVEL}
    cells = [set(map(tuple, c[tile == t])) for t in range(4)]
    assert all(len(x) == 1 for x in cells) and len(set.union(*cells)) == 4


@pytest.mark.slow
def test_restir_3d_equals_restir_2d_where_the_layouts_coincide():
    e2, d = _paired(aligned_plane())
    margin = 0.05 * e2.mean()
    se = d.std(ddof=1) / np.sqrt(SEEDS)
    t_crit = stats.t.ppf(1 - ALPHA, SEEDS - 1)  # TOST: two one-sided tests at alpha each
    assert d.mean() - t_crit * se > -margin and d.mean() + t_crit * se < margin, (e2.mean(), d.mean(), se)


@pytest.mark.slow
def test_layouts_differ_on_cornell_32pl_and_the_test_sees_it():
    e2, d = _paired(load_scene("cornell_32pl"))
    t = d.mean() / (d.std(ddof=1) / np.sqrt(SEEDS))
    assert t < -stats.t.ppf(1 - ALPHA / 2, SEEDS - 1), (e2.mean(), d.mean(), t)  # restir_3d better
