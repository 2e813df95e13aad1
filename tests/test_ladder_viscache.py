"""The ladder's visibility-cache steps (12–16, 18): features, carries, the cache tables, multirun vt sweeps.

Planning tests render nothing; the multirun test renders a tiny step-13 sweep on a Cornell box.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from ladder import carries as C
from ladder import config as lc
from ladder import runner, steps, tables

ROOT = Path(__file__).resolve().parents[1]


def _plan(cfg):
    lc.validate(cfg)
    plan = steps.plan_variants(cfg.step, runner.select_variants(cfg), True)
    assert not plan.refusal, plan.refusal
    return runner.plan_runs(cfg, [(s, s, None, []) for s in lc.as_list(cfg.scene)], plan.run, warn=False)


def test_cache_steps_are_runnable_and_only_feature_variants_get_the_cache(make_cfg, tmp_path):
    rows = {r["id"]: r for r in steps.list_steps()}
    for sid in (12, 13, 14, 15, 16, 18):
        assert rows[sid]["runnable"], rows[sid]
    runs = _plan(make_cfg("step=12", "scene=cornell_1al", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    by = {r.variant: dict(r.knobs) for r in runs}
    assert not any(k.startswith("viscache.") for k in by["cache_off"])  # no feature: no cache, no columns
    assert by["cache_on"]["viscache.mode"] == "skip" and by["cache_on"]["viscache.ct"] == 2.0
    assert by["cache_cv"]["viscache.mode"] == "cv_rr" and "viscache.probe_rate" not in by["cache_cv"]
    assert "viscache.q_min" in by["cache_cv"] and "viscache.q_min" not in by["cache_on"]
    # a vt sweep multiplies only the cache variant's runs
    runs = _plan(make_cfg("step=13", "scene=sponza", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    assert sum(r.variant == "cache_off" for r in runs) == 1
    assert sorted(dict(r.knobs)["viscache.vt"] for r in runs if r.variant == "cache_on") == [0.001, 0.01, 0.1, 0.3]


def test_bad_cache_config_is_an_error_naming_the_key(make_cfg, tmp_path):
    with pytest.raises(lc.LadderConfigError, match=r"viscache\.vt=2 is not allowed: a number in \[0, 1\]"):
        lc.validate(make_cfg("step=12", "viscache.vt=2"))
    # the ladder applies a top-level cache knob to the cache variants only; none consumes it on step 02
    with pytest.raises(lc.LadderConfigError, match=r"viscache\.ct=4\.0 is not allowed: no variant of step 02"):
        _plan(make_cfg("step=2", "scene=cornell_1al", "viscache.ct=4", f"results_dir={tmp_path}"))


def test_carries_flow_from_one_step_to_the_next(make_cfg, tmp_path):
    """Step 13's decided vt reaches step 14's variants that do not set vt themselves; a variant's own
    value, a sweep and the command line all override it; carries=false ignores the file."""
    C.save(tmp_path, 13, {"viscache.vt": {"value": 0.01, "rule": "test"}}, tmp_path / "job")
    runs = _plan(make_cfg("step=14", "scene=sponza", "seeds=1", "spp=[4]", f"results_dir={tmp_path}"))
    vt = {r.variant: dict(r.knobs).get("viscache.vt") for r in runs}
    assert vt["ct2"] == vt["ct4"] == vt["se_0.05"] == 0.01  # carried
    assert vt["R"] == 0.0  # the variant's own value wins
    assert vt["cache_off"] is None
    runs = _plan(make_cfg("step=14", "scene=sponza", "seeds=1", "spp=[4]", f"results_dir={tmp_path}", "viscache.vt=0.2"))
    assert {dict(r.knobs).get("viscache.vt") for r in runs if r.variant == "ct2"} == {0.2}
    runs = _plan(make_cfg("step=14", "scene=sponza", "seeds=1", "spp=[4]", f"results_dir={tmp_path}", "carries=false"))
    assert {dict(r.knobs).get("viscache.vt") for r in runs if r.variant == "ct2"} == {0.1}  # the declared default


def test_carry_rules_decide_from_rows():
    from omegaconf import OmegaConf

    step = OmegaConf.create({"carries_out": ["viscache.vt", "viscache.ct"],
            "carry_rules": {"viscache.vt": {"metric": "err_pct", "spp": 16, "pick": "best"},
                            "viscache.ct": {"metric": "art5", "spp": 4, "pick": "smallest_at_parity",
                                            "variants": ["a"]}}})
    rows = []
    for seed in range(3):
        for vt, e in ((0.01, 5.0), (0.1, 4.0), (0.3, 4.5)):
            rows.append({"variant": "a", "spp": 16, "seed": seed, "viscache.vt": vt, "viscache.ct": 2.0,
                         "err_pct": e + 0.01 * seed, "art5": 1.0, "status": "ok"})
        for ct, a in ((2.0, 20.0), (4.0, 18.0), (8.0, 17.9)):
            rows.append({"variant": "a", "spp": 4, "seed": seed, "viscache.vt": 0.1, "viscache.ct": ct,
                         "err_pct": 1.0, "art5": a + 0.1 * seed, "status": "ok"})
    d = C.decide(pd.DataFrame(rows), step)
    assert d["viscache.vt"]["value"] == 0.1  # lowest mean err% at x16
    assert d["viscache.ct"]["value"] == 4.0  # 4 is at parity with the best (8): the smallest such ct
    with pytest.raises(C.CarryError):
        C.check_rules(OmegaConf.create({"carries_out": ["x"], "carry_rules": {"x": {"metric": "art5", "pick": "median"}}}))


def test_identical_and_optimum_tables():
    rows = []
    for v, h in (("R", "aa"), ("g1", "aa"), ("g2", "bb")):
        for seed in range(2):
            rows.append({"scene_label": "S", "variant": v, "spp": 4, "seed": seed, "image_hash": h, "stats_hash": "s",
                         "status": "ok"})
    md = tables.identical_table(pd.DataFrame(rows), "R")
    assert "| S | g1 | x4 | yes | 2/2 |" in md and "| S | g2 | x4 | no | 0/2 |" in md
    rows = []
    for vt, art5, relmse in ((0.001, 15.0, 0.45), (0.01, 16.0, 0.3), (0.1, 20.0, 0.2), (0.3, 28.0, 0.09)):
        rows.append({"scene_label": "S", "variant": "c", "spp": 16, "seed": 0, "viscache.vt": vt, "art5": art5,
                     "relmse": relmse, "err_pct": 1.0, "rmse": relmse, "psnr": 30 - relmse, "flip": 0.1})
    md = tables.optimum_table(pd.DataFrame(rows), "viscache.vt")
    assert "0.001 (15.00)" in md and "0.3 (0.0900)" in md and "−1.00" in md  # art5 and relmse optima at opposite ends


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "joblib"])
def test_multirun_vt_sweep_aggregate_and_carries(tmp_path, launcher):
    """``python -m ladder -m step=13 viscache.vt=0.01,0.3 spp=[16]`` (basic and joblib launchers; step 13 decides
    its vt at x16): one job per vt,
    the aggregate holds both, and ``ladder.aggregate --save-carries`` decides step 13's vt from all jobs."""
    if launcher == "joblib":
        pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    env = dict(os.environ, PYTHONPATH=str(ROOT), RESTIRJAX_RESULTS=str(tmp_path))
    env.pop("RESTIRJAX_ASSETS", None)
    cmd = [sys.executable, "-m", "ladder", "-m", "step=13", "scene=cornell_1pl", "viscache.vt=0.01,0.3", "spp=[16]",
           "seeds=2", "res=12", "warmup=4", "reference.spp=32", "flip=false", "progress=false", "name=vt",
           f"results_dir={tmp_path}", f"jax_cache_dir={tmp_path / 'jc'}"]
    if launcher == "joblib":
        cmd += ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    sweep = tmp_path / "step_13" / "multirun_vt"
    agg = pd.read_parquet(sweep / "aggregate.parquet")
    assert sorted(set(agg["viscache.vt"].dropna())) == [0.01, 0.3]
    assert "vc_traced_pct" in agg and (agg[agg["variant"] == "cache_off"]["vc_traced_pct"] == 100.0).all()
    assert not C.path(tmp_path).exists() or "viscache.vt" not in json.loads(C.path(tmp_path).read_text())
    p = subprocess.run([sys.executable, "-m", "ladder.aggregate", str(sweep), "--save-carries"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    got = json.loads(C.path(tmp_path).read_text())
    assert got["viscache.vt"]["value"] in (0.01, 0.3) and got["viscache.vt"]["step"] == 13
    assert "Per-metric optimum of `viscache.vt`" in (sweep / "aggregate.md").read_text()
