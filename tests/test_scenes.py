"""Scene registry, built-in Cornell boxes, procedural proxies, asset loading and malformed input."""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pytest

from restirjax.scene import SCENE_NAMES, SceneError, load_mesh, load_scene, load_scene_file, scene_label
from restirjax.scene import builtin, proxies
from restirjax.scene.scene import luminance

CORNELLS = ("cornell_1al", "cornell_1pl", "cornell_3al", "cornell_32pl")


def _assets_dir() -> Path | None:
    env = os.environ.get("RESTIRJAX_ASSETS")
    cands = ([Path(env)] if env else []) + [Path(__file__).resolve().parents[1].parent / "shared" / "assets"]
    return next((c for c in cands if (c / "sponza" / "Sponza_LowPoly.gltf").is_file()), None)


ASSETS = _assets_dir()
needs_assets = pytest.mark.skipif(ASSETS is None, reason="shared assets (sponza) not available")


def _project(scene, p):
    """Image-plane coordinates (x right, y up) in units of tan(half vfov)."""
    c = scene.camera
    d = np.asarray(p, np.float64) - np.asarray(c.origin)
    z = d @ np.asarray(c.forward)
    return (d @ np.asarray(c.right)) / z / float(c.tan_half_fov), (d @ np.asarray(c.up)) / z / float(c.tan_half_fov)


# --- registry --------------------------------------------------------------------------------------


def test_names_and_labels():
    assert SCENE_NAMES[:7] == ("cornell_1al", "cornell_1pl", "cornell_3al", "cornell_32pl", "sponza",
                               "bistro_interior", "bistro_exterior")
    assert set(SCENE_NAMES[7:]) == set(proxies.PROXIES) | {"cornell_glossy"}
    assert scene_label("sponza") == "Sponza (Crytek, decimated 63k)"
    for n in proxies.PROXIES:
        assert "(proxy)" in scene_label(n)
    with pytest.raises(SceneError, match="valid names: cornell_1al"):
        load_scene("no_such_scene")
    with pytest.raises(SceneError):
        scene_label("no_such_scene")


def test_cache_returns_same_object():
    assert load_scene("cornell_1al") is load_scene("cornell_1al")


# --- Cornell boxes ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CORNELLS)
def test_cornell_features(name):
    s = load_scene(name)
    f = s.features
    assert 28 <= f.n_tris <= 40 and not f.use_bvh
    assert not f.has_sun and not f.has_env and not f.has_glossy
    expected = {"cornell_1al": (2, 0), "cornell_1pl": (0, 1), "cornell_3al": (6, 0), "cornell_32pl": (0, 32)}
    assert (f.n_emissive, f.n_points) == expected[name]
    assert s.light_power.shape == (f.n_lights,)
    assert "(proxy)" not in s.label


def test_cornell_equal_power():
    ref = float(np.sum(np.asarray(load_scene("cornell_1al").light_power), dtype=np.float64))
    for n in CORNELLS[1:]:
        p = float(np.sum(np.asarray(load_scene(n).light_power), dtype=np.float64))
        assert abs(p - ref) / ref < 1e-4, (n, p, ref)


def test_cornell_equal_power_per_channel():
    ref = builtin.total_power_rgb()
    for n in CORNELLS:
        s = load_scene(n)
        lt = np.asarray(s.light_tri)
        area = np.asarray(s.tri_area, np.float64)[lt]
        rgb = (np.pi * area[:, None] * np.asarray(s.light_radiance, np.float64)).sum(0)
        rgb = rgb + 4 * np.pi * np.asarray(s.point_intensity, np.float64).sum(0)
        np.testing.assert_allclose(rgb, ref, rtol=1e-5)
    assert ref == pytest.approx(np.pi * 130 * 105 * np.array([18.387, 13.9873, 6.75357]))


