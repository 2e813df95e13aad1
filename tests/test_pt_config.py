"""Bad path-tracer settings are refused before anything renders (issue 12, pathtracing.md §1.5): the ladder's
command line (one job and a ``-m`` sweep) exits 2 with one line naming the key, the value and the allowed
range; ``knobs.configure`` and ``render.make_params`` raise errors naming the key.  No statistics here.

Allowed ranges, as declared in ``restirjax/integrators/pt.py``:
  pt.bounces     an integer in [0, pt.max_bounces] (pt.max_bounces: static, in [0, 64])
  pt.rr_pmax     a number in [1e-06, 1]: the spec's (0, 1] with a floor, so that 1/P (the survivors'
                 weight) stays below 1e6 in float32
  pt.only_bounce an integer in [-1, 64] (-1 = every bounce)
There are no level rules yet (§2), so ``pt.level_rule`` is an unknown key.
"""
from __future__ import annotations

import pytest

from restirjax import knobs as K
from restirjax import render
from restirjax.integrators.pt import PTConfigError, PTStatic


@pytest.mark.parametrize("args,key,allowed", [
    (["pt.bounces=9"], "pt.bounces", "an integer in [0, pt.max_bounces=8]"),
    (["pt.max_bounces=2"], "pt.bounces", "an integer in [0, pt.max_bounces=2]"),  # step 17 sweeps b up to 4
    (["pt.max_bounces=65"], "pt.max_bounces", "an integer in [0, 64]"),
    (["pt.rr_pmax=0"], "pt.rr_pmax", "a number in [1e-06, 1]"),
    (["pt.rr_pmax=1.5"], "pt.rr_pmax", "a number in [1e-06, 1]"),
    (["pt.rr_pmax=-0.1"], "pt.rr_pmax", "a number in [1e-06, 1]"),
    (["pt.only_bounce=-2"], "pt.only_bounce", "an integer in [-1, 64]"),
    (["-m", "pt.bounces=1,9"], "pt.bounces", "an integer in [0, pt.max_bounces=8]"),  # one bad job of a sweep
    (["-m", "pt.rr_pmax=0.9,0"], "pt.rr_pmax", "a number in [1e-06, 1]"),
    (["pt.level_rule=cone"], "pt.level_rule", ""),  # not declared (yet): an unknown key
])
def test_ladder_refuses_bad_pt_config_before_rendering(args, key, allowed, tmp_path, monkeypatch, capsys, no_render):
    from ladder.__main__ import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as ei:
        main(args[:1] * (args[0] == "-m") + ["step=17", "scene=cornell_1al", f"results_dir={tmp_path / 'r'}"]
             + args[1 if args[0] == "-m" else 0:])
    err = capsys.readouterr().err.strip().splitlines()
    assert ei.value.code == 2, err
    assert err and err[-1].startswith(f"ladder: config error: {key}=") and allowed in err[-1], err
    assert "Traceback" not in "\n".join(err)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("kv,key", [
    ({"pt.only_bounce": -2}, "pt.only_bounce"), ({"pt.only_bounce": 65}, "pt.only_bounce"),
    ({"pt.only_bounce": 1.5}, "pt.only_bounce"), ({"pt.rr_pmax": float("nan")}, "pt.rr_pmax"),
    ({"pt.bounces": -1}, "pt.bounces"), ({"pt.max_bounces": True}, "pt.max_bounces"),
])
def test_configure_names_the_key(kv, key):
    with pytest.raises(K.KnobError) as ei:
        K.configure("pt", kv, 8, 8)
    assert ei.value.key == key and str(ei.value).startswith(f"{key}=")


def test_direct_api_names_the_key():
    cfg = render.RenderConfig(variant="pt", width=4, height=4, pt=PTStatic(2))
    for pt, key in (({"bounces": 3}, "pt.bounces"), ({"rr_pmax": 0.0}, "pt.rr_pmax"),
                    ({"only_bounce": -5}, "pt.only_bounce"), ({"level_rule": "cone"}, "pt")):
        with pytest.raises(render.ConfigError, match=f"^{key}="):
            render.make_params(0, cfg, pt=pt)
    with pytest.raises(PTConfigError, match="^pt.max_bounces=-1 "):
        PTStatic(-1)
