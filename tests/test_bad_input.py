"""Bad input that must be refused before anything is written or rendered: output names that would leave
the results folder, scene names that would move the reference cache, and the render CLI's keys."""
from __future__ import annotations

import numpy as np
import pytest

from restirjax.scene.scene import CameraSpec, Material, SceneError, make_scene


@pytest.mark.parametrize("override,key", [
    ("name=../../x", "name"), ("name=a/b", "name"), ("name=.hidden", "name"), ("name=", "name"),
    ("name=ok,../x", "name"), ("results_dir=", "results_dir"), ("results_dir=/", "results_dir"),
])
def test_ladder_output_names_refused_before_any_folder_exists(override, key, tmp_path, monkeypatch, capsys):
    from ladder.__main__ import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as ei:
        main(["step=00", "scene=cornell_1al", override] + ([] if key == "results_dir" else
                                                           [f"results_dir={tmp_path / 'r'}"]))
    err = capsys.readouterr().err.strip().splitlines()
    assert ei.value.code == 2 and err[-1].startswith(f"ladder: config error: {key}="), err
    assert not (tmp_path / "r").exists() and not list(tmp_path.iterdir())  # nothing was written anywhere here


def _tiny(name):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    return make_scene(v, np.array([[0, 1, 2]]), np.array([0]), [Material(albedo=(0.5, 0.5, 0.5), emission=(1, 1, 1))],
                      CameraSpec(origin=(0.3, 0.3, 2.0), target=(0.3, 0.3, 0.0)), name=name)


@pytest.mark.parametrize("name", ["../escape", "a/b", "..", ".x", "", "x" * 200, "a\\b"])
def test_scene_names_that_are_paths_are_refused(name):
    with pytest.raises(SceneError, match="scene name"):
        _tiny(name)


def test_plain_scene_name_accepted():
    assert _tiny("my_scene-1.v2").name == "my_scene-1.v2"


@pytest.mark.parametrize("arg,key", [
    ("spp=1_0", "spp"), ("spp=0", "spp"), ("spp=2000000", "spp"), ("spp=abc", "spp"), ("flip=abc", "flip"),
    ("out=x.png", "out"), ("out=.exr", "out"), ("sampler=magic", "sampler"), ("variant=bdpt_lvc", "variant"),
    ("seed=-1", "seed"), ("seed=99999999999", "seed"), ("res=9000", "res"), ("width=0", "width"),
    ("warmup=-3", "warmup"), ("reference_spp=0", "reference_spp"), ("reference_sampler=x", "reference_sampler"),
    ("scene=nowhere", "scene"), ("bogus=1", "bogus"), ("spp", "spp"),
])
def test_render_cli_bad_values_exit_2(arg, key, tmp_path, monkeypatch, capsys):
    from restirjax.__main__ import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as ei:
        main(["render", arg, f"results={tmp_path / 'r'}", "out=" + str(tmp_path / "o.exr")] if not arg.startswith("out=")
             else ["render", arg, f"results={tmp_path / 'r'}"])
    err = capsys.readouterr().err
    assert ei.value.code == 2, err
    assert key in err and "Traceback" not in err
    assert not (tmp_path / "r").exists() and not (tmp_path / "o.exr").exists()


# ---------------------------------------------------------------------------------------------------
# Broken scenes never score as perfect: refused before rendering

_QUAD_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
_QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
_CAM = CameraSpec(origin=(0.5, 0.5, 2.0), target=(0.5, 0.5, 0.0))
_LAMP = Material(albedo=(0.5, 0.5, 0.5), emission=(1, 1, 1))
_GREY = Material(albedo=(0.5, 0.5, 0.5))


