# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Knob vs metric
#
# Every swept knob of a ladder sweep against every metric, one panel per metric family:
# perceptual (err%, art5) and linear (rmse, relmse, psnr).  Reads the `metrics.parquet` files under
# the results folder (`ladder.aggregate.collect`); writes one PNG per knob.
#
# Run headless: `LADDER_RESULTS=results/step_13 jupytext --to notebook --execute notebooks/knob_vs_metric.py`

# %% tags=["parameters"]
import os

RESULTS = os.environ.get("LADDER_RESULTS", "results")  # a sweep dir, a step folder or all of results/
OUT = os.environ.get("LADDER_PLOTS", "")  # '' -> <RESULTS>/plots
KNOB = os.environ.get("LADDER_KNOB", "")  # '' -> every column that varies (dotted knobs, spp, res)

# %%
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ladder.notebook import load_finished

root = Path(RESULTS)
df, out = load_finished(root, OUT)  # every finished run below RESULTS (duplicate config hashes dropped)
print(f"{len(df)} runs from {df['job_dir'].nunique()} job(s)")

# %%
# the swept knobs: dotted config keys that vary, and spp / resolution when they vary
candidates = [c for c in df.columns if "." in c] + ["spp", "width", "height"]
knobs = [KNOB] if KNOB else [c for c in candidates if c in df and df[c].astype(str).nunique() > 1]
knobs = [k for k in knobs if k not in ("height",) or "width" not in knobs]
print("swept:", knobs)

FAMILIES = [("perceptual (%)", ["err_pct", "art5"]), ("linear", ["rmse", "relmse", "psnr"])]


def panel(ax, d, knob, metrics):
    """Mean ± seed std of each metric against the knob, one line per scene × variant."""
    twin = None
    for (scene, variant), g in d.groupby(["scene_label", "variant"], sort=False):
        for m in metrics:
            if m not in g:
                continue
            s = g.groupby(knob)[m].agg(["mean", "std"]).reset_index().sort_values(knob)
            x = s[knob].to_numpy()
            a = ax
            if m == "psnr":  # dB on its own axis
                twin = twin or ax.twinx()
                a = twin
            a.errorbar(x, s["mean"], yerr=s["std"].fillna(0), marker="o", capsize=2,
                       ls="--" if m == "psnr" else "-", label=f"{m} · {scene} · {variant}")
    if metrics[0] in ("rmse",):
        ax.set_yscale("log")
    ax.set_xlabel(knob)
    if pd.api.types.is_numeric_dtype(d[knob]) and (d[knob] > 0).all() and d[knob].max() / max(d[knob].min(), 1e-30) > 20:
        ax.set_xscale("log")
    ax.grid(alpha=0.3)
    lines, labels = ax.get_legend_handles_labels()
    if twin is not None:
        twin.set_ylabel("psnr (dB)")
        l2, lab2 = twin.get_legend_handles_labels()
        lines, labels = lines + l2, labels + lab2
    if len(labels) <= 16:  # a legend for big sweeps would hide the plot
        ax.legend(lines, labels, fontsize=6, loc="best")


written = []
for knob in knobs:
    fig, axes = plt.subplots(1, len(FAMILIES), figsize=(6 * len(FAMILIES), 4.2))
    for ax, (title, metrics) in zip(np.atleast_1d(axes), FAMILIES):
        panel(ax, df, knob, metrics)
        ax.set_title(f"{title} vs {knob}")
    fig.tight_layout()
    path = out / f"knob_vs_metric__{knob.replace('.', '_')}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
print("wrote", *written, sep="\n  ")
