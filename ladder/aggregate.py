"""One table over every run under a results folder: ``python -m ladder.aggregate <dir>``.

Reads every ``metrics.parquet`` under ``<dir>`` (a multirun's sweep dir, a step folder, or all of
``results/``), drops duplicate runs (same config hash), and writes ``<dir>/aggregate.parquet`` and
``<dir>/aggregate.md`` (the step's tables over all the jobs, per step).  A ``metrics.parquet`` that
cannot be read is skipped with a warning naming it.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import pandas as pd
from omegaconf import OmegaConf

from . import tables

log = logging.getLogger("ladder.aggregate")
DEFAULT_KINDS = ["metrics", "delta", "ratio", "timing", "equal_time"]


def collect(root) -> pd.DataFrame:
    root = Path(root)
    files = sorted(p for p in root.rglob("metrics.parquet") if not p.name.startswith("."))
    if not files:
        return pd.DataFrame()
    frames = []
    for p in files:
        try:
            frames.append(pd.read_parquet(p).assign(job_dir=str(p.parent)))
        except Exception as e:  # truncated / garbage / not parquet: skip it, loudly, never crash
            log.warning("%s: cannot read it (%s: %s); skipping it", p, type(e).__name__, e)
    if not frames:
        return pd.DataFrame()
    df = pd.concat(frames, ignore_index=True)
    if "config_hash" in df:
        df = df.drop_duplicates("config_hash", keep="last").reset_index(drop=True)
    return df


def _step_meta(root: Path, step_id: int, df: pd.DataFrame) -> dict:
    meta = {"id": step_id, "title": str(df["step_title"].iloc[0]) if "step_title" in df else "",
            "baseline": str(df["baseline"].iloc[0]) if "baseline" in df else "reference", "kinds": DEFAULT_KINDS}
    for p in sorted(root.rglob("config.yaml")):
        try:
            c = OmegaConf.load(p)
            if int(c.step.id) != step_id:
                continue
            meta.update(title=c.step.title, question=c.step.question, baseline=c.step.baseline,
                        kinds=list(c.step.tables.kinds), delta_metrics=list(c.step.tables.delta_metrics),
                        ratio_metrics=list(c.step.tables.ratio_metrics),
                        equal_time_metric=c.step.tables.equal_time_metric,
                        identical_to=(lambda x: x if isinstance(x, str) else [str(y) for y in x])(
                            c.step.tables.get("identical_to", "") or ""),
                        optimum_knobs=list(c.step.tables.get("optimum_knobs", []) or []))
            if c.step.get("carries_out"):
                from . import carries as C

                decided = C.decide(df, c.step)
                meta["carries_out"] = {"decided": decided,
                                       "undecided": [k for k in c.step.carries_out if k not in decided]}
                meta["results_dir"] = str(c.get("results_dir", ""))
            break
        except Exception:
            continue
    return meta


def aggregate_md(df: pd.DataFrame, root, save_carries: bool = False) -> str:
    """The tables of every step under ``root`` over all its jobs; ``save_carries``: also merge the
    carries the aggregate decides (``step.carry_rules`` over every job's rows) into the results
    folder's carries.json (a multirun's split sweep decides its carries only here)."""
    root = Path(root)
    parts = [f"# Aggregate over {df['job_dir'].nunique() if 'job_dir' in df else 1} job(s) under `{root}`", ""]
    for sid, d in df.groupby("step", sort=True):
        meta = _step_meta(root, int(sid), d)
        co = meta.get("carries_out") or {}
        if save_carries and co.get("decided") and meta.get("results_dir"):
            from . import carries as C
            from .runner import file_lock

            rd = Path(meta["results_dir"])
            with file_lock(rd / ".carries.lock"):
                C.save(rd, int(sid), co["decided"], root)
            log.warning("carries of step %s saved to %s: %s", sid, C.path(rd),
                        ", ".join(f"{k}={v['value']}" for k, v in co["decided"].items()))
        meta["notes"] = [f"{len(d)} runs from {d['job_dir'].nunique() if 'job_dir' in d else 1} job(s)."]
        parts.append(tables.render_tables_md(d.drop(columns=["job_dir"], errors="ignore"), meta))
    return "\n".join(parts).rstrip() + "\n"


def write_aggregate(root, save_carries: bool = False):
    from .runner import atomic_write_parquet, atomic_write_text

    root = Path(root)
    df = collect(root)
    if df.empty:
        return None
    pq = atomic_write_parquet(root / "aggregate.parquet", df)
    md = atomic_write_text(root / "aggregate.md", aggregate_md(df, root, save_carries))
    return pq, md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ladder.aggregate", description=__doc__.splitlines()[0])
    ap.add_argument("dir", help="a results folder (sweep dir, step folder or results/)")
    ap.add_argument("--save-carries", action="store_true",
                    help="merge the carries the aggregate decides into the results folder's carries.json")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    out = write_aggregate(a.dir, a.save_carries)
    if out is None:
        print(f"no metrics.parquet under {a.dir}", file=sys.stderr)
        return 1
    print(Path(out[1]).read_text())
    print(f"wrote {out[0]} and {out[1]}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
