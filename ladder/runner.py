"""The step runner: plan the runs of one job, render what is missing, write the results.

A *run* is one scene × variant × knob values × spp × seed.  Each finished run is stored as its own
record ``<results_dir>/step_XX/runs/<config_hash>.json`` (plus ``<config_hash>.exr`` for the first
seed), written atomically, so re-running the same command renders only what is missing and a killed
sweep loses at most the run in flight.  The job's folder (Hydra's output dir) then gets
``metrics.parquet``, ``tables.md``, ``images/``, ``config.yaml`` and ``summary.json``.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import hashlib
import itertools
import json
import logging
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from . import __version__ as LADDER_VERSION
from . import budget as B
from . import shared_fs, tables
from .config import (LadderConfigError, RunSpec, StepUnavailable, as_list, budgets, check_knob, knob_values,
                     resolution, sampler_used, step_tag, to_runtime, validate)
from .steps import plan_variants

log = logging.getLogger("ladder")
ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------------------------------------------
# Small I/O helpers (every result is written atomically, with host-unique temp names: ladder.shared_fs)


def atomic_write_text(path: Path, text: str) -> Path:
    return shared_fs.atomic_write_text(path, text)


def atomic_write_parquet(path: Path, df) -> Path:
    return shared_fs.atomic_write_parquet(path, df)


def file_lock(path: Path):
    """An exclusive lock across processes and hosts (a lease file; NFS-safe, no fcntl): parallel launcher
    jobs building the same reference wait for the first; a dead holder's lock is taken over."""
    return shared_fs.file_lock(path)


# ---------------------------------------------------------------------------------------------------
# Environment: device, versions, git


@functools.lru_cache(maxsize=1)
def environment() -> dict[str, Any]:
    import jax
    import jaxlib

    try:
        from importlib.metadata import version

        rj = version("restirjax")
    except Exception:
        rj = "0.1.0+src"
    dev = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    commit, dirty = "unknown", False
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10).stdout.strip() or "unknown"
        st = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                            capture_output=True, text=True, timeout=10).stdout
        dirty = bool(st.strip())
    except Exception:
        pass
    return {
        "device": f"{dev.platform}:{dev.device_kind}" + (f" ({cpu})" if dev.platform == "cpu" else ""),
        # which card of the host (not in ``device``: that is hashed, and identical cards share records)
        "device_id": int(dev.id), "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES", ""),
        "device_kind": str(dev.device_kind), "platform": dev.platform, "jax_version": jax.__version__,
        "jaxlib_version": jaxlib.__version__, "numpy_version": np.__version__, "restirjax_version": rj,
        "ladder_version": LADDER_VERSION, "git_commit": commit, "git_dirty": dirty, "host": platform.node(),
    }


def _code_id() -> str:
    """The first 10 hex digits of the package's code hash (``restirjax.reference.code_version(everything=True)``,
    which the run records are keyed on): names the code a table came from even where the checkout's git commit is
    stale or the tree has uncommitted changes."""
    from restirjax.reference import code_version

    return code_version(everything=True)[:10]


def setup_jax_cache(cache_dir: Path | None) -> None:
    """Persistent compilation cache: launcher subprocesses reuse each other's compiled frames."""
    import jax

    if cache_dir is None:
        return
    cur = getattr(jax.config, "jax_compilation_cache_dir", None)
    if cur:  # already set (by an earlier job in this process or the user): never switch mid-process
        return
    Path(cache_dir).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# ---------------------------------------------------------------------------------------------------
# Planning


def resolve_scenes(cfg) -> list[tuple[str, str, Any, list[str]]]:
    """``[(asked, used, Scene, notes)]``: asset scenes without their asset fall back to ``*_proxy``
    (when ``proxy_fallback``), loudly: the row is labelled "(proxy)" and tables.md says why."""
    from restirjax.scene import SCENE_NAMES, SceneAssetMissing, SceneError, load_scene

    out = []
    for name in as_list(cfg.scene):
        try:
            out.append((name, name, load_scene(name, cfg.assets_dir), []))
        except SceneAssetMissing as e:
            proxy = f"{name}_proxy"
            if cfg.proxy_fallback and proxy in SCENE_NAMES:
                log.warning("%s: asset unavailable (%s); running the stand-in %s", name, e, proxy)
                out.append((name, proxy, load_scene(proxy), [f"`{name}`: asset unavailable ({e}); ran `{proxy}` (proxy)."]))
            else:
                raise LadderConfigError("scene", name, f"a scene whose assets are available: {e}") from None
        except SceneError as e:  # the asset is there but broken: never replaced by a stand-in
            raise LadderConfigError("scene", name, f"a renderable scene: {e}") from None
    return out


