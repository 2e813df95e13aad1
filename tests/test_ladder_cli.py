"""The ladder through its real CLI: end-to-end step 00, resumability, kill + resume, launchers,
the one-compilation sweep, and the notebooks on a tiny sweep's results.

Everything writes under tmp_path (results, references, the JAX compilation cache).  Subprocesses
share one persistent compilation cache per session so each compiles the frame once.
"""
import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["res=32", "reference.spp=64", "warmup=2", "progress=false", "flip=true"]
REQUIRED_COLUMNS = [
    "step", "scene", "scene_used", "scene_label", "variant", "integrator", "sampler", "spp", "seed", "width",
    "height", "warmup", "err_pct", "art5", "rmse", "relmse", "psnr", "flip", "ms_per_frame", "mrays_per_s",
    "shaded", "shadow_rays", "vis_queries", "rays", "rays_traced_pct", "shadow_rays_per_px", "rays_per_px",
    "nonfinite", "status", "config_hash", "device", "device_kind", "jax_version", "numpy_version",
    "restirjax_version", "git_commit", "accel_backend",
]


@pytest.fixture(scope="session")
def jax_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("jax_cache")


def _env(results):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["RESTIRJAX_RESULTS"] = str(results)
    env.pop("RESTIRJAX_ASSETS", None)  # matrix asset scenes fall back to their proxies, as on CI
    return env


