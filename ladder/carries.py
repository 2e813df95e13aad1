"""Canonical carries: the knob values a step decides (``carries_out``) and later steps use (``carries_in``).

A step decides each carried-out knob from its own job's rows with the rule in ``step.carry_rules``:

- ``{from: <label>}``: the effective value of the knob in that variant's rows (a step that only
  confirms a value, e.g. step 12's provisional ct = 2, vt = 0.1);
- ``{metric: err_pct, spp: 16, pick: best}``: the swept value whose mean metric (over scenes and
  seeds) is best (psnr highest, every other metric lowest); ``variants: [labels]`` restricts the rows;
- ``{metric: art5, spp: 4, pick: smallest_at_parity}``: the smallest swept value whose metric is at
  parity with (or better than) the best value's, by the tables' seed-spread verdict (|Δ| ≤ 2 SE);
- ``bias_parity_with: <value>`` (with either pick): only values whose |bias_pct| is at parity with (or below)
  that value's, by the same verdict, are candidates (a biased switch is carried only where its bias is not
  measurable: step 38's decision between the unbiased CV and terminating into cells).

The decisions are merged into ``<results_dir>/carries.json`` (atomically, under a lock), each with the
step, the rule, the job folder and the per-value means it was decided from.  A later step reads the
values of its ``carries_in`` keys from there as the *lowest* layer of its knob values: a variant's
own params, the step's sweep axes and anything set at the top level or on the command line all
override a carry; ``carries=false`` ignores the file.  Rows record the effective values, so a row
says what rendered whatever the carry was.
"""
from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .tables import HIGHER_IS_BETTER, compare

log = logging.getLogger("ladder")
FILE = "carries.json"
PICKS = ("best", "smallest_at_parity")


class CarryError(ValueError):
    pass


def path(results_dir) -> Path:
    return Path(results_dir) / FILE


def load(results_dir) -> dict[str, dict]:
    """Every carried knob so far: key -> {value, step, rule, job, evidence}; {} when none (or unreadable:
    logged, never fatal — the steps then run on their own defaults, and their rows say so)."""
    p = path(results_dir)
    if not p.exists():
        return {}
    try:
        d = json.loads(p.read_text())
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        return {k: v for k, v in d.items() if isinstance(v, dict) and "value" in v}
    except (OSError, ValueError) as e:
        log.warning("%s unreadable (%s): no carries applied", p, e)
        return {}


def check_rules(step) -> None:
    """Every carried-out knob has a well-formed rule (a config error before rendering otherwise)."""
    rules = dict(step.get("carry_rules", {}) or {}) if hasattr(step, "get") else dict(step.carry_rules)
    for key in list(step.carries_out):
        r = rules.get(key)
        if r is None:
            continue  # documented but decided by hand (tables.md says so)
        r = dict(r)
        if "from" in r:
            continue
        if r.get("pick", "best") not in PICKS or "metric" not in r:
            raise CarryError(f"step.carry_rules.{key}={r!r}: expected {{from: <label>}} or "
                             f"{{metric: <metric>, spp: <int>, pick: {' | '.join(PICKS)}}}")


def _values(sub, key):
    return sorted({v for v in sub[key].tolist() if v is not None and not (isinstance(v, float) and math.isnan(v))},
                  key=lambda x: (isinstance(x, str), x))


def decide(df, step) -> dict[str, dict]:
    """The carried-out values this job's rows decide (keys without a rule or without data are left out)."""
    rules = {k: dict(v) for k, v in dict(step.get("carry_rules", {}) or {}).items()}
    ok = df[df["status"] == "ok"] if "status" in df else df
    out = {}
    for key in list(step.carries_out):
        r = rules.get(key)
        if r is None or key not in ok.columns:
            continue
        sub = ok[ok[key].notna()]
        if "variants" in r:
            sub = sub[sub["variant"].isin(list(r["variants"]))]
        if "from" in r:
            vals = _values(sub[sub["variant"] == r["from"]], key)
            if len(vals) == 1:
                out[key] = {"value": _plain(vals[0], key), "rule": f"the value of variant {r['from']}"}
            continue
        if r.get("spp") is not None:
            sub = sub[sub["spp"] == int(r["spp"])]
        m = r["metric"]
        vals = _values(sub, key)
        if len(vals) < 2 or m not in sub:
            continue  # a choice needs at least two values (a multirun's split sweep: decide on its aggregate)
        hib = m in HIGHER_IS_BETTER
        groups = {v: sub[sub[key] == v][m].astype(float).tolist() for v in vals}
        means = {v: float(np.nanmean(g)) if len(g) else math.nan for v, g in groups.items()}
        finite = {v: x for v, x in means.items() if np.isfinite(x)}
        if not finite:
            continue
        ref = r.get("bias_parity_with")
        if ref is not None and "bias_pct" in sub:  # candidates: |bias| not significantly above ref's
            ab = {v: sub[sub[key] == v]["bias_pct"].astype(float).abs().tolist() for v in vals}
            if ref in ab:
                finite = {v: x for v, x in finite.items() if v == ref or compare(ab[v], ab[ref], False)[2] != "trail"}
        best = (max if hib else min)(finite, key=finite.get)
        pick = r.get("pick", "best")
        choice = best
        if pick == "smallest_at_parity":
            for v in sorted(finite):
                _d, _se, ver = compare(groups[v], groups[best], hib)
                if v == best or ver in ("parity", "win"):
                    choice = v
                    break
        where = f" at x{int(r['spp'])}" if r.get("spp") is not None else ""
        bias_note = f" among values with |bias%| at parity with {ref}" if ref is not None else ""
        out[key] = {"value": _plain(choice, key), "rule": f"{pick} {m}{where}{bias_note}",
                    "evidence": {str(_plain(v, key)): x for v, x in means.items()}}
    return out


def _plain(v: Any, key: str = "") -> Any:
    """A plain Python value of knob ``key``: an int knob's value stays an int (a column with NaN rows, e.g.
    a knob only some variants consume, holds it as a float)."""
    if isinstance(v, np.generic):
        v = v.item()
    if key and isinstance(v, float) and v.is_integer():
        from restirjax.knobs import registry

        k = registry().get(key)
        if k is not None and k.kind == "int":
            return int(v)
    return v


def save(results_dir, step_id: int, decided: dict[str, dict], job_dir) -> Path | None:
    """Merge ``decided`` into carries.json (atomic write; the caller holds the results lock)."""
    if not decided:
        return None
    cur = load(results_dir)
    for k, v in decided.items():
        cur[k] = {**v, "step": int(step_id), "job": str(job_dir)}
    p = path(results_dir)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(cur, indent=1, sort_keys=True, default=str))
    os.replace(tmp, p)
    return p


def carried_in(cfg, results_dir, taken: set) -> dict[str, Any]:
    """The carried values of the step's ``carries_in`` keys that nothing above them sets (``taken``: the
    top-level knobs and sweep axes)."""
    if not bool(cfg.get("carries", True)):
        return {}
    have = load(results_dir)
    out = {}
    for key in list(cfg.step.carries_in):
        if key in taken or key not in have:
            continue
        out[key] = have[key]["value"]
    return out


__all__ = ["CarryError", "carried_in", "check_rules", "decide", "load", "path", "save"]