def select_variants(cfg) -> list:
    """The step's variants after the ``variant=`` filter: a name that is one of the step's labels selects that
    variant alone; any other name selects every variant of that integrator (``variant=bdpt`` on step 50 is the
    ``bdpt`` row, not all five bdpt variants).  (A top-level ``sampler=`` is a knob: ``plan_runs`` applies it to the
    variants that consume it.)"""
    names = as_list(cfg.variant)
    labels = {v.label for v in cfg.step.variants}
    return [v for v in cfg.step.variants
            if not names or v.label in names or any(n == v.integrator and n not in labels for n in names)]


def _knob_error(e, where: str = ""):
    return LadderConfigError(where + e.key, e.value, e.allowed)


def knob_axes(cfg, warn: bool = False) -> tuple[dict, dict]:
    """``(scalars, axes)``: the top-level knob values and the in-job sweep axes after top-level values
    replaced the step's axes of the same keys (a list replaces the values, a scalar removes the axis)."""
    st = cfg.step
    top = knob_values(cfg)
    axes = {k: [check_knob(k, x, "step.sweep.") for x in as_list(v)] for k, v in st.sweep.items()}
    for k, v in top.items():
        if k in axes:
            if warn:
                log.warning("%s=%s (set at the top level / command line) replaces step %s's sweep %s=%s", k, v,
                            step_tag(st.id), k, axes[k])
            if isinstance(v, list):
                axes[k] = [check_knob(k, x) for x in v]
            else:
                del axes[k]
        elif isinstance(v, list):
            axes[k] = [check_knob(k, x) for x in v]
    scalars = {k: check_knob(k, v) for k, v in top.items() if not isinstance(v, list)}
    return scalars, axes


