"""Hydra callbacks of a multirun, in the launching process: progress lines, failed jobs, the aggregate.

Hydra runs ``on_job_end`` where the job runs: in the launching process for the basic launcher, but in a
loky worker (joblib), a submitit job (its log file) or a Ray worker for the others, so it cannot print
progress in the launching terminal.  ``on_multirun_start`` / ``on_multirun_end`` always run in the
launching process: ``AggregateCallback`` starts a watcher thread there that polls the sweep folder (shared
by every job, wherever it runs) and prints one line per finished job as its ``summary.json`` appears::

    [ladder] job 3/8 done: cornell_1al vanilla x4 err% 4.93 | host gpu-node-7 pid 41 | gpu:NVIDIA H100 (CUDA_VISIBLE_DEVICES=2) | 12.3 s

At the end it prints every job that did not finish (no ``summary.json``: an exception, a lost node, a
timeout) or finished with failed runs, with its log files (the job's ``ladder.log`` and, for submitit,
its ``.submitit`` stdout/stderr), then writes the aggregate table over all of the jobs.
"""
from __future__ import annotations

import atexit
import json
import logging
import math
import sys
import threading
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .cluster import register_resolvers

log = logging.getLogger("ladder")
register_resolvers()


def expected_jobs(config: DictConfig) -> int | None:
    """How many jobs the sweep has (the basic sweeper's expansion of the task overrides)."""
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        if not str(config.hydra.sweeper._target_).endswith("BasicSweeper"):
            return None  # e.g. Optuna: the number of trials is its own
        ov = list(config.hydra.overrides.task)
        parsed = OverridesParser.create().parse_overrides(ov)
        return sum(len(b) for b in BasicSweeper.split_arguments(parsed, None))
    except Exception:  # noqa: BLE001 - another sweeper: unknown
        return None


def _read_json(p: Path) -> dict | None:
    try:
        d = json.loads(p.read_text())
        return d if isinstance(d, dict) else None
    except (OSError, ValueError):
        return None


def job_line(job_dir: Path, total: int | None = None) -> str:
    """One line for a finished job: job, scenes, variants, spp, headline err%, host, device, wall time."""
    s = _read_json(job_dir / "summary.json") or {}
    j = _read_json(job_dir / "job.json") or {}
    scenes = variants = spp = host = device = ""
    try:
        import pandas as pd

        df = pd.read_parquet(job_dir / "metrics.parquet")
        uniq = lambda c: ",".join(str(x) for x in dict.fromkeys(df[c])) if c in df and len(df) else ""  # noqa: E731
        scenes, variants = uniq("scene_used"), uniq("variant")
        spp = ",".join(f"x{x}" for x in dict.fromkeys(df["spp"])) if "spp" in df and len(df) else ""
        host, device = uniq("host"), uniq("device")
    except Exception:  # noqa: BLE001 - no rows (every variant skipped) or unreadable: the summary still says
        pass
    host = host or j.get("host", "?")
    cvd = j.get("cuda_visible_devices")
    dev = (device or "?") + (f" (CUDA_VISIBLE_DEVICES={cvd})" if cvd not in (None, "") else "")
    err = s.get("headline_err_pct")
    err_s = f"err% {err:.2f}" if isinstance(err, (int, float)) and not math.isnan(err) else "err% n/a"
    state = "done" if not s.get("failed") else f"done, {s['failed']} run(s) FAILED"
    num = job_dir.name + (f"/{total}" if total else "")
    runs = f"{s.get('total', '?')} runs ({s.get('rendered', '?')} rendered, {s.get('skipped', '?')} reused)"
    return (f"[ladder] job {num} {state}: {scenes} {variants} {spp} {err_s} | {runs} | host {host} "
            f"pid {j.get('pid', '?')} | {dev} | {s.get('wall_s', '?')} s")


def job_dirs(sweep_dir: Path) -> list[Path]:
    """The sweep's job folders (``<sweep>/<n>``, numbered), started or not yet."""
    if not sweep_dir.is_dir():
        return []
    return sorted((p for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()), key=lambda p: int(p.name))


def job_logs(sweep_dir: Path, job_dir: Path) -> list[str]:
    """The log files of a job: its Hydra log and, for submitit jobs, the ``.submitit`` stdout/stderr."""
    logs = [str(p) for p in sorted(job_dir.glob("*.log"))]
    sub = sweep_dir / ".submitit"
    if sub.is_dir():
        j = _read_json(job_dir / "job.json") or {}
        ids = {v for k, v in j.items() if k in ("slurm_job_id",) and v}
        if j.get("slurm_array_job_id") and j.get("slurm_array_task_id") is not None:
            ids.add(f"{j['slurm_array_job_id']}_{j['slurm_array_task_id']}")
        for d in sorted(sub.iterdir()):
            # a job that never reached Python has no job.json: its array task is <array id>_<job number>
            if d.name in ids or (not ids and d.name.endswith(f"_{job_dir.name}")):
                logs += [str(p) for p in sorted(d.glob("*_log.*"))]
    return logs


