"""Step registry: the known variant / sampler / feature names and which of them are implemented.

Names are *known* (the ladder's vocabulary from DESIGN.md §5 and LADDER.md) or *unknown* (a config
error).  A known name is *implemented* when the renderer exports it: ``restirjax.render.VARIANTS``,
``restirjax.lights.samplers.SAMPLERS`` and ``restirjax.render.FEATURES`` (optional).  So a later
issue that adds ``light_bvh`` to ``SAMPLERS`` or ``restir_3d`` to ``VARIANTS`` makes the steps that
use them runnable with no change here.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
STEP_DIR = CONFIG_DIR / "step"

KNOWN_INTEGRATORS = {
    "vanilla": "1 light sample per spp, MIS with BSDF sampling",
    "rtxdi_falcor": "RTXDI ReSTIR DI, Falcor's options (the seed's RTXDI column)",
    "rtxdi_library": "RTXDI ReSTIR DI, library / sample-app defaults",
    "restir_2d": "pixel reservoir + screen-space tile pool",
    "restir_3d": "pixel reservoir + world-space cell pool",
    "pt": "multibounce path tracer with a DI variant at each vertex",
    "bdpt": "bidirectional path tracer (s = 0, NEE, light-vertex connections; pbrt-v4 MIS)",
    "restir_pt": "ReSTIR PT: GRIS path reuse at x_1 (reconnection / replay / hybrid shifts, temporal + spatial)",
}
KNOWN_SAMPLERS = ("uniform", "power", "light_bvh", "pdf_mipmap")
KNOWN_FEATURES = ("viscache",)


def implemented_integrators() -> tuple:
    from restirjax import render

    return tuple(render.VARIANTS)


def implemented_samplers() -> tuple:
    from restirjax.lights.samplers import SAMPLERS

    return tuple(SAMPLERS)


def implemented_features() -> tuple:
    from restirjax import render

    return tuple(getattr(render, "FEATURES", ()))


def knob_availability(keys) -> tuple[bool, str]:
    """A declared knob whose consumer is not implemented yet (``restirjax.knobs.PENDING``) makes a variant
    unavailable (it would render the knob-less variant's numbers under the knob's name)."""
    from restirjax.knobs import registry

    reg = registry()
    for key in keys:
        k = reg.get(key)
        if k is not None and k.owner == "pending":
            return False, f"knob {key!r} is not implemented yet"
    return True, ""


def variant_availability(v, sweep=None) -> tuple[bool, str]:
    """``(ok, reason)`` for one ``VariantCfg``-like object (reason is '' when ok)."""
    params = dict(v.get("params", {}) or {}) if hasattr(v, "get") else dict(getattr(v, "params", {}))
    if v.integrator not in implemented_integrators():
        return False, f"integrator {v.integrator!r} not implemented"
    if v.sampler is not None and v.sampler not in implemented_samplers():
        return False, f"sampler {v.sampler!r} not implemented"
    for f in v.features:
        if f not in implemented_features():
            return False, f"feature {f!r} not implemented"
        if f == "viscache":
            from restirjax.viscache.config import HOSTS

            if v.integrator not in HOSTS:
                return False, (f"feature 'viscache' not implemented for integrator {v.integrator!r} (the cache at "
                               "path vertices: issue 18)")
    from restirjax.knobs import PENDING_CHOICES

    for key, val in params.items():
        why = PENDING_CHOICES.get(key, {}).get(val) if isinstance(val, str) else None
        if why:
            return False, f"{key}={val}: {why}"
    return knob_availability(list(params) + list(dict(sweep or {})))


@dataclass
class StepPlan:
    """Which of a step's variants run, which are skipped and why."""

    run: list  # VariantCfg-like objects
    skipped: list  # (label, reason)
    refusal: str  # '' when the step can run (maybe partially)


def plan_variants(step, variants, allow_partial: bool) -> StepPlan:
    """Split ``variants`` (the step's, after the ``variant=`` filter) into runnable and skipped."""
    run, skipped = [], []
    sweep = step.get("sweep", None) if hasattr(step, "get") else getattr(step, "sweep", None)
    for v in variants:
        ok, why = variant_availability(v, sweep)
        (run.append(v) if ok else skipped.append((v.label, why)))
    refusal = ""
    head = f"step {int(step.id):02d} ({step.title}) cannot run"
    if not run:
        refusal = f"{head}: not implemented: " + "; ".join(f"{lab}: {why}" for lab, why in skipped)
    elif skipped and not allow_partial:
        refusal = (f"{head} in full: not implemented: " + "; ".join(f"{lab}: {why}" for lab, why in skipped)
                   + " (pass allow_partial=true to run the implemented subset)")
    elif len(variants) > 1 and len(run) < 2:
        refusal = (f"{head}: only {run[0].label!r} is implemented, nothing to compare it with; not implemented: "
                   + "; ".join(f"{lab}: {why}" for lab, why in skipped))
    elif step.baseline != "reference" and step.baseline not in {v.label for v in run}:
        names = {v.label for v in variants}
        if step.baseline in names:
            why = dict(skipped).get(step.baseline, "filtered out by variant=")
            refusal = f"{head}: its baseline {step.baseline!r} is unavailable ({why})"
    return StepPlan(run=run, skipped=skipped, refusal=refusal)


def step_files() -> list[Path]:
    return sorted(STEP_DIR.glob("step_*.yaml"))


def list_steps() -> list[dict]:
    """Every step file with its title and whether it can run here (and why not)."""
    from omegaconf import OmegaConf

    out = []
    for p in step_files():
        raw = OmegaConf.load(p)
        st = raw.step
        variants = [OmegaConf.merge({"sampler": "power", "features": [], "integrator": "vanilla"}, v)
                    for v in st.get("variants", [])]
        step = OmegaConf.create({"id": st.id, "title": st.get("title", ""), "baseline": st.get("baseline", "reference"),
                                 "sweep": st.get("sweep", {}) or {}})
        plan = plan_variants(step, variants, bool(st.get("allow_partial", True)))
        if plan.refusal:
            status = "unavailable: " + plan.refusal.split("cannot run", 1)[1].lstrip(": ").lstrip()
        elif plan.skipped:
            status = "partial: skips " + "; ".join(f"{lab} ({why})" for lab, why in plan.skipped)
        else:
            status = "runnable"
        out.append({"id": int(st.id), "file": p.name, "title": st.get("title", ""), "status": status,
                    "runnable": not plan.refusal})
    return out


def format_step_list(rows: list[dict]) -> str:
    lines = ["step  can run  title — status"]
    for r in rows:
        lines.append(f"{r['id']:02d}    {'yes' if r['runnable'] else 'no ':3s}      {r['title']} — {r['status']}")
    return "\n".join(lines)