def plan_runs(cfg, scenes, variants, warn: bool = True) -> list[RunSpec]:
    """Every run of the job, each with the knobs set for it and the effective values it renders with.

    Set knobs come from three places; later wins: a variant's ``params`` (and its ``sampler``), the
    step's sweep axes, then the knobs set at the top level (the step file or the command line).  A
    top-level value for a swept key replaces that sweep axis (a list replaces the values; the log says
    so); a top-level list is an extra in-job axis.  A variant's own param that its integrator does not
    consume is an error; a top-level or swept knob applies to the variants that consume it, and is an
    error when no variant of the step does.  Runs whose effective configuration coincides (a swept
    knob a variant does not consume) are planned once.  Everything here runs before any rendering.
    """
    from restirjax.knobs import KnobError, configure, registry

    from . import carries as C

    reg = registry()
    w, h = resolution(cfg)
    st = cfg.step
    scalars, axes = knob_axes(cfg, warn=warn)
    carried = {}
    for k, x in C.carried_in(cfg, Path(str(cfg.results_dir)), set(scalars) | set(axes)).items():
        try:
            carried[k] = check_knob(k, x, "carries.json: ")
        except LadderConfigError as e:
            log.warning("carried %s ignored: %s", k, e)
    if carried and warn:
        log.info("carried in (from %s): %s", C.path(cfg.results_dir),
                 ", ".join(f"{k}={v}" for k, v in carried.items()))
    keys = list(axes)
    combos = [dict(zip(keys, vals)) for vals in itertools.product(*(axes[k] for k in keys))] or [{}]
    consumed = {k: False for k in list(scalars) + keys}
    index = {v.label: i for i, v in enumerate(st.variants)}
    runs, seen, empty_bounce = [], set(), set()
    for v in variants:
        where = f"step.variants[{index.get(v.label, '?')}] ({v.label})."
        own = {k: check_knob(k, x, where + "params.") for k, x in v.params.items()}
        if v.sampler is not None:
            own["sampler"] = check_knob("sampler", v.sampler, where)
        for k in own:
            if k in scalars or k in axes:
                if warn:
                    log.warning("%s: %s from the top level / command line replaces the variant's own %s=%s",
                                v.label, k, k, own[k])
        timing = {"viscache.diagnostics": False} if timing_mode(cfg) and "viscache" in v.features else {}
        for combo in combos:
            want = {**{k: x for k, x in carried.items() if k not in own}, **own, **combo, **scalars, **timing}
            try:
                c = configure(v.integrator, want, w, h, 0, strict=False, features=tuple(v.features))
                mine = [k for k in c.unused if k in own and k not in combo and k not in scalars]
                if mine:
                    k = mine[0]
                    raise LadderConfigError(where + ("sampler" if k == "sampler" else f"params.{k}"), own[k],
                                            f"{v.integrator} does not consume {k} with this variant's settings; "
                                            f"it is consumed by {reg[k].consumers()}")
                applied = {k: x for k, x in want.items() if k not in c.unused}
                unused = set(c.unused)
                if c.unused:
                    c = configure(v.integrator, applied, w, h, 0, features=tuple(v.features))
            except KnobError as e:
                src = (where + ("params." if e.key != "sampler" else "")) if e.key in own and e.key not in scalars \
                    and e.key not in combo else ""
                raise _knob_error(e, src) from None
            for k in want:
                if k in consumed and k not in unused:
                    consumed[k] = True
            # spp runs, or (budget_ms set) budget runs whose frame count the calibration decides
            amounts = [(0, float(b)) for b in budgets(cfg)] or [(int(s), 0.0) for s in as_list(cfg.spp)]
            for (asked, used, _sc, _n), (spp, bud), i in itertools.product(scenes, amounts, range(cfg.seeds)):
                run = RunSpec(scene=asked, scene_used=used, variant=v.label, integrator=v.integrator,
                              sampler=sampler_used(c.cfg), features=tuple(v.features), width=w, height=h,
                              spp=spp, seed=int(cfg.seed0) + i, warmup=int(cfg.warmup), accel=cfg.accel,
                              applied=tuple(sorted(applied.items())), knobs=tuple(sorted(c.effective.items())),
                              bvh_compact=bool(cfg.bvh_compact), embree_threads=int(cfg.embree_threads),
                              static=repr(c.cfg), budget_ms=bud)
                ident = (run.scene_used, run.variant, run.spp, run.budget_ms, run.seed, run.knobs, run.static)
                eff = dict(run.knobs)
                if int(eff.get("pt.only_bounce", -1)) > int(eff.get("pt.bounces", 0)):
                    empty_bounce.add((v.label, eff["pt.only_bounce"], eff["pt.bounces"]))
                    continue  # bounce k of a b < k path tracer: nothing to render
                if ident not in seen:
                    seen.add(ident)
                    runs.append(run)
    if empty_bounce and warn:
        log.info("not planned: %d pt.only_bounce > pt.bounces combinations (that bounce is not rendered), e.g. "
                 "%s only_bounce=%s at bounces=%s", len(empty_bounce), *sorted(empty_bounce)[0])
    for k, used in consumed.items():
        if not used:
            val = scalars.get(k, axes.get(k))
            raise LadderConfigError(k, val, f"no variant of step {step_tag(st.id)} "
                                    f"({', '.join(v.integrator for v in variants)}) consumes it; "
                                    f"it is consumed by {reg[k].consumers()}")
    return runs


def timing_mode(cfg) -> bool:
    """Diagnostics out of the compiled graph: asked for (``timing_mode``), or implied by time budgets
    (the calibration times the graph the budget run executes; images are bit-identical either way)."""
    return bool(cfg.get("timing_mode", False)) or bool(budgets(cfg))


def reference_of(run: RunSpec) -> tuple[str, int, int]:
    """The reference a run is scored against, (integrator, b, only_bounce): direct illumination for the DI
    integrators, the converged ``pt`` image at the run's own b for the path tracer (every error and bias% of a pt
    row uses it), and for a row of ``pt.only_bounce`` = k the converged image of bounce k alone (keyed at b = k:
    its expectation is the same at every b >= k).  A ``bdpt`` row is scored against the same converged ``pt`` image
    at its b (pathtracing.md §5: bdpt and pt share the path set of pt.bounces), and so is a ``restir_pt`` row (§4.1:
    E[F(Y) W] is pt's indirect sum)."""
    if run.integrator in ("pt", "bdpt", "restir_pt"):
        kn = dict(run.knobs)
        only = int(kn.get("pt.only_bounce", -1))
        return ("pt", only, only) if only >= 0 else ("pt", int(kn["pt.bounces"]), -1)
    return "vanilla", 0, -1


