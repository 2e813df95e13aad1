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
# # Error vs time (Pareto)
#
# Per scene: each variant's error against its cost, cost = spp × median ms/frame (the time to make
# the xN image), one point per measured spp, and the Pareto front over all variants (the cheapest
# way to reach each error level).  Reads the `metrics.parquet` files under the results folder;
# writes `error_vs_time.png`.

# %% tags=["parameters"]
import os

RESULTS = os.environ.get("LADDER_RESULTS", "results")
OUT = os.environ.get("LADDER_PLOTS", "")  # '' -> <RESULTS>/plots
METRIC = os.environ.get("LADDER_METRIC", "err_pct")

# %%
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ladder.aggregate import collect

root = Path(RESULTS)
df = collect(root)  # every metrics.parquet below, one row per run (duplicate config hashes dropped)
assert not df.empty, f"no metrics.parquet under {root}"
if "status" in df:
    df = df[df["status"] == "ok"]
out = Path(OUT) if OUT else root / "plots"
out.mkdir(parents=True, exist_ok=True)

# %%
# mean over seeds per scene × variant × spp (× any varying knob, folded into the variant's name)
knobs = [c for c in df.columns if "." in c and df[c].astype(str).nunique() > 1]
df = df.assign(series=df["variant"] + df[knobs].astype(str).agg(lambda r: "".join(f" {k}={v}" for k, v in r.items()), axis=1)
               if knobs else df["variant"])
g = (df.groupby(["scene_label", "series", "spp"])
       .agg(ms=("ms_per_frame", "mean"), err=(METRIC, "mean"), err_std=(METRIC, "std")).reset_index())
g["cost_ms"] = g["spp"] * g["ms"]


def pareto(points):
    """Non-dominated points (lower cost and lower error), sorted by cost."""
    pts = sorted(points)
    front, best = [], np.inf
    for c, e in pts:
        if e < best:
            front.append((c, e))
            best = e
    return front


scenes = list(dict.fromkeys(g["scene_label"]))
ncol = min(3, len(scenes))
nrow = int(np.ceil(len(scenes) / ncol))
fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.8 * nrow), squeeze=False)
for ax, scene in zip(axes.flat, scenes):
    d = g[g["scene_label"] == scene]
    for series, s in d.groupby("series", sort=False):
        s = s.sort_values("cost_ms")
        ax.errorbar(s["cost_ms"], s["err"], yerr=s["err_std"].fillna(0), marker="o", capsize=2, label=series)
        for _, r in s.iterrows():
            ax.annotate(f"x{int(r['spp'])}", (r["cost_ms"], r["err"]), fontsize=6, xytext=(3, 3),
                        textcoords="offset points")
    front = pareto(list(zip(d["cost_ms"], d["err"])))
    if len(front) > 1:
        ax.plot(*zip(*front), "k--", lw=0.8, label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("ms per image (spp × ms/frame)")
    ax.set_ylabel(METRIC)
    ax.set_title(scene, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6)
for ax in list(axes.flat)[len(scenes):]:
    ax.axis("off")
fig.tight_layout()
path = out / "error_vs_time.png"
fig.savefig(path, dpi=110)
plt.close(fig)
print("wrote", path)
