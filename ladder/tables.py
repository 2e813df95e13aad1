"""Tables in the lab notebook's format: pure functions of a metrics DataFrame -> Markdown strings.

Input rows are runs (one per scene × variant × spp × seed × knob values) with at least the columns
``scene_label``, ``variant``, ``spp``, ``seed`` and the metric columns.  Cells show the mean over
seeds.  A Δ cell compares a variant with the baseline at the same scene, spp and knob values and
carries a verdict from the seed spread (DESIGN.md §8):

    Δ = mean(variant) − mean(baseline),  SE = sqrt(s²_v / n_v + s²_b / n_b)   (sample variances)
    win if Δ < −2·SE, trail if Δ > +2·SE, else parity   (signs flipped for higher-is-better psnr)

and each Δ table ends with the seed's summary line, e.g.
``Net at x4: 6 wins / 0 parities / 1 trail. Cumulative −4.81pp ahead of RTXDI on aggregate.``
Negative numbers use the Unicode minus (U+2212), as in the notebook.
"""
from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np
import pandas as pd

MINUS = "\u2212"

LABELS = {
    "err_pct": "err%", "art5": "art5", "rmse": "rmse", "relmse": "relmse", "psnr": "psnr", "flip": "flip",
    "bias_pct": "bias%", "ms_per_frame": "ms", "rays_traced_pct": "rays%", "shadow_rays_per_px": "shadow rays/px",
    "rays_per_px": "rays/px", "mrays_per_s": "Mrays/s",
    "vc_traced_pct": "vc traced%", "vc_collision_pct": "vc coll%", "vc_live_keys_mean": "live keys",
    "vc_obs_per_key": "obs/key/frame", "vc_halvings": "halvings", "vc_flips": "flips", "vc_margin": "margin m",
    "pool_collisions": "pool coll", "pool_mb": "pool MiB", "state_mb": "state MiB", "cv_mb": "cv MiB", "cv_drop_pct": "cv drop%",
    "rpt_shift_fail_pct": "shift fail%", "rpt_rc_pct": "rc%", "rpt_shifts": "shifts",
    "energy_pct": "energy%", "trunc_err_pct": "err% vs ref(B)", "trunc_relmse": "relmse vs ref(B)",
    "trunc_bias_pct": "bias% vs ref(B)",
}
DECIMALS = {
    "err_pct": 2, "art5": 2, "rmse": 4, "relmse": 4, "psnr": 2, "flip": 4, "bias_pct": 2, "ms_per_frame": 2,
    "rays_traced_pct": 2, "shadow_rays_per_px": 3, "rays_per_px": 3, "mrays_per_s": 2,
    "vc_traced_pct": 2, "vc_collision_pct": 2, "vc_live_keys_mean": 0, "vc_obs_per_key": 2, "vc_halvings": 0,
    "vc_flips": 0, "vc_margin": 4, "ms_iqr": 2, "compile_s": 1, "total_ms": 1, "budget_ms": 0, "pool_collisions": 0,
    "pool_mb": 2, "state_mb": 2, "cv_mb": 2, "cv_drop_pct": 2, "rpt_shift_fail_pct": 2, "rpt_rc_pct": 2, "rpt_shifts": 0, "energy_pct": 2, "trunc_err_pct": 2, "trunc_relmse": 4,
    "trunc_bias_pct": 2,
}
PERCENT_METRICS = ("err_pct", "art5", "rays_traced_pct", "vc_traced_pct")  # Δ in percentage points
CACHE_TABLE_COLUMNS = ("vc_traced_pct", "rays_traced_pct", "vc_collision_pct", "vc_live_keys_mean", "vc_obs_per_key",
                       "vc_halvings", "vc_flips")
OPTIMUM_METRICS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip")
class _Metrics(tuple):
    """A tuple of metric names that also holds pt's per-vertex ``<name>_b<k>`` columns of its names."""

    def __contains__(self, m) -> bool:
        return tuple.__contains__(self, m) or (isinstance(m, str) and "_b" in m
                                               and tuple.__contains__(self, m.rsplit("_b", 1)[0]))


HIGHER_IS_BETTER = _Metrics(("psnr", "mrays_per_s", "pool_hit_pct"))  # pool_hit_pct_b{k}: cells found
METRICS_TABLE_COLUMNS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip", "ms_per_frame",
                         "rays_traced_pct", "rays_per_px")
NON_KNOB_DOTTED = ()  # every dotted column is a knob (``viscache.vt``, ``pool.k_pool``, ...)
# declared knobs whose key has no dot: a sweep over them splits rows too (tests check this against the registry)
UNDOTTED_KNOBS = ("sampler", "camera_orbit")


# ---------------------------------------------------------------------------------------------------
# Number formatting


def _signless(x: float, dec: int) -> str:
    return f"{abs(x):.{dec}f}"


