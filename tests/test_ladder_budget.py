"""Time budgets, calibration reuse, Pareto fronts and timing hygiene (issue 15; ladder/budget.py)."""
import json
import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ladder import budget as B
from ladder import config as lc
from ladder import runner, tables

# ---------------------------------------------------------------------------------------------------
# Budget arithmetic


@settings(max_examples=400, deadline=None)
@given(st.floats(1e-3, 1e7), st.floats(1e-4, 1e5))
def test_frames_fill_the_budget_and_never_overrun_by_more_than_one_frame(budget, ms):
    n = B.frames_for_budget(budget, ms)
    assert n >= 1
    assert n * ms <= budget * (1 + 1e-9) + ms  # the rule: frames × ms ≤ budget + one frame
    if ms <= budget:
        assert n * ms <= budget * (1 + 1e-9)  # one frame fits: never over the budget
        assert (n + 1) * ms > budget  # and no further frame would have fitted
    else:
        assert n == 1  # a frame costlier than the budget: one frame, never zero


def test_frames_for_budget_exact_multiples_and_bad_input():
    assert B.frames_for_budget(100.0, 10.0) == 10
    assert B.frames_for_budget(0.3, 0.1) == 3  # 0.3 / 0.1 = 2.9999999999999996 in binary
    assert B.frames_for_budget(5.0, 10.0) == 1
    for bad in ((0.0, 1.0), (-1.0, 1.0), (math.nan, 1.0), (math.inf, 1.0), (10.0, 0.0), (10.0, math.nan)):
        with pytest.raises(ValueError):
            B.frames_for_budget(*bad)


@pytest.mark.parametrize("bad", ["budget_ms=0", "budget_ms=-5", "budget_ms=nan", "budget_ms=[]", "budget_ms=[10,0]",
                                 "budget_ms=1e12", "budget_ms=true"])
def test_bad_budget_is_a_config_error_naming_the_key(make_cfg, bad):
    with pytest.raises(lc.LadderConfigError) as e:
        lc.validate(make_cfg("step=9", bad))
    assert e.value.key == "budget_ms" and "(0, 1e+09]" in str(e.value)


def test_budget_runs_are_planned_without_frames_and_hash_apart(make_cfg, tmp_path):
    cfg = make_cfg("step=9", "scene=cornell_1al", "seeds=2", "budget_ms=[10,20]", f"results_dir={tmp_path}")
    runs = runner.plan_runs(cfg, [("cornell_1al", "cornell_1al", None, [])], runner.select_variants(cfg), warn=False)
    assert len(runs) == 3 * 2 * 2  # variants × budgets × seeds; the spp list is not used
    assert {r.spp for r in runs} == {0} and {r.budget_ms for r in runs} == {10.0, 20.0}
    assert runner.timing_mode(cfg) and not runner.timing_mode(make_cfg("step=9"))

    class Sc:
        content_hash = "x"

    a, b = (r for r in runs if r.variant == "vanilla" and r.seed == 0)
    assert runner.config_hash(a, Sc, cfg) != runner.config_hash(b, Sc, cfg)
    # a timing row is never reused on another device: the device is part of every run's hash
    assert runner.config_hash(a, Sc, cfg, "gpu:NVIDIA H100") != runner.config_hash(a, Sc, cfg, "gpu:NVIDIA H200")


# ---------------------------------------------------------------------------------------------------
# Calibration records: reused only on the same device kind and code version


class _Scene:
    content_hash = "scenehash"


def _run(**kw):
    base = dict(scene="cornell_1al", scene_used="cornell_1al", variant="vanilla", integrator="vanilla", sampler="power",
                features=(), width=8, height=8, spp=0, seed=0, warmup=1, accel="brute", applied=(), knobs=(("a", 1),),
                static="S", budget_ms=10.0)
    base.update(kw)
    return lc.RunSpec(**base)


def test_calibration_key_holds_device_code_and_every_timing_input():
    k = B.calibration_key(_run(), _Scene, "cpu:A", "c1")
    assert k == B.calibration_key(_run(seed=5, budget_ms=99.0), _Scene, "cpu:A", "c1")  # per cell, not per seed/budget
    for other in (B.calibration_key(_run(), _Scene, "gpu:H100", "c1"), B.calibration_key(_run(), _Scene, "cpu:A", "c2"),
                  B.calibration_key(_run(width=16), _Scene, "cpu:A", "c1"),
                  B.calibration_key(_run(knobs=(("a", 2),)), _Scene, "cpu:A", "c1"),
                  B.calibration_key(_run(warmup=64), _Scene, "cpu:A", "c1"),
                  B.calibration_key(_run(static="T"), _Scene, "cpu:A", "c1")):
        assert other != k