def ladder(results, jax_cache, *args, check=True, timeout=300):
    cmd = [sys.executable, "-m", "ladder", *args, f"results_dir={results}", f"jax_cache_dir={jax_cache}"]
    p = subprocess.run(cmd, cwd=ROOT, env=_env(results), capture_output=True, text=True, timeout=timeout)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} -> {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


@pytest.fixture(scope="module")
def e2e(tmp_path_factory, jax_cache):
    results = tmp_path_factory.mktemp("e2e") / "results"
    p = ladder(results, jax_cache, "step=00", "scene=cornell_1al", "spp=4", "seeds=2", "name=first", *TINY)
    return results, p


@pytest.mark.slow
def test_e2e_step00_through_cli(e2e):
    results, p = e2e
    run = results / "step_00" / "first"
    df = pd.read_parquet(run / "metrics.parquet")
    assert len(df) == 2 and sorted(df["seed"]) == [0, 1] and set(df["spp"]) == {4}
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    assert not missing, missing
    assert (df["status"] == "ok").all() and (df["nonfinite"] == 0).all()
    assert df["err_pct"].between(0, 100).all() and (df["ms_per_frame"] > 0).all()
    assert df["config_hash"].nunique() == 2
    md = (run / "tables.md").read_text()
    assert md.startswith("# Step 00 — Baseline")
    assert "| Cornell box, 1 area light | vanilla | x4 |" in md and "## Equal time" in md
    from restirjax.reference import code_version

    assert f"(code {code_version(everything=True)[:10]})." in md  # the code the table came from, whatever git says
    for ext in ("exr", "png"):
        assert (run / "images" / f"cornell_1al__vanilla__x4.{ext}").stat().st_size > 0
        assert (run / "images" / f"cornell_1al__reference.{ext}").exists()
    cfg = (run / "config.yaml").read_text()
    assert "id: 0" in cfg and "spp: 4" in cfg
    assert json.loads((run / "summary.json").read_text())["rendered"] == 2
    assert len(list((results / "references" / "cornell_1al").glob("*.exr"))) == 2  # mean + var
    assert "cornell_1al vanilla x4 seed 1: err%" in p.stdout + p.stderr  # one log line per run


@pytest.mark.slow
def test_rerun_renders_nothing(e2e, jax_cache):
    results, _ = e2e
    ladder(results, jax_cache, "step=00", "scene=cornell_1al", "spp=4", "seeds=2", "name=second", *TINY)
    s = json.loads((results / "step_00" / "second" / "summary.json").read_text())
    assert (s["rendered"], s["skipped"]) == (0, 2)
    a = pd.read_parquet(results / "step_00" / "first" / "metrics.parquet")
    b = pd.read_parquet(results / "step_00" / "second" / "metrics.parquet")
    pd.testing.assert_frame_equal(a[["config_hash", "err_pct", "rmse"]], b[["config_hash", "err_pct", "rmse"]])
    assert (results / "step_00" / "second" / "images" / "cornell_1al__vanilla__x4.exr").exists()


def test_step_cannot_run_and_config_errors_exit_2(tmp_path, jax_cache):
    # (every configured step can run today; the "cannot run" exit 3 is tested in-process with a fake pending row:
    # tests/test_ladder_pt_steps.py::test_a_step_whose_rows_are_all_pending_cannot_run)
    p = ladder(tmp_path, jax_cache, "viscache.vt=1.5", check=False)
    assert p.returncode == 2 and "viscache.vt=1.5 is not allowed: a number in [0, 1]" in p.stderr
    assert "Traceback" not in p.stderr
    p = ladder(tmp_path, jax_cache, "seeds=many", check=False)  # a type error from the structured schema
    assert p.returncode == 2 and "seeds" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "ladder", "--list"], cwd=ROOT, env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "00    yes" in p.stdout and "17    yes      Multibounce taxonomy — runnable" in p.stdout
    assert "20    yes      PT DI: resampling at secondary vertices — runnable" in p.stdout


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory, jax_cache):
    """A 12-run sweep killed (SIGKILL) after some runs finished, then re-run to completion."""
    results = tmp_path_factory.mktemp("kill") / "results"
    args = ["step=00", "scene=cornell_1al", "spp=[1,2,3,4,5,6]", "seeds=2", "res=32", "reference.spp=64",
            "warmup=150", "progress=false", "flip=false"]
    cmd = [sys.executable, "-m", "ladder", *args, "name=killed", f"results_dir={results}", f"jax_cache_dir={jax_cache}"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=_env(results), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    rec = results / "step_00" / "runs"
    t0 = time.time()
    while time.time() - t0 < 240:
        if len(list(rec.glob("*.json"))) >= 3 or proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    before = {p.name: (p.stat().st_mtime_ns, p.read_text()) for p in rec.glob("*.json")}
    ladder(results, jax_cache, *args, "name=resumed")
    return results, before


@pytest.mark.slow
def test_kill_then_resume_renders_only_missing(killed_sweep):
    results, before = killed_sweep
    assert 3 <= len(before) < 12, f"the kill should land mid-sweep ({len(before)} of 12 finished)"
    s = json.loads((results / "step_00" / "resumed" / "summary.json").read_text())
    assert s["total"] == 12 and s["skipped"] == len(before) and s["rendered"] == 12 - len(before)
    rec = results / "step_00" / "runs"
    for name, (mtime, text) in before.items():  # the finished runs are intact
        assert (rec / name).stat().st_mtime_ns == mtime and (rec / name).read_text() == text
    df = pd.read_parquet(results / "step_00" / "resumed" / "metrics.parquet")
    assert len(df) == 12 and df["config_hash"].nunique() == 12
    assert not (results / "step_00" / "killed" / "metrics.parquet").exists()


def _sweep_dir(results, name, step="00"):
    return results / f"step_{step}" / f"multirun_{name}"


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["joblib", "submitit_local"])
def test_multirun_launchers(tmp_path, jax_cache, launcher):
    pytest.importorskip(f"hydra_plugins.hydra_{launcher.split('_')[0]}_launcher")
    extra = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else ["hydra.launcher.timeout_min=10"]
    ladder(tmp_path, jax_cache, "-m", "step=00", "scene=cornell_1al", "spp=2,4", "seeds=1", f"name={launcher}",
           f"hydra/launcher={launcher}", *extra, *TINY, timeout=400)
    sweep = _sweep_dir(tmp_path, launcher)
    jobs = sorted(p.parent.name for p in sweep.glob("*/metrics.parquet"))
    assert jobs == ["0", "1"]
    agg = pd.read_parquet(sweep / "aggregate.parquet")
    assert sorted(agg["spp"]) == [2, 4]
    md = (sweep / "aggregate.md").read_text()
    assert "| Cornell box, 1 area light | vanilla | x2 |" in md and "| Cornell box, 1 area light | vanilla | x4 |" in md
    # the aggregate CLI rebuilds the same table from the folder
    p = subprocess.run([sys.executable, "-m", "ladder.aggregate", str(sweep)], cwd=ROOT, env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "| Cornell box, 1 area light | vanilla | x2 |" in p.stdout


@pytest.mark.skipif(importlib.util.find_spec("ray") is None or
                    importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None,
                    reason="ray / hydra-ray-launcher not installed (extra `ray`)")
@pytest.mark.slow
def test_multirun_ray_local(tmp_path, jax_cache):
    ladder(tmp_path, jax_cache, "-m", "step=00", "scene=cornell_1al", "spp=2,4", "seeds=1", "name=ray",
           "hydra/launcher=ladder_ray", "+hydra.launcher.ray.init.num_cpus=2", *TINY, timeout=600)
    assert (_sweep_dir(tmp_path, "ray") / "aggregate.parquet").exists()


@pytest.mark.slow
def test_traced_knob_sweep_compiles_frame_once(tmp_path, monkeypatch):
    """A 3-job in-process multirun (basic launcher) over the seed compiles ``frame`` once; a further
    sweep over a traced knob of the variant (restir.spatial.radius) compiles nothing, and each job's rows
    record the radius it rendered with."""
    from ladder.__main__ import main
    from restirjax.render import frame

    monkeypatch.setenv("RESTIRJAX_RESULTS", str(tmp_path))
    monkeypatch.chdir(ROOT)
    common = ["step=11", "variant=bias_basic", "scene=cornell_1al", "res=16", "spp=2", "seeds=1", "warmup=1",
              "reference.spp=16", f"results_dir={tmp_path}", "progress=false", "flip=false", "jax_cache=false"]
    n0 = frame._cache_size()
    main(["-m", *common, "seed0=0,1,2", "name=seeds"])
    n1 = frame._cache_size()
    main(["-m", *common, "restir.spatial.radius=4,8,16", "name=radius"])
    n2 = frame._cache_size()
    info = f"frame cache sizes {n0} -> {n1} -> {n2}"
    print(info)
    assert n1 - n0 == 1, f"a 3-job seed sweep must compile frame once: {info}"
    assert n2 == n1, f"a traced-knob sweep must not recompile: {info}"
    for name, col, vals in (("seeds", "seed", [0, 0, 1, 1, 2, 2]),
                            ("radius", "restir.spatial.radius", [4.0, 4.0, 8.0, 8.0, 16.0, 16.0])):
        agg = pd.read_parquet(_sweep_dir(tmp_path, name, "11") / "aggregate.parquet")
        assert sorted(agg[col]) == vals  # two runs per job: step 11 sweeps the boiling filter 0 / 0.2


@pytest.mark.slow
def test_notebooks_execute_on_sweep_results(killed_sweep, tmp_path):
    jupytext = pytest.importorskip("jupytext")
    NotebookClient = pytest.importorskip("nbclient").NotebookClient
    pytest.importorskip("matplotlib")
    pytest.importorskip("ipykernel")

    results, _ = killed_sweep
    out = tmp_path / "plots"
    env_backup = dict(os.environ)
    os.environ.update({"LADDER_RESULTS": str(results / "step_00" / "resumed"), "LADDER_PLOTS": str(out)})
    try:
        for name in ("knob_vs_metric", "pareto"):
            nb = jupytext.read(ROOT / "notebooks" / f"{name}.py")
            NotebookClient(nb, timeout=300, kernel_name="python3",
                           resources={"metadata": {"path": str(tmp_path)}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(env_backup)
    assert (out / "knob_vs_metric__spp.png").stat().st_size > 0
    assert (out / "pareto__cornell_1al.png").stat().st_size > 0
