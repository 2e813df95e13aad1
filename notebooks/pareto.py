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
# # Error against time: the Pareto front per scene
#
# One point per scene × variant × swept knob value × spp (or time budget): its cost, the measured
# device time of the image's frames (`total_ms`; older records: spp × median ms/frame), against each
# metric family (err%, art5, rmse, relmse, psnr, flip; an all-NaN family, e.g. flip with `flip=false`,
# is skipped), the seed mean.  The non-dominated points (no other point is both cheaper and better)
# are each scene's Pareto front: ringed and joined.  The points and the front come from
# `ladder.tables.pareto_points`, the same function that writes the front into a step's `tables.md`.
#
# Writes one PNG per scene (`pareto__<scene_used>.png`) and prints each front's members.  Headless:
# `LADDER_RESULTS=results/step_09 LADDER_PLOTS=plots .venv/bin/python notebooks/pareto.py`.

# %% tags=["parameters"]
import os

RESULTS = os.environ.get("LADDER_RESULTS", "results")  # a job folder, a sweep, a step folder or all of results/
OUT = os.environ.get("LADDER_PLOTS", "")  # '' -> <RESULTS>/plots

# %%
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ladder import tables
from ladder.notebook import load_finished

root = Path(RESULTS)
df, out = load_finished(root, OUT)  # every finished run below RESULTS (duplicate config hashes dropped)
FAMILIES = [m for m in ("err_pct", "art5", "rmse", "relmse", "psnr", "flip")
            if m in df and np.isfinite(df[m].astype(float)).any()]
knobs = tables.knob_columns(df)
print(f"{len(df)} runs; scenes {sorted(df['scene_label'].unique())}; swept knobs {knobs or 'none'}; "
      f"metric families {FAMILIES}")


# %%
def series_label(r) -> str:
    """The variant and its swept knob values: one colour per series."""
    kv = [f"{n}={tables._knob_value(r[k])}" for n, k in zip(tables.knob_names(knobs), knobs)
          if k in r and not tables._missing(r[k])]
    return r["variant"] + (f" ({', '.join(kv)})" if kv else "")


def point_label(r) -> str:
    return f"x{int(r['spp'])}" + (f" @{r['budget_ms']:g}ms" if r["budget_ms"] else "")


points = {m: tables.pareto_points(df, m) for m in FAMILIES}
written = []
for scene in dict.fromkeys(df["scene_label"]):
    ncol = min(3, len(FAMILIES))
    nrow = -(-len(FAMILIES) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.8 * nrow), squeeze=False)
    for ax in list(axes.flat)[len(FAMILIES):]:
        ax.axis("off")
    for ax, m in zip(axes.flat, FAMILIES):
        p = points[m][points[m]["scene_label"] == scene].copy()
        p["series"] = [series_label(r) for r in p.to_dict("records")]
        for s, g in p.groupby("series", sort=False):
            g = g.sort_values("cost_ms")
            ax.plot(g["cost_ms"], g["value"], "o-", ms=4, lw=0.8, label=s)
            for r in g.to_dict("records"):
                ax.annotate(point_label(r), (r["cost_ms"], r["value"]), fontsize=6, xytext=(3, 3),
                            textcoords="offset points")
        f = p[p["on_front"]].sort_values("cost_ms")
        ax.plot(f["cost_ms"], f["value"], "k--", lw=1.0, zorder=0, label="Pareto front")
        ax.scatter(f["cost_ms"], f["value"], s=90, facecolors="none", edgecolors="k", lw=1.0)
        members = "; ".join(f"{series_label(r)} {point_label(r)} ({r['cost_ms']:.1f} ms, "
                            f"{tables.fmt(r['value'], m)})" for r in f.to_dict("records"))
        print(f"front · {scene} · {m}: {members}")
        ax.set_xscale("log")
        if m != "psnr":
            ax.set_yscale("log")
        ax.set_xlabel("ms per image (measured frames)")
        ax.set_ylabel(tables.LABELS.get(m, m) + (" (higher is better)" if m in tables.HIGHER_IS_BETTER else ""))
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6)
    fig.suptitle(scene, fontsize=10)
    fig.tight_layout()
    used = str(df.loc[df["scene_label"] == scene, "scene_used"].iloc[0]) if "scene_used" in df else scene
    slug = re.sub(r"[^A-Za-z0-9_]+", "_", used).strip("_")
    path = out / f"pareto__{slug}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    print("wrote", path)