def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_calibration_reuse_rules(tmp_path, monkeypatch):
    import restirjax.render as R

    calls = []

    class Res:
        frame_ms = [2.0, 3.0, 4.0, 100.0]
        compile_s = 1.0

    def fake_render(*a, **k):
        calls.append(k.get("warmup"))
        return Res()

    monkeypatch.setattr(R, "render", fake_render)
    monkeypatch.setattr(lc, "to_runtime", lambda run: (None, None))
    kw = dict(results_dir=tmp_path, device="cpu:A", device_kind="cpu", code="c1", frames=4, write_text=_write)
    rec = B.calibrate(_run(), _Scene, None, **kw)
    assert calls == [1] and rec["ms_per_frame"] == 3.5  # the median: one slow frame does not move it
    assert B.calibrate(_run(seed=3), _Scene, None, **kw)["ms_per_frame"] == 3.5 and calls == [1]  # reused
    B.calibrate(_run(), _Scene, None, **{**kw, "device": "gpu:H100"})  # another device kind: measured
    B.calibrate(_run(), _Scene, None, **{**kw, "code": "c2"})  # another code version: measured
    B.calibrate(_run(), _Scene, None, **{**kw, "frames": 8})  # asks for more frames than were measured
    assert len(calls) == 4
    # a record edited to claim another device under the same key is not trusted
    path = tmp_path / "calibration" / f"{rec['key']}.json"
    bad = json.loads(path.read_text())
    bad["device"] = "gpu:H100"
    path.write_text(json.dumps(bad))
    B.calibrate(_run(), _Scene, None, **kw)
    assert len(calls) == 5
    path.write_text("{not json")  # unreadable: moved aside, measured again
    B.calibrate(_run(), _Scene, None, **kw)
    assert len(calls) == 6 and list((tmp_path / "calibration").glob("*.corrupt-*"))


# ---------------------------------------------------------------------------------------------------
# Pareto fronts


def test_pareto_mask_on_a_synthetic_set():
    cost = [1, 2, 3, 4, 2, 5, np.nan, 3]
    err = [9, 5, 5, 1, 6, 0.5, 0.1, 4]
    # (1,9) front; (2,5) front; (3,5) dominated by (2,5); (4,1) front; (2,6) dominated; (5,.5) front;
    # NaN never; (3,4) front (cheaper than (4,1)... and better than (2,5))
    assert B.pareto_mask(cost, err).tolist() == [True, True, False, True, False, True, False, True]
    assert B.pareto_mask([1, 1], [2, 2]).tolist() == [True, True]  # duplicates: neither dominates


def test_pareto_table_lists_each_scenes_front():
    rows = []
    for scene, pts in {"A": {"v": [(4, 10.0, 3.0), (16, 40.0, 1.5)], "w": [(4, 20.0, 2.0), (16, 80.0, 1.6)]},
                       "B": {"v": [(4, 10.0, 1.0)], "w": [(4, 5.0, 2.0)]}}.items():
        for var, lst in pts.items():
            for spp, ms, e in lst:
                for seed in range(2):
                    rows.append({"scene_label": scene, "variant": var, "spp": spp, "seed": seed, "err_pct": e,
                                 "total_ms": ms, "ms_per_frame": ms / spp, "status": "ok"})
    t = tables.pareto_table(pd.DataFrame(rows))
    lines = t.splitlines()[2:]
    assert [ln.split(" | ")[1] + ln.split(" | ")[3] for ln in lines] == ["vx4", "wx4", "vx16", "wx4", "vx4"]
    assert "w | — | x16" not in t  # (80 ms, 1.6) is dominated by (40 ms, 1.5)


# ---------------------------------------------------------------------------------------------------
# End to end: a budget job, its reuse, and timing_mode's bit-identity


@pytest.mark.slow
def test_budget_job_fills_every_cell_and_reruns_from_records(make_cfg, tmp_path):
    args = ("step=9", "scene=cornell_1al", "res=8", "seeds=2", "warmup=1", "reference.spp=16", "budget_ms=[8,30]",
            "budget_calib_frames=4", "flip=false", "progress=false", f"results_dir={tmp_path}")
    s = runner.run_step(make_cfg(*args), tmp_path / "a")
    assert s["rendered"] == 12 and s["failed"] == 0 and s["headline_budget_ms"] == 30.0
    df = pd.read_parquet(tmp_path / "a" / "metrics.parquet")
    assert (df["budget_frames"] == df["spp"]).all() and df["timing_mode"].all()
    # frames × calibrated ms ≤ budget + one frame, and every seed of a cell renders the same frames
    assert (df["budget_frames"] * df["calib_ms"] <= df["budget_ms"] + df["calib_ms"]).all()
    assert df.groupby(["variant", "budget_ms"])["spp"].nunique().max() == 1
    assert (df["total_ms"] > 0).all() and (df["ms_iqr"] >= 0).all()
    md = (tmp_path / "a" / "tables.md").read_text()
    for b in ("8", "30"):
        assert f"## Equal time at {b} ms" in md and f"Net at {b} ms:" in md
    eq = md.split("## Equal time at 8 ms")[1].split("\n\n")[1]
    assert "—" not in eq  # every cell filled
    assert "## Pareto front" in md and "## Time budgets" in md
    n_cal = len(list((tmp_path / "calibration").glob("*.json")))
    assert n_cal == 3  # one per scene × variant, shared by budgets and seeds
    s2 = runner.run_step(make_cfg(*args), tmp_path / "b")
    assert s2["rendered"] == 0 and s2["skipped"] == 12  # the calibration is reused, so the frames and hashes match
    assert len(list((tmp_path / "calibration").glob("*.json"))) == n_cal
    _pareto_notebook(tmp_path / "a", tmp_path / "plots", df, md)