def fmt(x, metric: str) -> str:
    """A mean value: fixed decimals per metric, Unicode minus."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float) and math.isinf(x):
        return "∞" if x > 0 else f"{MINUS}∞"
    dec = DECIMALS.get(metric, 3)
    s = _signless(float(x), dec)
    return (MINUS + s) if float(x) < 0 and float(s) != 0 else s


def fmt_delta(d: float, metric: str) -> str:
    """A signed difference: ``+0.95``, ``−0.03``; ``0.00`` when it rounds to zero."""
    if d is None or math.isnan(d):
        return "—"
    dec = DECIMALS.get(metric, 3)
    s = _signless(d, dec)
    if float(s) == 0:
        return s
    return ("+" if d > 0 else MINUS) + s


def fmt_pct_change(p: float) -> str:
    if p is None or math.isnan(p):
        return "—"
    s = f"{abs(p):.1f}"
    if float(s) == 0:
        return s + "%"
    return ("+" if p > 0 else MINUS) + s + "%"


def fmt_ratio(r: float) -> str:
    if r is None or math.isnan(r) or math.isinf(r):
        return "—"
    return f"{r:.2f}×"


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    """A Markdown pipe table like the notebook's (``|---|`` separators)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------
# Verdicts


def verdict_of(delta: float, se: float, higher_is_better: bool = False) -> str:
    """``win`` / ``parity`` / ``trail`` for a difference of means and its standard error.

    ``se`` is NaN when either side has a single seed: the verdict is then ``n/a``.
    """
    if delta is None or math.isnan(delta):
        return "n/a"
    if se is None or math.isnan(se):
        return "n/a"
    d = -delta if higher_is_better else delta
    if d < -2.0 * se:
        return "win"
    if d > 2.0 * se:
        return "trail"
    return "parity"


def compare(a: Sequence[float], b: Sequence[float], higher_is_better: bool = False):
    """``(Δ, SE, verdict)`` of the mean of ``a`` (a variant's seeds) against ``b`` (the baseline's)."""
    a = np.asarray([x for x in a if np.isfinite(x)], float)
    b = np.asarray([x for x in b if np.isfinite(x)], float)
    if len(a) == 0 or len(b) == 0:
        return math.nan, math.nan, "n/a"
    delta = float(a.mean() - b.mean())
    if len(a) < 2 or len(b) < 2:
        se = math.nan
    else:
        se = float(math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b)))
    return delta, se, verdict_of(delta, se, higher_is_better)