def test_cornell_camera_and_red_wall_left():
    s = load_scene("cornell_1al")
    c = s.camera
    np.testing.assert_allclose(np.asarray(c.origin), [278, 273, -800])
    np.testing.assert_allclose(np.asarray(c.forward), [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(np.asarray(c.up), [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(np.asarray(c.right), np.cross([0, 0, 1], [0, 1, 0]), atol=1e-7)
    assert float(c.tan_half_fov) == pytest.approx(np.tan(np.radians(39.3077 / 2)), rel=1e-6)
    tv, mat = np.asarray(s.tri_verts), np.asarray(s.tri_mat)
    albedo = np.asarray(s.mat_albedo)
    red = int(np.argmax(albedo[:, 0] - albedo[:, 1]))
    green = int(np.argmax(albedo[:, 1] - albedo[:, 0]))
    xr, _ = _project(s, tv[mat == red].reshape(-1, 3).mean(0))
    xg, _ = _project(s, tv[mat == green].reshape(-1, 3).mean(0))
    assert xr < -0.3 and xg > 0.3  # red on the image's left half, green on the right
    # every vertex in front of the camera and inside the frame (the box fills the image)
    for p in tv.reshape(-1, 3):
        x, y = _project(s, p)
        assert abs(x) <= 1.01 and abs(y) <= 1.01


def test_cornell_orientation():
    s = load_scene("cornell_1al")
    n, tv = np.asarray(s.tri_normal), np.asarray(s.tri_verts)
    lt = np.asarray(s.light_tri)
    np.testing.assert_allclose(n[lt], [[0, -1, 0]] * len(lt), atol=1e-6)
    assert np.allclose(tv[lt][..., 1], 548.3)
    assert float(np.asarray(s.light_two_sided).max()) == 0.0
    # room surfaces face the room centre; the light and block tops face down / up consistently
    c = tv.mean(1)
    floor = np.abs(c[:, 1]) < 1e-3
    ceil = np.abs(c[:, 1] - 548.8) < 1e-3
    assert np.all(n[floor][:, 1] > 0.99) and np.all(n[ceil][:, 1] < -0.99)
    for name in ("cornell_3al", "cornell_32pl", "cornell_1pl"):
        s2 = load_scene(name)
        lt2 = np.asarray(s2.light_tri)
        assert np.all(np.asarray(s2.tri_normal)[lt2][:, 1] < -0.999)
    # 3al quads inside the ceiling and disjoint
    s3 = load_scene("cornell_3al")
    q = np.asarray(s3.tri_verts)[np.asarray(s3.light_tri)].reshape(3, 6, 3)
    lo, hi = q.min(1), q.max(1)
    assert np.all(lo[:, 0] > 0) and np.all(hi[:, 0] < 556) and np.all(lo[:, 2] > 0) and np.all(hi[:, 2] < 559.2)
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.any(hi[i] < lo[j]) or np.any(hi[j] < lo[i])
    assert len({tuple(np.round(r, 3)) for r in np.asarray(s3.light_radiance)}) == 3
    p = np.asarray(load_scene("cornell_32pl").point_pos)
    assert np.all((p[:, 1] >= 500) & (p[:, 1] <= 530))


# --- proxies ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(proxies.PROXIES))
def test_proxy_size_and_determinism(name):
    # The build-time spec (< 2 s, typically ~0.3 s) is a benchmark, not a test: wall-clock asserts fail
    # on loaded machines.
    build = proxies.PROXIES[name]
    a = build()
    b = build()
    assert a.content_hash == b.content_hash and a.content_hash
    f = a.features
    assert f.n_tris >= 50_000 and f.use_bvh and not f.has_glossy
    assert "(proxy)" in a.label
    lo, hi = np.asarray(a.bounds_lo), np.asarray(a.bounds_hi)
    o = np.asarray(a.camera.origin)
    assert np.all(o > lo) and np.all(o < hi)
    assert f.n_emissive > 0


def test_proxy_light_classes():
    sp = load_scene("sponza_proxy")
    assert sp.features.has_sun and sp.features.has_env and sp.features.env_kind == "gradient"
    assert 6 <= sp.features.n_emissive <= 12  # a few area-light quads (2 tris each)
    bi = load_scene("bistro_interior_proxy")
    mat_em = np.asarray(bi.mat_emission).max(1) > 0
    used_emissive_mats = np.unique(np.asarray(bi.tri_mat)[np.asarray(bi.light_tri)])
    assert mat_em[used_emissive_mats].all()
    assert len(used_emissive_mats) >= 300  # one material per bulb
    assert bi.features.n_emissive >= 1000
    assert not bi.features.has_sun and not bi.features.has_env
    be = load_scene("bistro_exterior_proxy")
    assert be.features.has_env and be.features.n_emissive >= 100 * 20
    lamps = np.unique(np.asarray(be.tri_mat)[np.asarray(be.light_tri)])
    assert len(lamps) >= 101  # >= 100 lamp materials + the lit-window material


# --- Sponza and asset scenes -----------------------------------------------------------------------


@needs_assets
def test_sponza_from_assets():
    s = load_scene("sponza", ASSETS)
    f = s.features
    assert 63_000 <= f.n_tris <= 63_200
    assert f.has_sun and f.has_env and 3 <= f.n_emissive // 2 <= 6
    assert s.label == "Sponza (Crytek, decimated 63k)"
    lo, hi = np.asarray(s.bounds_lo), np.asarray(s.bounds_hi)
    np.testing.assert_allclose(lo, [-15.37, -1.01, -9.46], atol=0.05)
    np.testing.assert_allclose(hi, [14.40, 11.44, 8.84], atol=0.05)
    o = np.asarray(s.camera.origin)
    assert np.all(o > lo) and np.all(o < hi)
    assert np.all(np.asarray(s.tri_normal)[np.asarray(s.light_tri)][:, 1] < -0.999)
    assert s.features.n_materials >= 3


@needs_assets
def test_sponza_env_var(monkeypatch):
    monkeypatch.setenv("RESTIRJAX_ASSETS", str(ASSETS))
    assert load_scene("sponza").features.n_tris > 60_000


def test_missing_assets_name_stand_in(tmp_path, monkeypatch):
    with pytest.raises(SceneError, match="sponza_proxy") as e:
        load_scene("sponza", tmp_path)
    assert "Sponza_LowPoly.gltf" in str(e.value)
    monkeypatch.delenv("RESTIRJAX_ASSETS", raising=False)
    with pytest.raises(SceneError, match="sponza_proxy"):
        load_scene("sponza")
    for n in ("bistro_interior", "bistro_exterior"):
        with pytest.raises(SceneError, match=f"{n}_proxy") as e:
            load_scene(n, tmp_path)
        assert "bistro" in str(e.value)


# --- loaders and malformed input -------------------------------------------------------------------


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


@pytest.mark.parametrize("fname,data", [
    ("empty.obj", b""),
    ("empty.glb", b""),
    ("garbage.glb", bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8))),
    ("garbage.ply", b"ply\nformat nonsense\n" + bytes(range(256))),
    ("nofaces.obj", "v 0 0 0\nv 1 0 0\n"),
    ("nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n"),
])
def test_malformed_files_raise_scene_error(tmp_path, fname, data):
    p = _write(tmp_path, fname, data)
    with pytest.raises(SceneError, match=fname.replace(".", r"\.")):
        load_mesh(p)


def test_missing_mesh_file(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_mesh(tmp_path / "nope.glb")


def _yaml(tmp_path, mesh_name, extra=""):
    p = tmp_path / "scene.yaml"
    p.write_text(f"name: user\nmesh: {mesh_name}\nmaterials:\n  default: {{albedo: [0.5, 0.5, 0.5]}}\n"
                 "quads:\n  - {center: [0.5, 2, 0.5], u: [0.2, 0, 0], v: [0, 0, 0.2], facing: [0, -1, 0],"
                 " emission: [5, 5, 5]}\n"
                 "env: {zenith: [0.1, 0.1, 0.1]}\n"
                 f"camera: {{origin: [0.5, 1, -3], target: [0.5, 0.5, 0]}}\n{extra}")
    return p


def test_scene_file_degenerate_removed_and_counted(tmp_path, caplog):
    _write(tmp_path, "degen.obj", "v 0 0 0\nv 1 0 0\nv 0 0 1\nv 2 0 0\nv 1 0 1\n"
           "f 1 3 2\nf 1 2 4\nf 2 3 5\n")  # face 2 is collinear (zero area)
    with caplog.at_level(logging.WARNING):
        s = load_scene_file(_yaml(tmp_path, "degen.obj"))
    assert s.features.n_tris == 2 + 2  # 2 good mesh tris + the quad light
    assert "removed 1 degenerate" in caplog.text
    assert s.features.n_emissive == 2 and s.features.env_kind == "constant"
    assert np.all(np.asarray(s.tri_normal)[np.asarray(s.light_tri)][:, 1] < -0.999)


def test_scene_file_errors(tmp_path):
    _write(tmp_path, "nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match="NaN"):
        load_scene_file(_yaml(tmp_path, "nan.obj"))
    _write(tmp_path, "ok.obj", "v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 3 2\n")
    with pytest.raises(SceneError, match="not in the mesh groups"):
        load_scene_file(_yaml(tmp_path, "ok.obj", "materials:\n  groups: {nosuch: {albedo: [1, 1, 1]}}\n"))
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(SceneError, match="invalid YAML"):
        load_scene_file(bad)
    with pytest.raises(SceneError, match="not found"):
        load_scene_file(tmp_path / "missing.yaml")
    with pytest.raises(SceneError, match="asset not found"):
        load_scene_file(_yaml(tmp_path, "missing.obj"))


def test_gltf_node_transform_applied(tmp_path):
    import trimesh

    m = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)
    sc = trimesh.Scene()
    sc.add_geometry(m, node_name="n", geom_name="tri", transform=np.diag([2.0, 2.0, 2.0, 1.0]))
    p = tmp_path / "t.glb"
    sc.export(str(p))
    v, f, g, names = load_mesh(p)
    assert np.allclose(v.max(0), [2, 2, 0]) and f.shape == (1, 3) and len(names) == 1


def test_bistro_user_asset_emissive_materials_become_lights(tmp_path):
    import trimesh
    from trimesh.visual.material import PBRMaterial

    wall = trimesh.Trimesh([[0, 0, 0], [4, 0, 0], [0, 0, 3]], [[0, 2, 1]], process=False)
    lamp = trimesh.Trimesh([[1, 2, 1], [1.2, 2, 1], [1, 2, 1.2]], [[0, 1, 2]], process=False)
    wall.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(name="wall", baseColorFactor=[0.5, 0.25, 0.1, 1]))
    lamp.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(name="lamp", emissiveFactor=[1.0, 0.8, 0.5]))
    sc = trimesh.Scene()
    sc.add_geometry(wall, geom_name="wall")
    sc.add_geometry(lamp, geom_name="lamp")
    (tmp_path / "bistro").mkdir()
    sc.export(str(tmp_path / "bistro" / "Interior.glb"))
    s = load_scene("bistro_interior", tmp_path)
    assert s.features.n_emissive == 1 and s.features.n_tris == 2
    np.testing.assert_allclose(np.asarray(s.light_radiance)[0], 50.0 * np.array([1.0, 0.8, 0.5]), rtol=1e-6)
    alb = np.asarray(s.mat_albedo)
    assert np.any(np.all(np.abs(alb - [0.5, 0.25, 0.1]) < 0.01, axis=1))