def parity_meta(runs, baseline: str):
    """Effective knob values of the baseline and of the first other ReSTIR variant, for the parity table."""
    base = next((r for r in runs if r.variant == baseline), None)
    ours = next((r for r in runs if r.variant != baseline and r.integrator != "vanilla"), None)
    if base is None or ours is None or base.integrator == "vanilla":
        return None
    return {"ours": ours.variant, "baseline_cfg": base.knob_dict(), "ours_cfg": ours.knob_dict()}


def config_hash(run: RunSpec, scene, cfg, device: str = "") -> str:
    """Identity of one run's result: everything that changes the numbers (device included: timings
    and the backend's floating point differ), and the renderer's code version."""
    from restirjax.reference import code_version

    blob = {"run": [run.scene, run.scene_used, run.variant, run.integrator, run.sampler, list(run.features),
                    run.width, run.height, run.spp, run.seed, run.warmup, run.accel, run.bvh_compact,
                    run.embree_threads] + ([run.budget_ms] if run.budget_ms else []),
            "knobs": [[k, v] for k, v in run.knobs], "static": run.static, "scene_hash": scene.content_hash,
            "reference": [cfg.reference.spp, cfg.reference.sampler] + (
                [int(cfg.reference.truncation_b)] if int(cfg.reference.get("truncation_b", -1)) >= 0 else []),
            "flip": bool(cfg.flip),
            "code": code_version(everything=True), "device": device}
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------------
# Run records: reused only when valid and ok; anything else is moved aside (never deleted) or re-run

CACHE_WARMUP = 64  # warm-up frames a world-space cache needs before its timing means anything

# The visibility cache's columns (viscache.md §4: every row has them; cache off: vc_traced_pct 100).
VC_ROW_STATS = ("vc_queries", "vc_traced", "vc_traced_pct", "vc_collision_pct", "vc_live_keys_mean", "vc_obs_per_key",
                "vc_halvings", "vc_flips", "vc_skip_vis", "vc_skip_occ", "vc_collisions")

RECORD_KEYS = ("config_hash", "status", "err_pct", "scene_used", "variant", "spp", "seed")


def record_problem(rec, h: str) -> str | None:
    """Why ``rec`` (a parsed record) is not a usable record of run ``h``; None when it is."""
    if not isinstance(rec, dict):
        return f"not a run record (a JSON {type(rec).__name__})"
    missing = [k for k in RECORD_KEYS if k not in rec]
    if missing:
        return f"not a run record (missing {', '.join(missing)})"
    if rec["config_hash"] != h:
        return f"not the record of run {h} (its config_hash is {rec['config_hash']!r})"
    return None


def load_record(path: Path, h: str, image: Path | None = None) -> dict | None:
    """The record at ``path`` when it can be reused; else None (the run is rendered again).

    An unreadable or invalid record (not JSON, not a record, missing keys, another run's hash) and an
    unreadable first-seed image ``image`` are logged and moved aside (``<name>.corrupt-<timestamp>``);
    a record whose status is not ``ok`` is logged and re-run (the new record replaces it atomically),
    so a failure is never reported as a reused success.
    """
    from restirjax.io import move_aside, read_exr

    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        move_aside(path, f"unreadable run record ({type(e).__name__}: {e})", logger=log)
        return None
    why = record_problem(rec, h)
    if why is not None:
        move_aside(path, why, logger=log)
        return None
    if rec["status"] != "ok":
        log.warning("%s: run record has status %r: re-running it", path, rec["status"])
        return None
    if image is not None and image.exists():
        try:
            read_exr(image)
        except Exception as e:
            move_aside(image, f"unreadable run image ({type(e).__name__}: {e})", logger=log)
            return None
    return rec


# ---------------------------------------------------------------------------------------------------
# The job


def _progress(total, desc, enabled, position=0, leave=True):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, position=position, leave=leave, dynamic_ncols=True)


