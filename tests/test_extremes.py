"""Numerical extremes: finite output, no NaN/Inf, no crash (DESIGN.md §11)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from restirjax.render import RenderConfig, render
from restirjax.scene.scene import CameraSpec, Environment, Material, Sun, make_scene

RES = 12


def scene_with(emitter_size=None, emission=(0, 0, 0), point=None, albedo=0.6, sun=None, env=None,
               cam=((0, 4, -6), (0, 0, 0))):
    verts = [[-10, 0, -10], [-10, 0, 10], [10, 0, 10], [10, 0, -10]]
    faces = [[0, 1, 2], [0, 2, 3]]
    fmat = [0, 0]
    mats = [Material(albedo=(albedo,) * 3)]
    if emitter_size is not None:
        s = emitter_size
        verts += [[0, 2, 0], [s, 2, 0], [s, 2, s]]
        faces.append([4, 5, 6])  # normal -y
        fmat.append(1)
        mats.append(Material(albedo=(0, 0, 0), emission=emission))
    pls = [] if point is None else [point]
    return make_scene(np.array(verts, float), np.array(faces), np.array(fmat), mats,
                      CameraSpec(origin=cam[0], target=cam[1]), point_lights=pls, sun=sun, env=env)


def check(scene, spp=2, sampler="power"):
    r = render(scene, RenderConfig(sampler=sampler, width=RES, height=RES), spp, seed=1)
    assert r.stats["nonfinite"] == 0
    assert np.all(np.isfinite(r.image))
    return r


def test_tiny_bright_emitter():
    side = math.sqrt(2e-8)  # area 1e-8
    L = 1e6 / (math.pi * 1e-8)  # power 1e6
    r = check(scene_with(emitter_size=side, emission=(L, L, L)))
    assert r.image.max() > 0


def test_point_light_next_to_surface():
    r = check(scene_with(point=((0.0, 1e-4, 0.0), (1.0, 1.0, 1.0))))
    assert r.image.max() > 0


def test_grazing_camera_and_light():
    sc = scene_with(point=((0.0, 1e-3, 8.0), (5.0, 5.0, 5.0)), cam=((0, 1e-3, -9.9), (0, 0, 10)))
    check(sc)


def test_no_lights_is_black():
    r = check(scene_with())
    assert r.image.max() == 0
    assert r.stats["shadow_rays"] == 0


@pytest.mark.parametrize("sampler", [pytest.param("uniform", marks=pytest.mark.slow), "power"])  # ~20 s each
def test_black_albedo_everything_on(sampler):
    sc = scene_with(emitter_size=1.0, emission=(5, 5, 5), point=((1, 1, 1), (3, 3, 3)), albedo=0.0,
                    sun=Sun(direction=(0.3, 1, 0.2), radiance=(1e4, 1e4, 1e4), angular_radius_deg=0.5),
                    env=Environment(zenith=(0.2, 0.3, 1.0), horizon=(0.8, 0.8, 0.9), ground=(0.1, 0.1, 0.1)))
    assert sc.features.n_lights == 4 and sc.features.has_sun and sc.features.env_kind == "gradient"
    r = check(sc, spp=1, sampler=sampler)
    # Zero albedo means zero unshadowed contribution: every shadow ray is skipped (early-out).
    assert r.stats["vis_queries"] > 0 and r.stats["shadow_rays"] == 0


def test_zero_angular_radius_sun_is_a_directional_light():
    sc = scene_with(sun=Sun(direction=(0, 1, 0), radiance=(1, 1, 1), angular_radius_deg=0.0))
    r = check(sc, spp=1)
    assert r.image.max() > 0
