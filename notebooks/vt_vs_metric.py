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
# # vt vs metric (step 13, SPONZA_VT)
#
# Per scene × spp: the visibility cache's band half-width `viscache.vt` (log x axis) against every
# metric family (err%, art5, rmse, relmse, psnr, flip; a family that is all NaN, e.g. flip with
# `flip=false`, is skipped) and against rays traced (`rays_traced_pct`, `vc_traced_pct`): the seed
# mean with a ±1 standard-error band, the cache-off baseline (the variants that have no value of
# the knob) as a dashed horizontal line, and each metric's optimum marked (psnr: max; others: min).
# Then the equal-time view: err% and rmse against ms/frame for every variant and vt value.
#
# Printed per scene × spp: the optimum vt of each metric, Spearman's ρ between the art5 and relmse
# means over vt, and whether the art5 and rmse optima fall at opposite ends of the swept range (the
# "anti-correlated optima" claim) — computed from the data, never assumed.
#
# Any swept knob works (`LADDER_KNOB`).  Run headless as a script (paths relative to the working directory):
# `LADDER_RESULTS=results/step_13 LADDER_PLOTS=plots .venv/bin/python notebooks/vt_vs_metric.py`
# (`jupytext --to notebook --execute` works too where nbconvert is installed; it runs in `notebooks/`).

# %% tags=["parameters"]
import os

RESULTS = os.environ.get("LADDER_RESULTS", "results/step_13")  # a sweep dir, a step folder or all of results/
OUT = os.environ.get("LADDER_PLOTS", "")  # '' -> <RESULTS>/plots
KNOB = os.environ.get("LADDER_KNOB", "viscache.vt")  # the swept knob (a dotted column of metrics.parquet)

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
assert KNOB in df, f"no column {KNOB!r} in the runs under {root} (set LADDER_KNOB)"
assert df[KNOB].notna().any(), f"{KNOB} has no value in any run under {root}: nothing was swept"
df = df.assign(**{KNOB: pd.to_numeric(df[KNOB], errors="coerce")})
SHORT = KNOB.rsplit(".", 1)[-1]  # 'vt' for the labels
print(f"{len(df)} runs from {df['job_dir'].nunique()} job(s); knob {KNOB}: "
      f"{sorted(df[KNOB].dropna().unique().tolist())}")

# %%
METRICS = ["err_pct", "art5", "rmse", "relmse", "psnr", "flip"]
RAYS = ["rays_traced_pct", "vc_traced_pct"]
MAXIMISE = {"psnr"}  # every other metric (and rays traced): lower is better
LABEL = {"err_pct": "err%", "art5": "art5 (%)", "rmse": "rmse", "relmse": "relmse", "psnr": "psnr (dB)",
         "flip": "flip", "rays_traced_pct": "rays traced (%)", "vc_traced_pct": "cache-visibility traced (%)"}


def stats(d, by, col):
    """Seed mean, standard error (std / √n; 0 for one seed) and count of ``col`` per ``by`` value."""
    s = d.groupby(by)[col].agg(["mean", "std", "count"]).reset_index().sort_values(by)
    s["se"] = (s["std"] / np.sqrt(s["count"])).fillna(0.0)
    return s


def optimum(s, col):
    """The knob values at the best mean (several on an exact tie), and that mean."""
    m = s["mean"].to_numpy()
    if not np.isfinite(m).any():
        return [], np.nan
    best = np.nanmax(m) if col in MAXIMISE else np.nanmin(m)
    return [float(v) for v in s.loc[np.isclose(m, best, rtol=1e-12, atol=0.0), KNOB]], float(best)


def spearman(a, b):
    """Spearman's ρ (Pearson over average ranks); NaN under 2 points or for a constant series."""
    a, b = pd.Series(a, dtype=float), pd.Series(b, dtype=float)
    ok = a.notna() & b.notna()
    ra, rb = a[ok].rank().to_numpy(), b[ok].rank().to_numpy()
    if len(ra) < 2 or ra.std() == 0 or rb.std() == 0:
        return np.nan
    return float(np.corrcoef(ra, rb)[0, 1])


def end_to_end(d, col, lo, hi):
    """Mean and standard error over seeds of col(knob=hi) - col(knob=lo), paired by seed."""
    w = d.pivot_table(index="seed", columns=KNOB, values=col, aggfunc="mean")
    if lo not in w or hi not in w:
        return np.nan, np.nan
    diff = (w[hi] - w[lo]).dropna()
    se = diff.std() / np.sqrt(len(diff)) if len(diff) > 1 else np.nan
    return (float(diff.mean()) if len(diff) else np.nan), float(se)