def run_step(cfg: DictConfig, out_dir) -> dict[str, Any]:
    """Validate, plan, render what is missing, write every output; returns the job's summary."""
    import pandas as pd

    from restirjax.accel import build_accel
    from restirjax.io import read_exr, write_exr, write_png
    from restirjax.metrics import compute_metrics
    from restirjax.reference import code_version, ensure_reference
    from restirjax.render import render

    t_job = time.perf_counter()
    validate(cfg)  # before anything renders
    st = cfg.step
    allow_partial = st.allow_partial if cfg.allow_partial is None else cfg.allow_partial
    allow_nonfinite = st.allow_nonfinite if cfg.allow_nonfinite is None else cfg.allow_nonfinite
    plan = plan_variants(st, select_variants(cfg), bool(allow_partial))
    if plan.refusal:
        raise StepUnavailable(plan.refusal)
    scenes = resolve_scenes(cfg)
    runs = plan_runs(cfg, scenes, plan.run)

    out_dir = Path(out_dir)
    results_dir = Path(cfg.results_dir).resolve()
    step_dir = results_dir / f"step_{step_tag(st.id)}"
    rec_dir = step_dir / "runs"
    rec_dir.mkdir(parents=True, exist_ok=True)
    if cfg.jax_cache:
        setup_jax_cache(Path(cfg.jax_cache_dir) if cfg.jax_cache_dir else results_dir / ".jax_cache")
    # the resolved config, with the sweep axes as rendered (a top-level value replaces the step's axis)
    written = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    OmegaConf.update(written, "step.sweep", knob_axes(cfg)[1], merge=False)
    from . import carries as C

    scal, ax = knob_axes(cfg)
    OmegaConf.update(written, "carried_in", C.carried_in(cfg, results_dir, set(scal) | set(ax)), merge=False)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(written))
    env = environment()
    for lab, why in plan.skipped:
        log.warning("step %s: skipping variant %s: %s", step_tag(st.id), lab, why)
    if int(cfg.warmup) < CACHE_WARMUP and any("viscache" in r.features for r in runs):
        log.warning("warmup=%d: the visibility cache's rows are timed before steady state (the lab notebook's "
                    "rule: %d+ warm-up frames for a world-space cache)", int(cfg.warmup), CACHE_WARMUP)

    scene_of = {used: sc for _a, used, sc, _n in scenes}
    accels, refs = {}, {}
    rows, rendered, skipped, failed = [], 0, 0, 0
    bar = _progress(len(runs), f"step {step_tag(st.id)}", cfg.progress)
    calib_memo = {}
    queue = shared_fs.RunQueue(runs)  # a run another job is rendering comes round again at the end
    plan_pos, row_pos = {id(r): i for i, r in enumerate(runs)}, []  # rows keep the plan's order
    for run in queue:
        pos = plan_pos[id(run)]
        sc = scene_of[run.scene_used]
        cal = None
        akey = (run.scene_used, run.accel, run.bvh_compact, run.embree_threads)
        if run.budget_ms:  # a budget run: the calibration of its cell decides its frame count first
            if akey not in accels:
                accels[akey] = make_accel(sc, run)
            cal = B.calibrate(run, sc, accels[akey], results_dir=results_dir, device=env["device"],
                              device_kind=env["device_kind"], code=code_version(everything=True),
                              frames=int(cfg.budget_calib_frames), write_text=atomic_write_text, memo=calib_memo,
                              force=bool(cfg.force))
            run = dataclasses.replace(run, spp=B.frames_for_budget(run.budget_ms, cal["ms_per_frame"]))
        h = config_hash(run, sc, cfg, env["device"])
        rec_path = rec_dir / f"{h}.json"
        # an earlier record, or another job's (claimed: it renders it; this job takes it up after the others)
        rec = queue.reuse(rec_path, h, lambda: load_record(rec_path, h, rec_dir / f"{h}.exr"
                                                           if run.seed == int(cfg.seed0) else None), bool(cfg.force))
        if rec is shared_fs.LATER:
            continue
        if rec is not None:
            rows.append(rec)
            row_pos.append(pos)
            skipped += 1
            failed += rec["status"] != "ok"  # only another job's record of this sweep can be a failed one
            bar.update(1)
            continue
        t0 = time.perf_counter()
        if akey not in accels:
            accels[akey] = make_accel(sc, run)
        accel = accels[akey]

        def reference(integ, b, only=-1):
            rkey = (run.scene_used, run.width, run.height, integ, b, only)
            if rkey not in refs:
                with file_lock(results_dir / "references" / f".{run.scene_used}.lock"):
                    what = f"reference {run.scene_used}" + (f" pt b={b}" if integ == "pt" else "") + (
                        f" bounce {only} only" if only >= 0 else "")
                    rbar = _progress(cfg.reference.spp, what, cfg.progress, 1, False)
                    refs[rkey] = ensure_reference(sc, run.width, run.height, spp=int(cfg.reference.spp),
                                                  sampler=cfg.reference.sampler, results_dir=results_dir,
                                                  progress=rbar, accel=accel, integrator=integ, bounces=b,
                                                  only_bounce=only)
                    rbar.close()
            return refs[rkey][0]

        integ, b, only = reference_of(run)
        ref_mean = reference(integ, b, only)
        trunc_b = int(cfg.reference.get("truncation_b", -1))
        pt_full = reference("pt", int(dict(run.knobs)["pt.bounces"])) if integ == "pt" else None
        trunc = reference("pt", trunc_b) if integ == "pt" and only < 0 and trunc_b >= 0 else None
        rc, params = to_runtime(run)
        fbar = _progress(run.spp, f"{run.scene_used} {run.variant} x{run.spp} s{run.seed}", cfg.progress, 1, False)
        res = render(sc, rc, run.spp, seed=run.seed, warmup=run.warmup, accel=accel, params=params, progress=fbar)
        fbar.close()
        exposure = float(np.asarray(sc.exposure))
        m = compute_metrics(res.image, ref_mean, exposure, flip=bool(cfg.flip))
        # Signed mean error of the image in % of the reference mean (bias sign; noise averages out).
        rm = float(np.mean(ref_mean, dtype=np.float64))
        img_mean = float(np.mean(res.image, dtype=np.float64))
        m["bias_pct"] = 100.0 * (img_mean - rm) / rm if rm > 0 else float("nan")
        # pt: the row's share of the full image at its b (pt.only_bounce rows: that bounce's energy %), and with
        # reference.truncation_b = B the full rows' error against reference(B) (truncation error included)
        fm = float(np.mean(pt_full, dtype=np.float64)) if pt_full is not None else float("nan")
        m["energy_pct"] = 100.0 * img_mean / fm if fm > 0 else float("nan")
        mt = compute_metrics(res.image, trunc, exposure, flip=False) if trunc is not None else {}
        tm = float(np.mean(trunc, dtype=np.float64)) if trunc is not None else float("nan")
        m.update(trunc_b=float(trunc_b) if trunc is not None else float("nan"),
                 trunc_err_pct=float(mt.get("err_pct", float("nan"))), trunc_relmse=float(mt.get("relmse", float("nan"))),
                 trunc_bias_pct=100.0 * (img_mean - tm) / tm if tm > 0 else float("nan"))
        rays_per_frame = res.stats["rays"] / run.spp
        nonfinite = int(res.stats["nonfinite"])
        status = "ok"
        bad_metrics = [k for k in ("err_pct", "art5", "rmse", "relmse", "psnr") + (("flip",) if cfg.flip else ())
                       if k in m and not np.isfinite(m[k])]  # flip=false records flip as NaN on purpose
        if nonfinite and not allow_nonfinite:
            status = f"failed: {nonfinite} non-finite pixel values"
        elif bad_metrics:  # e.g. psnr inf: an image identical to its reference is a broken run, not a perfect one
            status = "failed: non-finite metric " + ", ".join(f"{k}={m[k]}" for k in bad_metrics)
        if status != "ok":
            failed += 1
        row = {
            "step": int(st.id), "step_title": st.title, "baseline": st.baseline,
            "scene": run.scene, "scene_used": run.scene_used, "scene_label": sc.label or run.scene_used,
            "variant": run.variant, "integrator": run.integrator, "sampler": run.sampler,
            "features": ",".join(run.features), "spp": run.spp, "seed": run.seed, "width": run.width,
            "height": run.height, "warmup": run.warmup, "accel": run.accel, **accel_row(accel),
            "reference_spp": int(cfg.reference.spp), "reference_sampler": cfg.reference.sampler,
            **run.knob_dict(), **m,
            "ms_per_frame": res.ms_per_frame, "ms_mean": float(np.mean(res.frame_ms)),
            **B.frame_time_stats(res.frame_ms), "timing_mode": timing_mode(cfg),
            **budget_row(run, cal),
            "mrays_per_s": rays_per_frame / res.ms_per_frame / 1e3 if res.ms_per_frame > 0 else float("nan"),
            "compile_s": res.compile_s,
            **{k: float(res.stats[k]) for k in ("shaded", "shadow_rays", "vis_queries", "rays",
                                                 "rays_traced_pct", "shadow_rays_per_px", "rays_per_px",
                                                 "pool_collisions")},
            **{k: float(res.stats.get(k, float("nan"))) for k in VC_ROW_STATS + ("state_mb", "pool_mb", "cv_mb",
                                                                                "cv_records", "cv_drops", "cv_drop_pct",
                                                                                "rpt_shifts", "rpt_shift_fails",
                                                                                "rpt_shift_fail_pct", "rpt_rc_shifts",
                                                                                "rpt_rc_pct")},
            **pt_bounce_row(res.stats),
            "vc_margin": res.vc_margin, "image_hash": res.image_hash, "stats_hash": res.stats_hash,
            "nonfinite": nonfinite, "status": status, "config_hash": h, **env,
            "render_s": time.perf_counter() - t0,
            "timestamp": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
        if run.seed == int(cfg.seed0):
            write_exr(rec_dir / f"{h}.exr", res.image)
        atomic_write_text(rec_path, json.dumps(row, default=_json_default))
        rows.append(row)
        row_pos.append(pos)
        rendered += 1
        bar.update(1)
        msg = (f"{run.scene_used} {run.variant} x{run.spp} seed {run.seed}: err% {m['err_pct']:.2f} "
               f"art5 {m['art5']:.2f} rmse {m['rmse']:.4g} relmse {m['relmse']:.4g} psnr {m['psnr']:.2f} "
               f"flip {m['flip']:.4f} | {res.ms_per_frame:.2f} ms/frame {row['mrays_per_s']:.2f} Mrays/s "
               f"rays% {row['rays_traced_pct']:.1f} | {row['render_s']:.1f} s [{h}]")
        (log.error if status != "ok" else log.info)(msg + ("" if status == "ok" else f" — {status}"))
    bar.close()
    rows = [r for _i, r in sorted(zip(row_pos, rows), key=lambda t: t[0])]  # (a deferred run came last)

    df = pd.DataFrame(rows)
    atomic_write_parquet(out_dir / "metrics.parquet", df)
    notes = [n for *_x, ns in scenes for n in ns]
    meta = {"id": int(st.id), "title": st.title, "question": st.question, "baseline": st.baseline,
            "kinds": list(st.tables.kinds), "delta_metrics": list(st.tables.delta_metrics),
            "ratio_metrics": list(st.tables.ratio_metrics), "equal_time_metric": st.tables.equal_time_metric,
            "skipped": plan.skipped, "notes": notes + [f"{len(df)} runs, {rendered} rendered here, {skipped} reused "
                                                      f"from earlier records; {runs[0].width}×{runs[0].height}, "
                                                      f"warm-up {cfg.warmup}, reference {cfg.reference.spp} spp; "
                                                      f"device {env['device']}; commit {env['git_commit'][:10]}"
                                                      f"{' with uncommitted changes' if env['git_dirty'] else ''}"
                                                      f" (code {_code_id()})."]}
    if "parity" in meta["kinds"]:
        meta["parity"] = parity_meta(runs, st.baseline)
    ident = st.tables.get("identical_to", "") or ""
    meta["identical_to"] = ident if isinstance(ident, str) else [str(x) for x in ident]
    meta["optimum_knobs"] = list(st.tables.get("optimum_knobs", []) or [])
    if budgets(cfg):
        meta["notes"].append(f"Time budgets {', '.join(f'{b:g}' for b in budgets(cfg))} ms: each scene × variant "
                             f"rendered the frames that fill the budget at its calibrated ms/frame (median of "
                             f"{cfg.budget_calib_frames} frames after warm-up {cfg.warmup}, diagnostics off, "
                             f"records in {results_dir / 'calibration'}); the spp list is not used.")
    if len(df) and budgets(cfg):  # carries compare at a fixed spp: a budget job never decides them
        meta["carries_out"] = {"decided": {}, "undecided": list(st.carries_out)}
    elif len(df):
        decided = C.decide(df, st)
        meta["carries_out"] = {"decided": decided, "undecided": [k for k in st.carries_out if k not in decided]}
        if decided and not cfg.variant:  # a filtered job (variant=) never decides the step's carries
            with file_lock(results_dir / ".carries.lock"):
                C.save(results_dir, int(st.id), decided, out_dir)
            log.info("carries out -> %s: %s", C.path(results_dir),
                     ", ".join(f"{k}={v['value']} ({v['rule']})" for k, v in decided.items()))
    atomic_write_text(out_dir / "tables.md", tables.render_tables_md(df, meta))
    # images: first seed of every scene × variant × spp (× knob values), and each reference
    img_dir = out_dir / "images"
    for r in rows:
        src = rec_dir / f"{r['config_hash']}.exr"
        if r["seed"] != int(cfg.seed0) or not src.exists():
            continue
        stem = f"{r['scene_used']}__{r['variant']}__x{r['spp']}"
        if r.get("budget_ms") == r.get("budget_ms") and r.get("budget_ms"):  # not NaN, not 0: a budget run
            stem += f"__{float(r['budget_ms']):g}ms"
        varying = tables.knob_columns(df)
        vals = [(k, r.get(k)) for k in varying]
        vals = [(k, v) for k, v in vals if v is not None and v == v]  # a knob the run does not consume: none
        if vals:
            stem += "__" + "_".join(f"{k.split('.')[-1]}{v}" for k, v in vals)
        img = read_exr(src)
        exp = float(np.asarray(scene_of[r["scene_used"]].exposure))
        write_exr(img_dir / f"{stem}.exr", img)
        write_png(img_dir / f"{stem}.png", img, exposure=exp)
    for (used, _w, _h, integ, b, only), (mean, _var, _p) in refs.items():
        exp = float(np.asarray(scene_of[used].exposure))
        stem = f"{used}__reference" + (f"_pt_b{b}" if integ == "pt" else "") + (f"_only{only}" if only >= 0 else "")
        write_exr(img_dir / f"{stem}.exr", mean)
        write_png(img_dir / f"{stem}.png", mean, exposure=exp)
    ok = df[df["status"] == "ok"] if len(df) else df
    hb = max(budgets(cfg)) if budgets(cfg) and len(ok) else None  # a budget job: its largest budget
    hs = None if hb is not None else (tables.headline_spp(ok["spp"].unique()) if len(ok) else None)
    at = (ok["budget_ms"] == hb) if hb is not None else (ok["spp"] == hs) if len(ok) else None
    headline = float(ok[at]["err_pct"].mean()) if len(ok) else float("nan")
    summary = {"step": int(st.id), "headline_err_pct": headline, "headline_spp": hs, "headline_budget_ms": hb,
               "total": len(runs),
               "rendered": rendered, "skipped": skipped, "failed": failed,
               "variants_skipped": [list(x) for x in plan.skipped], "out_dir": str(out_dir),
               "wall_s": round(time.perf_counter() - t_job, 3)}
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=1))
    log.info("step %s done: %d runs (%d rendered, %d reused, %d failed) in %.1f s -> %s", step_tag(st.id),
             len(runs), rendered, skipped, failed, summary["wall_s"], out_dir)
    return summary


