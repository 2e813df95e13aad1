"""notebooks/vt_vs_metric.py on a real tiny step-13 sweep (ladder CLI in a subprocess): it runs headless,
writes its PNGs and prints, per scene × spp, the optimum vt of each metric, Spearman's ρ(art5, relmse)
and the computed anti-correlated-optima verdict.

Everything writes under tmp_path (results, references, the JAX compilation cache).
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENE, LABEL = "cornell_1pl", "Cornell box, 1 point light"
SPPS = (1, 2)


def _env(results):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["RESTIRJAX_RESULTS"] = str(results)
    env.pop("RESTIRJAX_ASSETS", None)  # matrix asset scenes fall back to their proxies, as on CI
    return env


@pytest.mark.slow
def test_vt_notebook_on_tiny_step13_sweep(tmp_path):
    jupytext = pytest.importorskip("jupytext")
    NotebookClient = pytest.importorskip("nbclient").NotebookClient
    pytest.importorskip("matplotlib")
    pytest.importorskip("ipykernel")

    results = tmp_path / "results"
    cmd = [sys.executable, "-m", "ladder", "step=13", f"scene={SCENE}", "res=8", f"spp=[{','.join(map(str, SPPS))}]",
           "seeds=2", "warmup=2", "reference.spp=16", "viscache.vt=[0.01,0.3]", "flip=false", "progress=false",
           f"results_dir={results}", f"jax_cache_dir={tmp_path / 'jax_cache'}", "name=t"]
    p = subprocess.run(cmd, cwd=ROOT, env=_env(results), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"{' '.join(cmd)} -> {p.returncode}\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    assert (results / "step_13" / "t" / "metrics.parquet").exists()

    out = tmp_path / "plots"
    env_backup = dict(os.environ)
    os.environ.update({"LADDER_RESULTS": str(results / "step_13" / "t"), "LADDER_PLOTS": str(out)})
    os.environ.pop("LADDER_KNOB", None)  # the default, viscache.vt
    try:
        nb = jupytext.read(ROOT / "notebooks" / "vt_vs_metric.py")
        NotebookClient(nb, timeout=300, kernel_name="python3",
                       resources={"metadata": {"path": str(tmp_path)}}).execute()
    finally:
        os.environ.clear()
        os.environ.update(env_backup)

    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                   if o.get("output_type") == "stream")
    for spp in SPPS:
        assert (out / f"vt_vs_metric__{SCENE}__x{spp}.png").stat().st_size > 0
        assert str(out / f"vt_vs_metric__{SCENE}__x{spp}.png") in text  # the notebook prints what it wrote
        line = next((ln for ln in text.splitlines()
                     if ln.startswith(f"optimum viscache.vt · {LABEL} · x{spp} · cache_on: ")), None)
        assert line is not None, text
        for m in ("err_pct", "art5", "rmse", "relmse", "psnr"):
            assert f" {m} " in line, line  # each metric's optimum vt, one of the swept values
            assert line.split(f" {m} ", 1)[1].split(" ", 1)[0].split("/")[0] in ("0.01", "0.3"), line
        assert "flip" not in line  # flip=false: the all-NaN family is skipped
        assert "anti-correlated optima:" in text and f"for {LABEL} x{spp} (cache_on)." in text
    assert (out / f"vt_equal_time__{SCENE}.png").stat().st_size > 0
    assert text.count("Spearman ρ(art5, relmse) over 2 vt values: ") == len(SPPS), text
    assert text.count("fall at opposite ends of the swept range [0.01, 0.3]") + text.count("is a tie") == len(SPPS)
