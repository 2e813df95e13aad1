"""Time budgets: render each variant for as many frames as fill ``budget_ms`` on this device.

A budget run is planned without a frame count.  Before it renders, a *calibration pass* measures the
variant's steady-state time per frame on the current device: ``budget_calib_frames`` frames after the
run's own warm-up, diagnostics off (``timing_mode``), the compile excluded, the median kept.  The run
then renders ``frames_for_budget(B, ms)`` = max(1, floor(B / ms)) frames, so frames × ms ≤ B, or one
frame when a single frame already costs more than B.  Every seed of a scene × variant × knob cell
renders the same frame count (the calibration is per cell, not per seed), so seed spreads compare like
with like.

Calibration records live in ``<results_dir>/calibration/<key>.json``.  The key holds everything that
changes the time of a frame (scene content, resolution, integrator, every effective knob and static,
backend and its options, warm-up) and the device (platform, device kind, CPU model) and the
renderer's code version: a record is reused only on the same device kind and code version, and a
record whose fields disagree with its key is measured again.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("ladder")

MAX_BUDGET_MS = 1e9  # about 11.6 days per image: anything larger is a typo
CALIBRATION_VERSION = 1


def frames_for_budget(budget_ms: float, ms_per_frame: float) -> int:
    """Frames that fit ``budget_ms`` at ``ms_per_frame``: max(1, floor(B / ms)).

    frames × ms ≤ B whenever one frame fits; otherwise one frame (frames × ms ≤ B + one frame always).
    """
    b, ms = float(budget_ms), float(ms_per_frame)
    if not (math.isfinite(b) and b > 0):
        raise ValueError(f"budget_ms={budget_ms!r} must be a finite number > 0")
    if not (math.isfinite(ms) and ms > 0):
        raise ValueError(f"calibrated ms/frame {ms_per_frame!r} must be a finite number > 0")
    # the 1e-9 relative slack keeps B = k·ms (exactly representable or not) at k frames, never k − 1
    return max(1, int(math.floor(b / ms * (1.0 + 1e-9))))


def frame_time_stats(frame_ms) -> dict:
    """The measured frames' spread: quartiles, IQR and the total (what the image cost on the device)."""
    t = np.asarray(frame_ms, float)
    t = t[np.isfinite(t)]
    if not len(t):
        return {"ms_p25": float("nan"), "ms_p75": float("nan"), "ms_iqr": float("nan"), "total_ms": float("nan")}
    p25, p75 = float(np.percentile(t, 25)), float(np.percentile(t, 75))
    return {"ms_p25": p25, "ms_p75": p75, "ms_iqr": p75 - p25, "total_ms": float(t.sum())}


def calibration_key(run, scene, device: str, code: str) -> str:
    """Identity of one cell's calibration: what changes a frame's time, the device and the code."""
    blob = {"v": CALIBRATION_VERSION, "scene": run.scene_used, "scene_hash": scene.content_hash,
            "integrator": run.integrator, "variant": run.variant, "features": list(run.features),
            "w": run.width, "h": run.height, "warmup": run.warmup, "accel": run.accel,
            "bvh_compact": run.bvh_compact, "embree_threads": run.embree_threads,
            "knobs": [[k, v] for k, v in run.knobs], "static": run.static, "device": device, "code": code}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _valid(rec: Any, key: str, device: str, code: str, frames: int) -> str | None:
    """Why ``rec`` cannot be reused for ``key``; None when it can."""
    if not isinstance(rec, dict):
        return "not a calibration record"
    for k, want in (("key", key), ("device", device), ("code_version", code)):
        if rec.get(k) != want:
            return f"{k} is {rec.get(k)!r}, not {want!r}"
    ms = rec.get("ms_per_frame")
    if not isinstance(ms, (int, float)) or not math.isfinite(ms) or ms <= 0:
        return f"ms_per_frame {ms!r} is not a positive number"
    if int(rec.get("frames", 0)) < frames:
        return f"measured over {rec.get('frames')} frames, fewer than budget_calib_frames={frames}"
    return None


def calibrate(run, scene, accel, *, results_dir: Path, device: str, device_kind: str, code: str, frames: int,
              write_text, force: bool = False, memo: dict | None = None) -> dict:
    """The cell's calibration record: reused from ``results_dir/calibration`` when valid, else measured.

    ``run`` must already be in timing mode (diagnostics off).  ``write_text(path, text)`` writes
    atomically.  ``memo`` (per job) avoids re-reading a record for every seed.
    """
    from restirjax.io import move_aside
    from restirjax.render import render

    from .config import to_runtime

    key = calibration_key(run, scene, device, code)
    if memo is not None and key in memo:
        return memo[key]
    path = Path(results_dir) / "calibration" / f"{key}.json"
    if path.exists() and not force:
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            move_aside(path, f"unreadable calibration record ({type(e).__name__}: {e})", logger=log)
            rec = None
        why = _valid(rec, key, device, code, frames) if rec is not None else "unreadable"
        if why is None:
            log.info("calibration of %s %s reused: %.3f ms/frame (%s)", run.scene_used, run.variant,
                     rec["ms_per_frame"], path.name)
            if memo is not None:
                memo[key] = rec
            return rec
        if rec is not None:
            log.warning("%s: calibration record not reused (%s): measuring again", path, why)
    rc, params = to_runtime(run)
    res = render(scene, rc, int(frames), seed=run.seed, warmup=run.warmup, accel=accel, params=params)
    ft = frame_time_stats(res.frame_ms)
    rec = {"key": key, "device": device, "device_kind": device_kind, "code_version": code,
           "scene_used": run.scene_used, "variant": run.variant, "width": run.width, "height": run.height,
           "warmup": run.warmup, "frames": int(frames), "ms_per_frame": float(np.median(res.frame_ms)),
           "ms_p25": ft["ms_p25"], "ms_p75": ft["ms_p75"], "compile_s": float(res.compile_s),
           "timestamp": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    write_text(path, json.dumps(rec, indent=1))
    log.info("calibrated %s %s: %.3f ms/frame (median of %d after %d warm-up; IQR %.3f–%.3f)", run.scene_used,
             run.variant, rec["ms_per_frame"], frames, run.warmup, rec["ms_p25"], rec["ms_p75"])
    if memo is not None:
        memo[key] = rec
    return rec


# ---------------------------------------------------------------------------------------------------
# Pareto fronts (pure: used by tables.md and the notebook)


def pareto_mask(cost, err) -> np.ndarray:
    """True for the non-dominated points of (cost, err), both lower-is-better.

    A point is dominated when another is no worse in both and strictly better in one.  NaN points are
    never on the front; exact duplicates are all on it (neither dominates the other).
    """
    c = np.asarray(cost, float)
    e = np.asarray(err, float)
    ok = np.isfinite(c) & np.isfinite(e)
    out = np.zeros(len(c), bool)
    for i in np.flatnonzero(ok):
        others = ok.copy()
        others[i] = False
        dom = others & (c <= c[i]) & (e <= e[i]) & ((c < c[i]) | (e < e[i]))
        out[i] = not dom.any()
    return out
