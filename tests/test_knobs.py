"""The knob registry: every declared knob rejects bad values through the real ladder entry point (exit 2,
one line naming the key, before anything renders), presets round-trip into rows, overrides change images."""
from __future__ import annotations

import math

import numpy as np
import pytest

from restirjax import knobs as K
from restirjax.scene import load_scene

# A step whose variants consume each knob (pending knobs: any step, their range is checked first).
STEP_OF = {"vanilla": "00", "rtxdi_falcor": "02", "rtxdi_library": "02", "restir_2d": "03", "restir_3d": "09",
           "pt": "17", "bdpt": "49", "restir_pt": "41"}


def _bad_values(k: K.Knob):
    if k.kind == "choice":
        return [("unknown", "bogus"), ("wrong type", 3)]
    if k.kind == "bool":
        return [("wrong type", 3), ("wrong type", "maybe")]
    out = [("wrong type", "abc"), ("nan", "nan")]
    if math.isfinite(k.lo):
        out.append(("below", k.lo - 1))
    if math.isfinite(k.hi):
        out.append(("above", k.hi + 1 if k.kind == "int" else k.hi * 2 + 1))
    if k.kind == "int":
        out.append(("non-integer", (k.lo if math.isfinite(k.lo) else 0) + 1.5))
    if k.pow2:
        out.append(("not a power of two", 3))
    return out


CASES = [(k.key, why, v) for k in K.registry().values() for why, v in _bad_values(k)]


@pytest.fixture
def no_rendering(no_render, monkeypatch, tmp_path):
    """``no_render`` (conftest) with the results folder in ``tmp_path``."""
    monkeypatch.setenv("RESTIRJAX_RESULTS", str(tmp_path))
    return tmp_path


@pytest.mark.slow  # ~160 in-process ladder invocations
@pytest.mark.parametrize("key,why,value", CASES, ids=[f"{k}-{w}-{v}" for k, w, v in CASES])
def test_bad_knob_value_exits_2_before_rendering(key, why, value, no_rendering, capsys):
    from ladder.__main__ import main

    k = K.registry()[key]
    step = STEP_OF[k.used_by[0]] if k.used_by else "00"
    with pytest.raises(SystemExit) as ei:
        main([f"step={step}", "scene=cornell_1al", f"{key}={value}", f"results_dir={no_rendering}",
              "progress=false", "jax_cache=false", "hydra.run.dir=" + str(no_rendering / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert ei.value.code == 2, err
    assert err and err[-1].startswith(f"ladder: config error: {key}=") and "is not allowed" in err[-1], err
    assert "Traceback" not in "\n".join(err)


def test_registry_declarations_are_complete():
    """Each knob has one home: a field of a renderer config type (or the pending list), consumers,
    a range or choices; traced knobs are the Params leaves."""
    from restirjax.restir.config import RestirParams
    from restirjax.viscache.config import VisCacheParams

    reg = K.registry()
    assert len(reg) == len(set(reg))
    fields = {f for f in RestirParams.__dataclass_fields__}
    for k in reg.values():
        assert k.owner in ("render", "render_params", "static", "params", "vc_static", "vc_params", "pt_static",
                           "pt_params", "bdpt_static", "bdpt_params", "rpt_static", "rpt_params", "pending"), k
        if k.owner == "render_params":  # the render's own traced leaves (camera_orbit)
            from restirjax.render import Params
            assert k.traced and k.field in Params.__dataclass_fields__
        if k.owner == "vc_params":
            assert k.traced and k.field in VisCacheParams.__dataclass_fields__
        if k.owner == "rpt_params":
            from restirjax.integrators.restir_pt import RestirPTParams
            assert k.traced and k.field in RestirPTParams.__dataclass_fields__
        if k.owner != "pending":
            assert k.used_by, k.key
        if k.kind == "choice":
            assert k.choices, k.key
        if k.owner == "params":
            assert k.traced and k.field in fields
    assert {k.field for k in reg.values() if k.owner == "params"} == fields  # every traced field is a knob
    assert {k.field for k in reg.values() if k.owner == "vc_params"} == set(VisCacheParams.__dataclass_fields__)


@pytest.mark.parametrize("preset", K.RTXDI_PRESETS)
def test_preset_round_trip(preset):
    """A preset run records exactly the preset's declared values, and they are what the renderer gets."""
    from restirjax.restir.config import PRESETS

    c = K.configure(preset, {}, 16, 16)
    st, pv = PRESETS[preset]
    assert c.cfg.restir == st
    for key, v in c.effective.items():
        k = K.registry()[key]
        want = getattr(st, k.field) if k.owner == "static" else pv.get(k.field)
        if k.owner in ("render", "render_params"):
            continue
        assert v == pytest.approx(want), (key, v, want)
    lib = K.configure("rtxdi_library", {}, 16, 16).effective
    assert (lib["restir.spatial.radius"], lib["restir.temporal.bias_correction"], lib["restir.boiling_filter"]) == \
        (32.0, "raytraced", 0.2)
    assert K.configure("rtxdi_falcor", {}, 16, 16).effective["restir.spatial.iterations"] == 5


@pytest.mark.slow
@pytest.mark.parametrize("preset,key,value", [("rtxdi_falcor", "restir.spatial.iterations", 1),
                                              ("rtxdi_library", "restir.spatial.radius", 4.0),
                                              ("rtxdi_library", "restir.bias_correction", "off")])
def test_explicit_override_changes_the_image(preset, key, value):
    from restirjax.render import render

    scene = load_scene("cornell_3al")
    imgs = []
    for kv in ({}, {key: value}):
        c = K.configure(preset, kv, 12, 12, seed=3)
        assert kv == {} or c.effective[key] == value
        imgs.append(render(scene, c.cfg, 2, seed=3, warmup=6, params=c.params, timing=False).image)
    assert not np.array_equal(imgs[0], imgs[1])