@pytest.mark.parametrize("kw,match", [
    (dict(materials=[_GREY]), "no light"),
    (dict(camera=CameraSpec(origin=(0.5, 0.5, 2.0), target=(0.5, 0.5, 5.0))), "no geometry is in the camera's view"),
    (dict(camera=CameraSpec(origin=(30.0, 0.5, 2.0), target=(40.0, 0.5, 2.0))), "no geometry is in the camera's view"),
    (dict(materials=[Material(albedo=(0.5, 0.5, 0.5), emission=(1e38, 1e38, 1e38))]), "emission is non-finite or beyond"),
    (dict(point_lights=[((0.5, 0.5, 1.0), (float("inf"), 1.0, 1.0))]), "point-light intensity"),
    (dict(exposure=float("nan")), "exposure"),
    (dict(exposure=0.0), "exposure"),
    (dict(vertices=np.vstack([_QUAD_V, [[1e30, 0, 0], [1e30, 1, 0], [1e30, 0, 1]]]),
          faces=np.vstack([_QUAD_F, [[4, 5, 6]]]), face_material=np.zeros(3, int)), "beyond"),
])
def test_broken_scene_refused(kw, match):
    from restirjax.scene import check_renderable

    args = dict(vertices=_QUAD_V, faces=_QUAD_F, face_material=np.zeros(len(kw.get("faces", _QUAD_F)), int),
                materials=[_LAMP], camera=_CAM)
    args.update(kw)
    with pytest.raises(SceneError, match=match):
        check_renderable(make_scene(args.pop("vertices"), args.pop("faces"), args.pop("face_material"),
                                    args.pop("materials"), args.pop("camera"), name="broken", **args))


def test_far_triangle_does_not_make_others_degenerate():
    """Degeneracy is relative to each triangle's own size: a big far triangle removes nothing else."""
    v = np.vstack([_QUAD_V * 1e-3, [[1e6, 0, 0], [1e6 + 1, 0, 0], [1e6, 1, 0]]])
    f = np.vstack([_QUAD_F, [[4, 5, 6]]])
    s = make_scene(v, f, np.zeros(3, int), [_LAMP], _CAM, name="far")
    assert s.features.n_tris == 3
    sliver = make_scene(np.vstack([_QUAD_V, [[0, 0, 1], [1, 0, 1], [2, 1e-13, 1]]]), np.vstack([_QUAD_F, [[4, 5, 6]]]),
                        np.zeros(3, int), [_LAMP], _CAM, name="sliver")
    assert sliver.features.n_tris == 2  # the collinear one is removed


def test_broken_asset_is_an_error_not_a_stand_in(monkeypatch):
    """A present but broken asset scene (here: no light) is a config error; only a missing asset runs the proxy."""
    from omegaconf import OmegaConf

    from ladder import runner
    from ladder.config import LadderConfigError
    from restirjax.scene import registry

    dark = make_scene(_QUAD_V, _QUAD_F, np.zeros(2, int), [_GREY], _CAM, name="bistro_interior")
    monkeypatch.setattr(registry, "_load_cached", lambda name, assets_dir: dark)
    cfg = OmegaConf.create({"scene": ["bistro_interior"], "assets_dir": None, "proxy_fallback": True})
    with pytest.raises(LadderConfigError, match=r"scene='bistro_interior' is not allowed: a renderable scene: .*no light"):
        runner.resolve_scenes(cfg)


# ---------------------------------------------------------------------------------------------------
# Every rejection happens before rendering: every job of a sweep is validated first

@pytest.mark.parametrize("args,code,needle", [
    (["step=-1"], 2, "step='-1' is not allowed"),
    (["step=1.5"], 2, "step='1.5' is not allowed"),
    (["-m", "step=00", "scene=cornell_1al", "res=16,0,24"], 2, "res=0 is not allowed: an integer in [1, 8192]"),
    (["-m", "step=00", "scene=cornell_1al", "spp=4,-1"], 2, "spp=-1 is not allowed"),
    (["-m", "step=00", "scene=cornell_1al", "pool.k_pool=8,9"], 2, "no variant of step 00"),
    (["seeds=many"], 2, "seeds='many' is not allowed"),
    (["res=1.5"], 2, "res=1.5 is not allowed"),
    (["nosuchkey=3"], 2, "nosuchkey"),
    (["step=00", "scene=cornell_1al", "RESULTS_UNDER_A_FILE"], 4, "I/O error: results_dir="),
])
def test_rejected_before_any_job_renders(args, code, needle, no_render, tmp_path, capsys):
    from ladder.__main__ import main

    blocker = tmp_path / "a_file"
    blocker.write_text("")
    args = [f"results_dir={blocker / 'sub'}" if a == "RESULTS_UNDER_A_FILE" else a for a in args]
    if not any(a.startswith("results_dir=") for a in args):
        args.append(f"results_dir={tmp_path / 'r'}")
    with pytest.raises(SystemExit) as ei:
        main(args + ["progress=false", "jax_cache=false"])
    err = capsys.readouterr().err.strip().splitlines()
    assert ei.value.code == code, err
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "r").exists()