PT_BOUNCE_RATES = ("rays_per_px", "shadow_rays_per_px", "alive_pct", "pool_hit_pct", "cv_skip_pct")  # per vertex x_{k+1}: §1.6


def pt_bounce_row(stats: dict) -> dict:
    """pt's per-bounce columns ``rays_per_px_b{k}``, ``shadow_rays_per_px_b{k}``, ``alive_pct_b{k}``,
    ``pool_hit_pct_b{k}`` (vertex
    x_{k+1}, k = 0 … pt.max_bounces: the same columns over a bounce sweep; 0 beyond the run's b) from the
    render's ``pt_*_b{k}`` stats; nothing for the other integrators."""
    return {k[3:]: float(v) for k, v in stats.items()
            if k.startswith("pt_") and k[3:].rsplit("_b", 1)[0] in PT_BOUNCE_RATES and k[3:].rsplit("_b", 1)[-1].isdigit()}


def budget_row(run: RunSpec, cal: dict | None) -> dict:
    """A budget run's columns (NaN for an spp run): the budget, its frames and the calibration used."""
    if not run.budget_ms or cal is None:
        return {"budget_ms": float("nan"), "budget_frames": float("nan"), "calib_ms": float("nan"),
                "calib_key": ""}
    return {"budget_ms": float(run.budget_ms), "budget_frames": int(run.spp), "calib_ms": float(cal["ms_per_frame"]),
            "calib_key": cal["key"]}


def make_accel(scene, run: RunSpec):
    """The run's ray-query backend with its static options (compaction, threads)."""
    from restirjax import accel as A

    if hasattr(A, "AccelOptions"):
        opts = A.AccelOptions(backend=run.accel, bvh_compact=run.bvh_compact, embree_threads=run.embree_threads)
        return A.build_accel(scene, backend=run.accel, options=opts)
    return A.build_accel(scene, backend=run.accel)


def accel_row(accel) -> dict:
    """What the row records of the backend that ran (after ``auto`` resolution) and its options."""
    from restirjax import accel as A

    if hasattr(A, "accel_info"):
        return dict(A.accel_info(accel))
    return {"accel_backend": accel.kind}


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return str(o)