def set_knob_axis(ax, values):
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) and (v > 0).all():
        ax.set_xscale("log")
    elif len(v) and (v >= 0).all():  # a 0 in the sweep: log beyond the smallest positive value
        pos = v[v > 0]
        ax.set_xscale("symlog", linthresh=float(pos.min()) if len(pos) else 1.0)
    ax.set_xlabel(KNOB)


def save(fig, d, scene, name):
    """Write ``fig`` as ``<name with {scene}>.png`` (the short scene name when the rows have it) and close it."""
    scene_key = str(d["scene"].iloc[0]) if "scene" in d else scene
    path = out / (name.format(scene=scene_key) + ".png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)


def fmt(v):
    return f"{v:g}"


# %%
# the variants with a value of the knob are the swept ones; those without (NaN) are the baselines
written, summary = [], []
for (scene, spp), d in df.groupby(["scene_label", "spp"], sort=True):
    swept = [v for v, g in d.groupby("variant", sort=False) if g[KNOB].notna().any()]
    base = [v for v, g in d.groupby("variant", sort=False) if g[KNOB].isna().all()]
    cols = [c for c in METRICS + RAYS if c in d and d[c].notna().any()]
    if not swept or not cols:
        continue
    knob_values = d[KNOB].dropna().unique()
    lo, hi = float(np.min(knob_values)), float(np.max(knob_values))
    ncol = min(4, len(cols))
    nrow = int(np.ceil(len(cols) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    for ax, col in zip(axes.flat, cols):
        for v in swept:
            s = stats(d[(d["variant"] == v) & d[KNOB].notna()], KNOB, col)
            x, m, se = s[KNOB].to_numpy(), s["mean"].to_numpy(), s["se"].to_numpy()
            (line,) = ax.plot(x, m, "o-", ms=4, label=v)
            ax.fill_between(x, m - se, m + se, color=line.get_color(), alpha=0.2, lw=0)
            xs, best = optimum(s, col)
            if xs:
                ax.plot(xs, [best] * len(xs), "*", ms=13, color=line.get_color(), mec="k", mew=0.6,
                        label=f"{'max' if col in MAXIMISE else 'min'} @ {SHORT}={'/'.join(map(fmt, xs))}")
        for b in base:
            g = d[d["variant"] == b][col].dropna()
            if len(g):
                se = g.std() / np.sqrt(len(g)) if len(g) > 1 else 0.0
                ax.axhline(g.mean(), color="k", ls="--", lw=1, label=f"{b} (baseline)")
                ax.axhspan(g.mean() - se, g.mean() + se, color="k", alpha=0.07, lw=0)
        set_knob_axis(ax, knob_values)
        ax.set_ylabel(LABEL.get(col, col))
        ax.set_title(LABEL.get(col, col), fontsize=9)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6, loc="best")
    for ax in list(axes.flat)[len(cols):]:
        ax.axis("off")
    fig.suptitle(f"{scene} · x{spp}: {KNOB} vs metric (mean ± 1 SE over seeds)", fontsize=10)
    fig.tight_layout()
    save(fig, d, scene, "vt_vs_metric__{scene}__x" + str(spp))

    # the numbers behind the stars, per swept variant
    for v in swept:
        dv = d[(d["variant"] == v) & d[KNOB].notna()]
        opt = {}
        for col in [c for c in METRICS if c in cols]:
            opt[col] = optimum(stats(dv, KNOB, col), col)
        parts = [f"{c} {'/'.join(map(fmt, xs)) if xs else '—'} ({best:.4g})" for c, (xs, best) in opt.items()]
        print(f"optimum {KNOB} · {scene} · x{spp} · {v}: " + ", ".join(parts))
        means = dv.groupby(KNOB)[["art5", "relmse"]].mean().sort_index()
        rho = spearman(means["art5"], means["relmse"])
        print(f"  Spearman ρ(art5, relmse) over {len(means)} {SHORT} values: "
              + ("undefined (fewer than 2 values or a constant series)" if np.isnan(rho) else f"{rho:+.2f}"))
        a_xs, r_xs = opt.get("art5", ([], np.nan))[0], opt.get("rmse", ([], np.nan))[0]
        if len(knob_values) < 2:
            verdict, opposite = f"only one {SHORT} value was swept, so there are no ends to compare", False
        elif not a_xs or not r_xs:
            verdict, opposite = "art5 or rmse has no finite value, so the optima cannot be compared", False
        elif len(a_xs) > 1 or len(r_xs) > 1:
            verdict = (f"the art5 optimum ({SHORT}={'/'.join(map(fmt, a_xs))}) or the rmse optimum "
                       f"({SHORT}={'/'.join(map(fmt, r_xs))}) is a tie, so they do not fall unambiguously at "
                       f"opposite ends of [{fmt(lo)}, {fmt(hi)}]")
            opposite = False
        else:
            a, r = a_xs[0], r_xs[0]
            opposite = {a, r} == {lo, hi}
            where = lambda x: "low end" if x == lo else "high end" if x == hi else "interior"
            verdict = (f"the art5 optimum ({SHORT}={fmt(a)}, {where(a)}) and the rmse optimum ({SHORT}={fmt(r)}, "
                       f"{where(r)}) {'DO' if opposite else 'do NOT'} fall at opposite ends of the swept range "
                       f"[{fmt(lo)}, {fmt(hi)}]")
        print(f"  anti-correlated optima: {verdict} — the claim {'holds' if opposite else 'does not hold'} "
              f"for {scene} x{spp} ({v}).")
        if len(knob_values) >= 2:  # are the ends told apart by these seeds? (paired: same seed, both ends)
            notes = []
            for col in ("art5", "rmse"):
                dm, dse = end_to_end(dv, col, lo, hi)
                res = ("one seed: not resolvable" if not np.isfinite(dse) else
                       "beyond 2 SE" if abs(dm) > 2 * dse else "within 2 SE: not resolved by these seeds")
                notes.append(f"{col} {dm:+.4g} ± {dse:.2g} ({res})")
            print(f"  {SHORT}={fmt(hi)} minus {SHORT}={fmt(lo)}, paired over seeds: " + "; ".join(notes))
        summary.append(dict(scene=scene, spp=spp, variant=v, rho_art5_relmse=rho, opposite_ends=opposite,
                            **{f"opt_{c}": "/".join(map(fmt, xs)) for c, (xs, _) in opt.items()}))

# %%
# equal time: err% and rmse against ms/frame, every variant and knob value, one row per spp
ET = [c for c in ("err_pct", "rmse") if c in df and df[c].notna().any()]
MARK = "osD^vP"
for scene, d in df.groupby("scene_label", sort=True):
    spps = sorted(d["spp"].unique())
    fig, axes = plt.subplots(len(spps), len(ET), figsize=(5.2 * len(ET), 3.6 * len(spps)), squeeze=False)
    variants = list(dict.fromkeys(d["variant"]))
    colors = {v: f"C{i}" for i, v in enumerate(variants)}
    for row, spp in zip(axes, spps):
        dd = d[d["spp"] == spp]
        for ax, col in zip(row, ET):
            for i, v in enumerate(variants):
                g = dd[dd["variant"] == v].assign(_k=lambda t: t[KNOB].fillna(-np.inf))
                if g.empty:
                    continue
                s = (g.groupby("_k").agg(ms=("ms_per_frame", "mean"), ms_sd=("ms_per_frame", "std"),
                                         e=(col, "mean"), e_sd=(col, "std"), n=(col, "count"))
                      .reset_index().sort_values("_k"))
                n = np.sqrt(s["n"].clip(lower=1))
                ax.errorbar(s["ms"], s["e"], xerr=(s["ms_sd"] / n).fillna(0), yerr=(s["e_sd"] / n).fillna(0),
                            fmt=MARK[i % len(MARK)], color=colors[v], ms=5, capsize=2, label=v,
                            ls="-" if len(s) > 1 else "none", lw=0.6)
                for _, r in s.iterrows():
                    tag = "off" if not np.isfinite(r["_k"]) else f"{SHORT}={fmt(r['_k'])}"
                    ax.annotate(tag, (r["ms"], r["e"]), fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.set_xlabel("ms per frame")
            ax.set_ylabel(LABEL.get(col, col))
            ax.set_title(f"x{spp}: {LABEL.get(col, col)} vs ms/frame", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
    fig.suptitle(f"{scene}: equal time (mean ± 1 SE over seeds; labels: {KNOB})", fontsize=10)
    fig.tight_layout()
    save(fig, d, scene, "vt_equal_time__{scene}")

# %%
if summary:
    print(pd.DataFrame(summary).to_string(index=False))
print("wrote", *written, sep="\n  ")