def failed_jobs(sweep_dir: Path, total: int | None = None) -> list[tuple[str, str, list[str]]]:
    """``[(job, why, log paths)]`` for every job without a summary (or with failed runs)."""
    dirs = {p.name: p for p in job_dirs(sweep_dir)}
    names = [str(i) for i in range(total)] if total else list(dirs)
    out = []
    for n in names:
        d = dirs.get(n)
        if d is None:
            out.append((n, "never started (no job folder)", []))
            continue
        s = _read_json(d / "summary.json")
        if s is None:
            why = "did not finish (no summary.json: an error, a timeout or a lost node)"
            out.append((n, why, job_logs(sweep_dir, d)))
        elif s.get("failed"):
            out.append((n, f"{s['failed']} run(s) failed", job_logs(sweep_dir, d)))
    return out


def _mtime(p: Path) -> int:
    try:
        return p.stat().st_mtime_ns
    except OSError:
        return 0


class ProgressWatcher:
    """Polls a sweep folder from a daemon thread; prints one line per job whose summary.json appears."""

    def __init__(self, sweep_dir: Path, total: int | None, period: float = 1.0, stream=None):
        self.sweep_dir, self.total, self.period = Path(sweep_dir), total, period
        self.stream = stream or sys.stderr
        self.seen: dict[str, int] = {}  # job -> its summary.json's mtime when last reported
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, name="ladder-progress", daemon=True)

    def start(self):
        # summaries of an earlier run of the same sweep folder are not this sweep's progress
        self.seen = {p.name: m for p in job_dirs(self.sweep_dir) if (m := _mtime(p / "summary.json"))}
        self._t.start()
        return self

    def poll(self):
        for d in job_dirs(self.sweep_dir):
            m = _mtime(d / "summary.json")
            if m and self.seen.get(d.name) != m:
                self.seen[d.name] = m
                try:
                    print(job_line(d, self.total), file=self.stream, flush=True)
                except Exception as e:  # noqa: BLE001 - never break the sweep over a progress line
                    log.debug("progress line for %s: %s", d, e)

    def _loop(self):
        while not self._stop.wait(self.period):
            self.poll()

    def stop(self):
        self._stop.set()
        if self._t.is_alive():
            self._t.join(timeout=10)
        self.poll()


def report_failed(sweep_dir: Path, total: int | None, ended: bool = True, stream=None) -> list:
    """Print the jobs that did not finish cleanly, each with its log files (or that all finished)."""
    stream = stream or sys.stderr
    bad = failed_jobs(sweep_dir, total)
    if bad:
        head = "" if ended else " (the multirun stopped early)"
        lines = [f"[ladder] {len(bad)} of {total or '?'} job(s) did not finish cleanly{head}:"]
        for n, why, logs in bad:
            lines.append(f"  job {n}: {why}" + "".join(f"\n      log: {p}" for p in logs))
        print("\n".join(lines), file=stream, flush=True)
    elif total:
        print(f"[ladder] all {total} job(s) finished", file=stream, flush=True)
    return bad


class AggregateCallback(Callback):
    def __init__(self, progress: bool = True, period: float = 1.0) -> None:
        self.progress, self.period = progress, period
        self.watcher: ProgressWatcher | None = None
        self.ended = False

    def __getstate__(self):  # launchers pickle the callbacks to their workers: the watcher stays here
        return {"progress": self.progress, "period": self.period}

    def __setstate__(self, state):
        self.__init__(**state)

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir, total = Path(config.hydra.sweep.dir), expected_jobs(config)
        # a job's exception reaches the sweeper, which raises before on_multirun_end: report at exit then
        atexit.register(self._at_exit, sweep_dir, total)
        if self.progress:
            self.watcher = ProgressWatcher(sweep_dir, total, self.period).start()

    def _at_exit(self, sweep_dir: Path, total: int | None) -> None:
        if not self.ended:
            if self.watcher is not None:
                self.watcher.stop()
            report_failed(sweep_dir, total, ended=False)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        from .aggregate import write_aggregate

        self.ended = True
        sweep_dir = Path(config.hydra.sweep.dir)
        total = expected_jobs(config)
        if self.watcher is not None:
            self.watcher.stop()
            self.watcher = None
        report_failed(sweep_dir, total)
        try:
            paths = write_aggregate(sweep_dir)
        except Exception as e:  # never lose the jobs' own results over the aggregate
            log.error("aggregate over %s failed: %s", sweep_dir, e)
            return
        if paths:
            log.info("aggregate table: %s", paths[1])