def _pareto_notebook(results, out, df, md):
    """notebooks/pareto.py on the job: one PNG per scene, and the err% front it prints is the one tables.md lists."""
    import os
    from pathlib import Path

    jupytext = pytest.importorskip("jupytext")
    NotebookClient = pytest.importorskip("nbclient").NotebookClient
    pytest.importorskip("matplotlib")
    pytest.importorskip("ipykernel")
    root = Path(__file__).resolve().parents[1]
    backup = dict(os.environ)
    os.environ.update({"LADDER_RESULTS": str(results), "LADDER_PLOTS": str(out)})
    try:
        nb = jupytext.read(root / "notebooks" / "pareto.py")
        NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(out.parent)}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(backup)
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                   if o.get("output_type") == "stream")
    assert (out / "pareto__cornell_1al.png").stat().st_size > 0 and str(out / "pareto__cornell_1al.png") in text
    line = next(ln for ln in text.splitlines() if ln.startswith("front · Cornell box, 1 area light · err_pct: "))
    front = md.split("## Pareto front")[1].split("\n\n")[1].splitlines()[2:]
    members = [f"{r.split(' | ')[1]} {r.split(' | ')[3].split(' (')[0]}" for r in front]
    assert members and [m.split(" (")[0] for m in line.split(": ", 1)[1].split("; ")] == [
        f"{v} {x} @{b}ms" for v, x, b in ((m.split()[0], m.split()[1], _budget(df, m)) for m in members)]


def _budget(df, member):
    v, x = member.split()
    return f"{df[(df['variant'] == v) & (df['spp'] == int(x[1:]))]['budget_ms'].iloc[0]:g}"


@pytest.mark.slow
def test_timing_mode_changes_no_bit_of_a_cache_row(make_cfg, tmp_path):
    args = ("step=12", "variant=cache_on", "scene=cornell_3al", "res=8", "seeds=1", "spp=[3]", "warmup=2",
            "reference.spp=16", "flip=false", "progress=false", f"results_dir={tmp_path}")
    a = runner.run_step(make_cfg(*args, "timing_mode=false"), tmp_path / "a")
    b = runner.run_step(make_cfg(*args, "timing_mode=true"), tmp_path / "b")
    assert a["rendered"] == b["rendered"] == 1  # different configs (diagnostics is a static)
    da, db = (pd.read_parquet(tmp_path / x / "metrics.parquet") for x in ("a", "b"))
    assert da["image_hash"].iloc[0] == db["image_hash"].iloc[0]
    assert da["err_pct"].iloc[0] == db["err_pct"].iloc[0]
    assert not da["timing_mode"].iloc[0] and db["timing_mode"].iloc[0]
    assert da["config_hash"].iloc[0] != db["config_hash"].iloc[0]


def test_timing_table_has_median_iqr_and_compile_columns():
    df = pd.DataFrame([{"scene_label": "S", "variant": "v", "spp": 4, "seed": s, "ms_per_frame": 2.0 + s,
                        "ms_iqr": 0.5, "compile_s": 3.0, "rmse": 0.1, "mrays_per_s": 1.0, "status": "ok"}
                       for s in range(2)])
    t = tables.timing_table(df, 4)
    assert t.splitlines()[0] == "| Scene | Variant | ms | IQR ms | compile s | rmse | Mrays/s |"
    assert t.splitlines()[2] == "| S | v | 2.50 | 0.50 | 3.0 | 0.1000 | 1.00 |"


def test_frame_time_stats():
    s = B.frame_time_stats([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert s["total_ms"] == 10.0 and s["ms_p25"] == 1.75 and s["ms_p75"] == 3.25 and s["ms_iqr"] == 1.5


def test_budget_table_golden():
    rows = []
    for scene, vs in {"S": {"base": (8, [3.0, 3.1, 3.2]), "ours": (20, [2.0, 2.1, 2.2])},
                      "T": {"base": (8, [1.0, 1.1, 1.2]), "ours": (20, [1.05, 1.1, 1.15])}}.items():
        for v, (frames, errs) in vs.items():
            for seed, e in enumerate(errs):
                rows.append({"scene_label": scene, "variant": v, "spp": frames, "seed": seed, "err_pct": e,
                             "budget_ms": 100.0, "status": "ok"})
    assert tables.budget_table(pd.DataFrame(rows), "err_pct", 100.0, "base") == """\
| Scene | base | ours | Δ vs base |
|---|---|---|---|
| S | 3.10 (x8) | 2.10 (x20) | −1.00 win |
| T | 1.10 (x8) | 1.10 (x20) | 0.00 parity |
Net at 100 ms: 1 win / 1 parity / 0 trails. Cumulative −1.00pp ahead of base on aggregate."""
