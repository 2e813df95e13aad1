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
    ("out=x.png", "out"), ("out=.exr", "out"), ("sampler=magic", "sampler"), ("variant=pt", "variant"),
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