def _plural(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def summary_line(spp: int, verdicts: Sequence[str], cumulative: float, baseline: str, metric: str,
                 at: str | None = None) -> str:
    """The seed's line: ``Net at x4: 6 wins / 0 parities / 1 trail. Cumulative −4.81pp ahead of RTXDI on aggregate.``

    ``cumulative`` is the sum of Δ over the table's rows (variant − baseline); "ahead" when the
    variant is better in aggregate (lower, or higher for psnr), "behind" when worse.  ``at`` replaces
    ``x{spp}`` (the budget tables say ``Net at 100 ms:``).
    """
    w, p, t = (sum(v == k for v in verdicts) for k in ("win", "parity", "trail"))
    unit = "pp" if metric in PERCENT_METRICS else ""
    dec = DECIMALS.get(metric, 3)
    mag = _signless(cumulative, dec)
    if float(mag) == 0:
        cum = f"{mag}{unit} level with {baseline}"
    else:
        sign = "+" if cumulative > 0 else MINUS
        better = (cumulative > 0) if metric in HIGHER_IS_BETTER else (cumulative < 0)
        cum = f"{sign}{mag}{unit} {'ahead of' if better else 'behind'} {baseline}"
    na = sum(v == "n/a" for v in verdicts)
    tail = f" ({na} without a verdict: one seed)" if na else ""
    return (f"Net at {at or f'x{spp}'}: {_plural(w, 'win', 'wins')} / {_plural(p, 'parity', 'parities')} / "
            f"{_plural(t, 'trail', 'trails')}. Cumulative {cum} on aggregate.{tail}")


# ---------------------------------------------------------------------------------------------------
# Grouping helpers


def knob_columns(df: pd.DataFrame) -> list[str]:
    """Knob columns (dotted names) that split table rows: those that vary *within* a variant (a sweep
    axis).  A knob that is constant per variant but differs between variants (a variant's own
    ``params``) defines the variant, not a row."""
    cols = [c for c in df.columns if ("." in c and c not in NON_KNOB_DOTTED) or c in UNDOTTED_KNOBS]
    if "variant" not in df.columns:
        return [c for c in cols if df[c].astype(str).nunique(dropna=False) > 1]
    # dropna=False: a knob inert in some rows of a variant (NaN, e.g. camera_orbit 0) and set in others splits them
    return [c for c in cols if df[c].astype(str).groupby(df["variant"]).nunique(dropna=False).max() > 1]


def _ordered(values) -> list:
    seen, out = set(), []
    for v in values:
        if v not in seen:
            seen.add(v)
            out.append(v)
    return out


def _knob_value(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def knob_names(knobs: list[str]) -> list[str]:
    """Display names: the last component of each dotted key, the full key where two would collide."""
    last = [k.split(".")[-1] for k in knobs]
    return [n if last.count(n) == 1 else k for n, k in zip(last, knobs)]


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _cells(df: pd.DataFrame, knobs: list[str]):
    """Row keys in order of appearance: (scene_label, knob values...) with a display label.

    A run records no value for a knob its integrator does not consume (e.g. ``pool.k_pre`` without the
    pre-pass); such a run belongs to every cell of that axis (``_select``), so keys with missing values
    become cells of their own only where no run of that scene sets the knob."""
    keys = ["scene_label"] + knobs
    names = knob_names(knobs)
    out = []
    allk = _ordered(tuple(r) for r in df[keys].itertuples(index=False, name=None))
    complete = {k[0] for k in allk if not any(_missing(x) for x in k[1:])}
    for key in allk:
        if key[0] in complete and any(_missing(x) for x in key[1:]):
            continue
        label = key[0]
        if knobs:
            label += " · " + ", ".join(f"{n}={_knob_value(v)}" for n, v in zip(names, key[1:]))
        out.append((key, label))
    return keys, out


def _select(df: pd.DataFrame, keys: list[str], key: tuple) -> pd.DataFrame:
    """Rows of one cell; a knob a run does not consume (no value recorded) matches every value."""
    m = np.ones(len(df), bool)
    for i, (k, v) in enumerate(zip(keys, key)):
        eq = (df[k] == v).to_numpy()
        m &= (eq | df[k].isna().to_numpy()) if i > 0 else eq
    return df[m]


def _mean(sub: pd.DataFrame, metric: str) -> float:
    if metric not in sub or len(sub) == 0:
        return math.nan
    v = sub[metric].astype(float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan


# ---------------------------------------------------------------------------------------------------
# Tables


def metrics_table(df: pd.DataFrame, metrics: Sequence[str] = METRICS_TABLE_COLUMNS) -> str:
    """Per scene × variant × spp: the mean over seeds of every metric (step 00's table)."""
    knobs = knob_columns(df)
    keys, cells = _cells(df, knobs)
    variants = _ordered(df["variant"])
    spps = sorted(df["spp"].unique())
    rows = []
    for key, label in cells:
        sub = _select(df, keys, key)
        for v in variants:
            for s in spps:
                r = sub[(sub["variant"] == v) & (sub["spp"] == s)]
                if len(r) == 0:
                    continue
                rows.append([label, v, f"x{int(s)}", *(fmt(_mean(r, m), m) for m in metrics)])
    return md_table(["Scene", "Variant", "spp", *(LABELS.get(m, m) for m in metrics)], rows)


def _compare_setup(df: pd.DataFrame, spp: int, baseline: str, col: str = "spp"):
    """Rows at one spp (or one value of ``col``: ``budget_ms``) and the variant order (baseline first)
    shared by the comparison tables."""
    d = df[df[col] == spp]
    keys, cells = _cells(d, knob_columns(df))
    variants = _ordered(d["variant"])
    if baseline in variants:
        variants = [baseline] + [v for v in variants if v != baseline]
    return d, keys, cells, variants, [v for v in variants if v != baseline]


def delta_table(df: pd.DataFrame, metric: str, spp: int, baseline: str) -> str:
    """``| Scene | baseline | v1 | … | Δ vs baseline |`` with ``−0.03 win`` cells and summary line(s).

    One Δ column per non-baseline variant; with a single challenger the header is ``Δ vs <baseline>``
    and the summary line is the notebook's exactly; with several, each line is prefixed by the
    variant's name.
    """
    return _delta_table(df, metric, spp, baseline, "spp", f"x{int(spp)}",
                        lambda r: fmt(_mean(r, metric), metric))


def _delta_table(df, metric: str, value, baseline: str, col: str, at: str, cell) -> str:
    """The Δ table of ``delta_table`` / ``budget_table`` at ``col == value``; ``cell(rows)`` formats a variant's
    cell, ``at`` names the slice in the summary lines (``x4``, ``100 ms``)."""
    d, keys, cells, variants, challengers = _compare_setup(df, value, baseline, col=col)
    hib = metric in HIGHER_IS_BETTER
    header = ["Scene", *variants]
    header += [f"Δ vs {baseline}" if len(challengers) == 1 else f"Δ {c} vs {baseline}" for c in challengers]
    rows, verdicts, cum = [], {c: [] for c in challengers}, {c: 0.0 for c in challengers}
    for key, label in cells:
        sub = _select(d, keys, key)
        row = [label] + [cell(sub[sub["variant"] == v]) for v in variants]
        base = sub[sub["variant"] == baseline][metric].astype(float).tolist()
        for c in challengers:
            delta, _se, ver = compare(sub[sub["variant"] == c][metric].astype(float).tolist(), base, hib)
            row.append(f"{fmt_delta(delta, metric)} {ver}" if not math.isnan(delta) else "—")
            if not math.isnan(delta):
                verdicts[c].append(ver)
                cum[c] += delta
        rows.append(row)
    out = [md_table(header, rows)]
    for c in challengers:
        line = summary_line(0, verdicts[c], cum[c], baseline, metric, at=at)
        out.append(line if len(challengers) == 1 else f"{c}: {line}")
    return "\n".join(out)


def ratio_table(df: pd.DataFrame, metric: str, spp: int, baseline: str) -> str:
    """``| Scene_x4 | baseline | v | v / baseline |`` with ``0.93×`` cells (``(parity)`` by seed spread)."""
    d, keys, cells, variants, challengers = _compare_setup(df, spp, baseline)
    header = [f"Scene_x{int(spp)}", *variants, *(f"{c} / {baseline}" for c in challengers)]
    rows = []
    for key, label in cells:
        sub = _select(d, keys, key)
        means = {v: _mean(sub[sub["variant"] == v], metric) for v in variants}
        row = [label] + [fmt(means[v], metric) for v in variants]
        base = sub[sub["variant"] == baseline][metric].astype(float).tolist()
        for c in challengers:
            b = means[baseline]
            r = means[c] / b if b and not math.isnan(b) else math.nan
            _, _, ver = compare(sub[sub["variant"] == c][metric].astype(float).tolist(), base)
            row.append(fmt_ratio(r) + (" (parity)" if ver == "parity" else ""))
        rows.append(row)
    return md_table(header, rows)


def timing_table(df: pd.DataFrame, spp: int, baseline: str | None = None) -> str:
    """``| Scene | Variant | ms | IQR ms | compile s | rmse | Mrays/s | Δ ms | Δ rmse |`` at one spp.

    ms: the median device-synchronised time per measured frame (mean over seeds); IQR: the
    interquartile range of the frame times (mean over seeds); compile s: the first call (compile and
    one frame), never part of ms.  Δ% vs the baseline.  IQR and compile columns appear when recorded.
    """
    d = df[df["spp"] == spp]
    knobs = knob_columns(df)
    keys, cells = _cells(d, knobs)
    variants = _ordered(d["variant"])
    with_delta = baseline is not None and baseline in variants
    extra = [c for c in ("ms_iqr", "compile_s") if c in d.columns]
    header = (["Scene", "Variant", "ms"] + [{"ms_iqr": "IQR ms", "compile_s": "compile s"}[c] for c in extra]
              + ["rmse", "Mrays/s"] + (["Δ ms", "Δ rmse"] if with_delta else []))
    rows = []
    for key, label in cells:
        sub = _select(d, keys, key)
        b = sub[sub["variant"] == baseline] if with_delta else None
        for v in variants:
            r = sub[sub["variant"] == v]
            if len(r) == 0:
                continue
            ms, rm = _mean(r, "ms_per_frame"), _mean(r, "rmse")
            row = [label, v, fmt(ms, "ms_per_frame"), *(fmt(_mean(r, c), c) for c in extra), fmt(rm, "rmse"),
                   fmt(_mean(r, "mrays_per_s"), "mrays_per_s")]
            if with_delta:
                if v == baseline:
                    row += ["—", "—"]
                else:
                    bms, brm = _mean(b, "ms_per_frame"), _mean(b, "rmse")
                    row += [fmt_pct_change(100.0 * (ms / bms - 1.0) if bms else math.nan),
                            fmt_pct_change(100.0 * (rm / brm - 1.0) if brm else math.nan)]
            rows.append(row)
    return md_table(header, rows)


def interp_loglog(x: Sequence[float], y: Sequence[float], x0: float) -> float:
    """log-log linear interpolation of y(x) at x0; NaN outside [min x, max x] (no extrapolation)."""
    pts = sorted((float(a), float(b)) for a, b in zip(x, y) if a > 0 and b > 0 and np.isfinite(a) and np.isfinite(b))
    if not pts or x0 <= 0:
        return math.nan
    xs = np.log([p[0] for p in pts])
    ys = np.log([p[1] for p in pts])
    lx = math.log(x0)
    tol = 1e-9
    if lx < xs[0] - tol or lx > xs[-1] + tol:
        return math.nan
    if len(xs) == 1:
        return float(math.exp(ys[0]))
    return float(math.exp(np.interp(lx, xs, ys)))


def equal_time_table(df: pd.DataFrame, metric: str = "err_pct", baseline: str | None = None) -> str:
    """Each variant's ``metric`` at equal ms budgets, per scene.

    Total cost of an xN image = N · ms_per_frame (mean over seeds).  The budgets are the baseline's
    measured totals (the first variant's when the baseline is the reference); every variant's
    metric is interpolated log-log along its own measured spp list, '—' outside it.
    """
    knobs = knob_columns(df)
    keys, cells = _cells(df, knobs)
    variants = _ordered(df["variant"])
    ref = baseline if baseline in variants else variants[0]
    header = ["Scene", "budget ms", *(f"{v} {LABELS.get(metric, metric)}" for v in variants)]
    rows = []
    for key, label in cells:
        sub = _select(df, keys, key)
        curves = {}
        for v in variants:
            r = sub[sub["variant"] == v]
            g = r.groupby("spp")
            cost = [s * _mean(gr, "ms_per_frame") for s, gr in g]
            err = [_mean(gr, metric) for s, gr in g]
            curves[v] = (cost, err)
        for budget in sorted(curves[ref][0]):
            if not np.isfinite(budget):
                continue
            rows.append([label, fmt(budget, "ms_per_frame"),
                         *(fmt(interp_loglog(*curves[v], budget), metric) for v in variants)])
    return md_table(header, rows)


PER_BOUNCE_METRICS = ("rays_per_px", "rays_traced_pct", "err_pct", "psnr", "relmse")
PER_BOUNCE_EXTRA = ("energy_pct", "trunc_err_pct", "trunc_bias_pct")  # shown when a row has them (step 33)


def per_bounce_table(df: pd.DataFrame, spp: int) -> str:
    """``| Scene | Variant | b | rays/px | rays% | err% | psnr | relmse | rays/px at x_1 / x_2 / … |`` at one spp:
    the path tracer's rows by bounce count (``pt.bounces``), each error against reference(b) (a ``pt.only_bounce``
    row: against the converged image of that bounce), and the rays per pixel at each vertex (``rays_per_px_b{k}``,
    vertex x_{k+1}, up to the row's b).  Where the rows have them: energy% (the row's mean in % of reference(b)'s
    full image: a bounce's share) and err% / bias% vs ref(B) (``reference.truncation_b`` = B: the full image
    against the deeper reference, truncation included)."""
    if "pt.bounces" not in df.columns:
        return "No path-tracer rows (no `pt.bounces` column)."
    d = df[(df["spp"] == spp) & df["pt.bounces"].notna()]
    extra = tuple(m for m in PER_BOUNCE_EXTRA if m in d.columns and pd.to_numeric(d[m], errors="coerce").notna().any())
    if "energy_pct" in extra and not ("pt.only_bounce" in d.columns and (pd.to_numeric(d["pt.only_bounce"]) >= 0).any()):
        extra = tuple(m for m in extra if m != "energy_pct")  # ~100 on every full row: only with bounce rows
    metrics = PER_BOUNCE_METRICS + extra
    others = [k for k in knob_columns(df) if k != "pt.bounces"]
    names = knob_names(others)
    rows = []
    group = ["scene_label", "variant", *others, "pt.bounces"]
    for key, g in d.groupby(group, sort=False, dropna=False):
        scene, var, *kv, b = key
        b = int(b)
        label = var + (" · " + ", ".join(f"{n}={_knob_value(v)}" for n, v in zip(names, kv) if not _missing(v))
                       if any(not _missing(v) for v in kv) else "")
        per = [_mean(g, f"rays_per_px_b{k}") for k in range(b + 1)]
        rows.append([scene, label, str(b), *(fmt(_mean(g, m), m) for m in metrics),
                     " / ".join(fmt(x, "rays_per_px") for x in per)])
    so = {x: i for i, x in enumerate(_ordered(r[0] for r in rows))}
    vo = {x: i for i, x in enumerate(_ordered(r[1] for r in rows))}
    rows.sort(key=lambda r: (so[r[0]], vo[r[1]], int(r[2])))
    return md_table(["Scene", "Variant", "b", *(LABELS.get(m, m) for m in metrics),
                     "rays/px at x_1 / x_2 / …"], rows)


def budget_runs(df: pd.DataFrame) -> pd.DataFrame:
    """The rows of budget runs (``budget_ms`` recorded and > 0)."""
    if "budget_ms" not in df.columns:
        return df.iloc[0:0]
    b = pd.to_numeric(df["budget_ms"], errors="coerce")
    return df[b.notna() & (b > 0)]


def spp_runs(df: pd.DataFrame) -> pd.DataFrame:
    """The rows of fixed-spp runs (everything that is not a budget run)."""
    return df.drop(budget_runs(df).index)


def budget_table(df: pd.DataFrame, metric: str, budget: float, baseline: str) -> str:
    """Measured equal time: every variant rendered the frames that fill ``budget`` ms on this device.

    ``| Scene | baseline | v1 | … | Δ vs baseline |``; a cell is the mean over seeds and its frame count
    (``2.15 (x25)``); Δ cells carry the verdict from the seed spread, and each challenger gets the line
    ``Net at 100 ms: 3 wins / 1 parity / 0 trails. Cumulative …``.
    """
    def cell(r):
        if len(r) == 0:
            return "—"
        return f"{fmt(_mean(r, metric), metric)} ({'/'.join(f'x{f}' for f in sorted({int(x) for x in r['spp']}))})"

    return _delta_table(df, metric, budget, baseline, "budget_ms", f"{float(budget):g} ms", cell)


DRIFT = 1.25  # achieved / budget above this: the run's frames were slower than its calibration said


def budget_timing_table(df: pd.DataFrame) -> str:
    """``| Scene | Variant | budget ms | frames | calib ms | ms | IQR ms | achieved ms |`` for budget runs:
    the calibrated ms/frame that set the frame count, what the frames then measured (median, IQR) and
    the achieved total (mean over seeds; frames × calib ms ≤ budget unless one frame exceeds it) and its
    ratio to the budget; cells more than ``DRIFT`` over it are counted in a line under the table."""
    knobs = knob_columns(df)
    keys, cells = _cells(df, knobs)
    variants = _ordered(df["variant"])
    rows, over = [], 0
    for key, label in cells:
        sub = _select(df, keys, key)
        for b in sorted(pd.to_numeric(sub["budget_ms"]).unique()):
            for v in variants:
                r = sub[(sub["variant"] == v) & (sub["budget_ms"] == b)]
                if len(r) == 0:
                    continue
                frames = "/".join(f"x{f}" for f in sorted({int(x) for x in r["spp"]}))
                ach = _mean(r, "total_ms")
                over += bool(ach > DRIFT * b)
                rows.append([label, v, f"{b:g}", frames, fmt(_mean(r, "calib_ms"), "ms_per_frame"),
                             fmt(_mean(r, "ms_per_frame"), "ms_per_frame"), fmt(_mean(r, "ms_iqr"), "ms_iqr"),
                             fmt(ach, "total_ms"), fmt_ratio(ach / b)])
    out = md_table(["Scene", "Variant", "budget ms", "frames", "calib ms", "ms", "IQR ms", "achieved ms",
                    "achieved / budget"], rows)
    if over:
        out += (f"\n{_plural(over, 'cell', 'cells')} ran more than {100 * (DRIFT - 1):.0f} % over budget: the frames "
                "took longer than at calibration (a busier device, or a cache not yet at steady state); compare "
                "those cells by their achieved ms, or re-run on a quiet device.")
    return out


def pareto_points(df: pd.DataFrame, metric: str = "err_pct") -> pd.DataFrame:
    """One point per scene × variant × knob values × spp (or budget): its cost (ms per image: the
    measured total of its frames, else spp × median ms/frame; mean over seeds) and its ``metric``
    (mean over seeds), with ``on_front`` marking each scene's non-dominated points (lower is better in
    both; psnr is negated)."""
    from .budget import pareto_mask

    knobs = knob_columns(df)
    d = df.copy()
    if "total_ms" not in d.columns:
        d["total_ms"] = np.nan
    cost = pd.to_numeric(d["total_ms"], errors="coerce")
    d["_cost"] = cost.where(cost.notna(), d["spp"].astype(float) * d["ms_per_frame"].astype(float))
    d["_b"] = pd.to_numeric(d["budget_ms"], errors="coerce").fillna(0.0) if "budget_ms" in d.columns else 0.0
    group = ["scene_label", "variant", *knobs, "spp", "_b"]
    pts = (d.groupby(group, dropna=False, sort=False)
           .agg(cost_ms=("_cost", "mean"), value=(metric, "mean"), seeds=("seed", "nunique")).reset_index())
    sign = -1.0 if metric in HIGHER_IS_BETTER else 1.0
    pts["on_front"] = False
    for _scene, idx in pts.groupby("scene_label", sort=False).groups.items():
        m = pareto_mask(pts.loc[idx, "cost_ms"], sign * pts.loc[idx, "value"])
        pts.loc[idx, "on_front"] = m
    return pts.rename(columns={"_b": "budget_ms"})


def pareto_table(df: pd.DataFrame, metric: str = "err_pct") -> str:
    """``| Scene | Variant | knobs | frames | ms/image | metric |``: each scene's Pareto front, cheapest first."""
    pts = pareto_points(df, metric)
    knobs = knob_columns(df)
    names = knob_names(knobs)
    rows = []
    for scene, g in pts[pts["on_front"]].groupby("scene_label", sort=False):
        for rd in g.sort_values("cost_ms").to_dict("records"):
            kv = ", ".join(f"{n}={_knob_value(rd[k])}" for n, k in zip(names, knobs)
                           if k in rd and not _missing(rd[k]))
            amount = f"x{int(rd['spp'])}" + (f" ({rd['budget_ms']:g} ms budget)" if rd["budget_ms"] else "")
            rows.append([scene, rd["variant"], kv or "—", amount, fmt(rd["cost_ms"], "total_ms"),
                         fmt(rd["value"], metric)])
    return md_table(["Scene", "Variant", "knobs", "frames", "ms/image", LABELS.get(metric, metric)], rows)


# ---------------------------------------------------------------------------------------------------
# The whole tables.md


def headline_spp(spps: Sequence[int]) -> int:
    """x4 when measured (the notebook's headline), else the largest spp."""
    spps = sorted(int(s) for s in spps)
    return 4 if 4 in spps else spps[-1]


# ---------------------------------------------------------------------------------------------------
# Parameter parity (the notebook's F17P24 tables)

def parity_rows() -> list[str]:
    """The RTXDI option names of the declared knobs (``Knob.rtxdi``), in declaration order, once each."""
    from restirjax.knobs import registry

    out = []
    for k in registry().values():
        if k.rtxdi and k.rtxdi not in out:
            out.append(k.rtxdi)
    return out


def _parity_value(eff: dict, name: str) -> str:
    from restirjax.knobs import registry

    for k in registry().values():
        if k.rtxdi == name and k.key in eff:
            v = eff[k.key]
            if isinstance(v, bool):
                return str(v).lower()
            return _knob_value(v)
    return "—"  # the variant does not consume any knob of that name


def parity_table(rtxdi: dict, ours: dict, rtxdi_name: str = "RTXDI default", ours_name: str = "ours") -> str:
    """Knob / RTXDI default / ours, with ✓ where they agree.  ``rtxdi``, ``ours``: the effective knob values
    of one run of each (``RunSpec.knob_dict()``); one row per RTXDI option the declared knobs name."""
    rows = []
    for name in parity_rows():
        a, b = _parity_value(rtxdi, name), _parity_value(ours, name)
        rows.append([name, a, f"{b} ✓" if a == b else b])
    return md_table(["Knob", rtxdi_name, ours_name], rows)


def quality_status_table(df: pd.DataFrame, ours: str, baseline: str, spp: int,
                         metrics: Sequence[str] = ("err_pct", "art5", "rmse")) -> str:
    """Per scene: ours against the baseline as 'beats (x%)' / 'matches (x%)' / 'trails (+x%)' from the
    seed-spread verdict, x = relative change (baseline - ours) / baseline."""
    knobs = knob_columns(df)
    keys, cells = _cells(df[df["spp"] == spp], knobs)
    rows = []
    for key, label in cells:
        sub = _select(df[df["spp"] == spp], keys, key)
        row = [label]
        for m in metrics:
            a = sub[sub["variant"] == ours].sort_values("seed")[m].to_numpy(float)
            b = sub[sub["variant"] == baseline].sort_values("seed")[m].to_numpy(float)
            if len(a) == 0 or len(b) == 0:
                row.append("—")
                continue
            _, _, v = compare(a, b, m in HIGHER_IS_BETTER)
            rel = (b.mean() - a.mean()) / b.mean() * 100 if b.mean() else math.nan
            if m in HIGHER_IS_BETTER:
                rel = -rel
            word = {"win": "beats", "trail": "trails", "parity": "matches"}.get(v, v)
            row.append(f"{word} ({_signless(rel, 0) if rel >= 0 else MINUS + _signless(-rel, 0)}%)")
        rows.append(row)
    return md_table(["Scene", *(f"{LABELS.get(m, m)} vs {baseline}" for m in metrics)], rows)


def cache_table(df: pd.DataFrame) -> str:
    """The visibility cache's own columns per scene × variant × spp (viscache.md §4): eligible rays traced,
    all rays traced, collisions, live keys, observations per live key per frame, halvings, flips."""
    d = df[df["features"].astype(str).str.contains("viscache")] if "features" in df else df
    cols = [c for c in CACHE_TABLE_COLUMNS if c in df.columns]
    return metrics_table(d if len(d) else df, cols)


def identical_table(df: pd.DataFrame, ref: str) -> str:
    """``| Scene | Variant | spp | identical to <ref> | seeds |``: a run is identical to the reference run
    of the same scene, spp and seed when its image hash and its counters' hash both equal the
    reference's (bit for bit, never eyeballed)."""
    need = {"image_hash", "stats_hash"}
    if not need <= set(df.columns) or ref not in set(df["variant"]):
        return f"(no `{ref}` runs with image/stats hashes)"
    R = df[df["variant"] == ref].set_index(["scene_label", "spp", "seed"])
    rows = []
    for (scene, v, spp), g in df.groupby(["scene_label", "variant", "spp"], sort=False):
        if v == ref:
            continue
        same = n = 0
        for r in g.itertuples():
            k = (scene, spp, r.seed)
            if k not in R.index:
                continue
            rr = R.loc[k]
            rr = rr.iloc[0] if isinstance(rr, pd.DataFrame) else rr
            n += 1
            same += int(r.image_hash == rr["image_hash"] and r.stats_hash == rr["stats_hash"])
        knobs = [c for c in knob_columns(df) if c in g and g[c].notna().any()]
        label = v + ("" if not knobs else " · " + ", ".join(f"{c.split('.')[-1]}={_knob_value(g[c].iloc[0])}"
                                                           for c in knobs))
        verdict = "—" if n == 0 else ("yes" if same == n else ("no" if same == 0 else "partly"))
        rows.append([scene, label, f"x{int(spp)}", verdict, f"{same}/{n}"])
    return md_table(["Scene", "Variant", "spp", f"identical to {ref}", "seeds identical"], rows)


def _spearman(a: Sequence[float], b: Sequence[float]) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return math.nan
    ra = pd.Series(a[ok]).rank().to_numpy()
    rb = pd.Series(b[ok]).rank().to_numpy()
    if ra.std() == 0 or rb.std() == 0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])


def optimum_table(df: pd.DataFrame, knob: str, metrics: Sequence[str] = OPTIMUM_METRICS) -> str:
    """Per scene × spp: the value of the swept ``knob`` that is best for each metric family (mean over
    seeds; psnr highest, the others lowest), and Spearman's ρ between the art5 and relmse means over the
    knob's values (ρ < 0: the two metrics prefer opposite ends)."""
    if knob not in df.columns:
        return f"(no `{knob}` column)"
    d = df[df[knob].notna()]
    rows = []
    for (scene, spp), g in d.groupby(["scene_label", "spp"], sort=False):
        means = g.groupby(knob)[[m for m in metrics if m in g.columns]].mean(numeric_only=True)
        if len(means) < 2:
            continue
        row = [scene, f"x{int(spp)}"]
        for m in metrics:
            if m not in means or means[m].isna().all():
                row.append("—")
                continue
            col = means[m]
            best = col.idxmax() if m in HIGHER_IS_BETTER else col.idxmin()
            row.append(f"{_knob_value(best)} ({fmt(float(col[best]), m)})")
        rho = _spearman(means["art5"], means["relmse"]) if {"art5", "relmse"} <= set(means.columns) else math.nan
        row.append("—" if math.isnan(rho) else f"{rho:+.2f}".replace("-", MINUS))
        rows.append(row)
    name = knob.split(".")[-1]
    return md_table(["Scene", "spp", *(f"best {name} for {LABELS.get(m, m)}" for m in metrics), "ρ(art5, relmse)"],
                    rows)


def _pareto_section(df: pd.DataFrame, metric: str) -> list[str]:
    return [f"## Pareto front: {LABELS.get(metric, metric)} against ms per image (non-dominated points per scene; "
            "every variant, knob value, spp and budget)", "", pareto_table(df, metric), ""]


def render_tables_md(df: pd.DataFrame, meta: dict) -> str:
    """The step's tables.md: header, notes (skipped variants, proxies, failures), then each table.

    ``meta``: ``id``, ``title``, ``question``, ``baseline``, ``kinds``, ``delta_metrics``,
    ``ratio_metrics``, ``equal_time_metric``, optional ``skipped`` [(label, reason)], ``notes`` [str].
    """
    out = [f"# Step {int(meta['id']):02d} — {meta['title']}", ""]
    if meta.get("question"):
        out += [f"Question: {meta['question']}", ""]
    for lab, why in meta.get("skipped", []):
        out.append(f"- Skipped `{lab}`: {why}.")
    for n in meta.get("notes", []):
        out.append(f"- {n}")
    if meta.get("skipped") or meta.get("notes"):
        out.append("")
    allok = df[df["status"] == "ok"] if "status" in df else df
    failed = df[df["status"] != "ok"] if "status" in df else df.iloc[0:0]
    for r in failed.itertuples():
        out.append(f"- FAILED run: {r.scene_label} / {r.variant} x{r.spp} seed {r.seed}: {r.status}")
    if len(failed):
        out.append("")
    if len(allok) == 0:
        out.append("No finished runs.")
        return "\n".join(out) + "\n"
    bud = budget_runs(allok)  # budget runs get their own equal-time and timing tables
    fixed = len(bud) < len(allok)  # fixed-spp runs exist: the spp tables are about them
    ok = spp_runs(allok) if fixed else bud
    seeds = ok.groupby(["scene_label", "variant", "spp"])["seed"].nunique()
    nseed = int(seeds.min()) if len(seeds) else 0
    baseline = meta.get("baseline", "reference")
    spps = sorted(int(s) for s in ok["spp"].unique())
    hs = headline_spp(spps)
    kinds = list(meta.get("kinds", ["metrics"]))
    has_base = baseline in set(ok["variant"])
    for kind in kinds:
        if kind == "metrics":
            out += [f"## Metrics (mean over {nseed} seed{'s' if nseed != 1 else ''})", "", metrics_table(ok), ""]
        elif kind == "delta" and has_base and fixed:
            for m in meta.get("delta_metrics", ["err_pct"]):
                for s in spps:
                    out += [f"## {LABELS.get(m, m)} at x{s} (Δ vs {baseline}{', pp' if m in PERCENT_METRICS else ''})",
                            "", delta_table(ok, m, s, baseline), ""]
        elif kind == "ratio" and has_base and fixed:
            for m in meta.get("ratio_metrics", ["rays_traced_pct"]):
                out += [f"## {LABELS.get(m, m)} at x{hs} (lower is better)" if m not in HIGHER_IS_BETTER
                        else f"## {LABELS.get(m, m)} at x{hs}", "", ratio_table(ok, m, hs, baseline), ""]
        elif kind == "timing" and fixed:
            top = spps[-1]
            out += [f"## Timing at x{top} (median ms/frame after warm-up)", "",
                    timing_table(ok, top, baseline if has_base else None), ""]
        elif kind == "parity" and has_base and fixed and meta.get("parity"):
            p = meta["parity"]
            out += [f"## Parameter parity: {baseline} against {p['ours']}", "",
                    parity_table(p["baseline_cfg"], p["ours_cfg"], f"{baseline}", p["ours"]), "",
                    f"## Quality status at x{hs} ({p['ours']} against {baseline})", "",
                    quality_status_table(ok, p["ours"], baseline, hs), ""]
        elif kind == "per_bounce":
            out += [f"## Per bounce at x{hs} (errors against the pt reference of each row's b; an only_bounce = k "
                    f"row's against bounce k's)", "",
                    per_bounce_table(ok, hs), ""]
        elif kind == "cache":
            out += [f"## Visibility cache (mean over {nseed} seed{'s' if nseed != 1 else ''}; observations per "
                    "live key per frame)", "", cache_table(ok), ""]
        elif kind == "identical":
            refs = meta.get("identical_to") or baseline
            for ref in ([refs] if isinstance(refs, str) else list(refs)):
                out += [f"## Bit-identity against `{ref}` (image and counter hashes)", "", identical_table(ok, ref), ""]
                rr = ok[ok["variant"] == ref]
                # the theorem's R: vt = 0 and no gate (its margin bounds the vt of identical gate sweeps)
                if "vc_margin" in ok.columns and "viscache.vt" in ok.columns and (rr["viscache.vt"] == 0).all():
                    mr = rr["vc_margin"].astype(float)
                    if len(mr) and np.isfinite(mr).any():
                        out += [f"Mixed-key margin m of `{ref}` (min over scenes, spp, seeds): "
                                f"{fmt(float(mr.min()), 'vc_margin')} — a gate sweep at this ct with vt < m is "
                                "predicted bit-identical to it (viscache.md §1.6).", ""]
        elif kind == "optimum":
            for knob in meta.get("optimum_knobs") or knob_columns(ok):
                out += [f"## Per-metric optimum of `{knob}`", "", optimum_table(ok, knob), ""]
        elif kind == "equal_time":
            m = meta.get("equal_time_metric", "err_pct")
            if len(bud):
                hb = baseline in set(bud["variant"])
                for b in sorted(pd.to_numeric(bud["budget_ms"]).unique()):
                    if hb:
                        out += [f"## Equal time at {b:g} ms: {LABELS.get(m, m)} (frames that fill the budget; "
                                f"Δ vs {baseline}{', pp' if m in PERCENT_METRICS else ''})", "",
                                budget_table(bud, m, b, baseline), ""]
                out += ["## Time budgets (calibrated ms/frame, frames, achieved ms)", "", budget_timing_table(bud),
                        ""]
            if fixed:
                out += [f"## Equal time: {LABELS.get(m, m)} at equal ms budget (log-log interpolation over spp)", "",
                        equal_time_table(ok, m, baseline if has_base else None), ""]
            if "pareto" not in kinds:
                out += _pareto_section(allok, m)
        elif kind == "pareto":
            out += _pareto_section(allok, meta.get("equal_time_metric", "err_pct"))
    co = meta.get("carries_out")
    if co and (co.get("decided") or co.get("undecided")):
        out += ["## Carries out", ""]
        rows = [[f"`{k}`", _knob_value(v["value"]), v.get("rule", "")] for k, v in co.get("decided", {}).items()]
        rows += [[f"`{k}`", "—", "not decided here (no rule, or fewer than two values of it in these runs: for a "
                  "multirun's split sweep run `python -m ladder.aggregate <sweep dir> --save-carries`)"]
                 for k in co.get("undecided", [])]
        out += [md_table(["knob", "value", "decided by"], rows), ""]
    return "\n".join(out).rstrip() + "\n"
