"""Structured configs of the ladder, their validation, and the one boundary into the renderer.

Schema: ``LadderConfig`` (registered in Hydra's ConfigStore as ``ladder_schema``) is the typed root;
``configs/ladder.yaml`` extends it and ``configs/step/step_XX.yaml`` (``@package _global_``) sets the
step's meta (``step.*``) and its run lists (``scene``, ``spp``, ``seeds``, ...).  Command-line
overrides are applied after the step file, so they always win.

Knobs (``viscache.*``, ``pool.*``, ``restir.*``, ``main.*``, ``pt.*``) are declared here with their
LADDER.md carries as defaults; ``KNOBS`` gives each one its type, allowed range and whether it is
*traced* (a ``Params`` leaf: sweeping it never recompiles) or *static* (part of ``RenderConfig``).

``validate(cfg)`` checks everything before any rendering and raises one ``LadderConfigError`` naming
the key, the value and the allowed range.  ``to_runtime(run)`` turns one planned run into
``(RenderConfig, Params)``: nothing from OmegaConf ever enters jit.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from .steps import KNOWN_FEATURES, KNOWN_INTEGRATORS, KNOWN_SAMPLERS

# ---------------------------------------------------------------------------------------------------
# Errors


class LadderConfigError(ValueError):
    """A bad config value: names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is not allowed: {allowed}")


class StepUnavailable(RuntimeError):
    """The step (or part of it) names a variant/sampler/feature that is not implemented here."""


# ---------------------------------------------------------------------------------------------------
# Schema


@dataclass
class VariantCfg:
    """One column of a step: an integrator with its sampler, optional features and knob deltas."""

    label: str = MISSING  # the name used in tables and in ``variant=`` filters
    integrator: str = "vanilla"  # vanilla | rtxdi_falcor | rtxdi_library | restir_2d | restir_3d | pt | bdpt | restir_pt
    sampler: Optional[str] = None  # vanilla's emissive sampler (the ``sampler`` knob; None: power)
    features: List[str] = field(default_factory=list)  # e.g. [viscache]
    params: Dict[str, Any] = field(default_factory=dict)  # dotted knob -> value, for this variant only
    note: str = ""


@dataclass
class TablesCfg:
    kinds: List[str] = field(default_factory=lambda: ["metrics", "timing", "equal_time"])
    delta_metrics: List[str] = field(default_factory=lambda: ["err_pct", "art5", "rmse"])
    ratio_metrics: List[str] = field(default_factory=lambda: ["rays_traced_pct"])
    equal_time_metric: str = "err_pct"
    identical_to: Any = ""  # kind "identical": the reference variant(s), a label or a list (default: the baseline)
    optimum_knobs: List[str] = field(default_factory=list)  # kind "optimum": the swept knobs (default: every one)


@dataclass
class StepCfg:
    id: int = MISSING
    title: str = ""
    question: str = ""
    variants: List[VariantCfg] = field(default_factory=list)
    baseline: str = "reference"  # a variant label, or "reference" (absolute metrics only)
    sweep: Dict[str, List[Any]] = field(default_factory=dict)  # dotted knob -> values, inside one job
    tables: TablesCfg = field(default_factory=TablesCfg)
    carries_in: List[str] = field(default_factory=list)  # knobs whose carried values this step uses
    carries_out: List[str] = field(default_factory=list)  # knobs this step decides
    # how each carried-out knob is decided from this job's rows (ladder/carries.py):
    # {key: {from: <variant label>}} or {key: {metric: err_pct, spp: 16, pick: best | smallest_at_parity}}
    carry_rules: Dict[str, Any] = field(default_factory=dict)
    allow_partial: bool = True  # run the implemented subset (tables.md lists what was skipped)
    allow_nonfinite: bool = False


@dataclass
class ReferenceCfg:
    spp: int = 1024
    sampler: str = "power"
    truncation_b: int = -1  # >= 0: pt rows are also scored against reference(truncation_b) (trunc_* columns)


def _knob_groups():
    """Nested dataclasses, one per dotted prefix of the declared knobs, every leaf ``Any = None``.

    ``None`` means *not set*: the run's integrator uses its own (preset) default.  A value means set on
    purpose (by the step file or the command line); a list is an in-job sweep axis.  Types and ranges
    are checked by ``validate`` against the knob's declaration (``restirjax.knobs``), which names the key
    and the allowed range, not by OmegaConf.
    """
    from restirjax.knobs import registry

    tree: dict = {}
    for key in registry():
        parts = key.split(".")
        if len(parts) == 1:
            continue  # top-level knobs (``sampler``) are LadderConfig fields
        node = tree
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = None

    def make(name, node):
        fields = []
        for k, v in node.items():
            if v is None:
                fields.append((k, Any, field(default=None)))
            else:
                sub = make(f"{name}_{k}", v)
                fields.append((k, sub, field(default_factory=sub)))
        return dataclasses.make_dataclass(f"Knobs_{name}", fields)

    return {k: make(k, v) for k, v in tree.items()}


KNOB_GROUPS = _knob_groups()


@dataclass
class _LadderBase:
    """The ladder's typed root without the knob groups (``LadderConfig`` adds them)."""

    step: StepCfg = field(default_factory=StepCfg)
    scene: Any = MISSING  # a scene name or a list (the step sets its list; scene= overrides it)
    variant: Any = None  # None: the step's variants; a label (that variant) or an integrator name that is no label (its variants), or a list
    sampler: Any = None  # the vanilla NEE sampler of every variant that consumes it (a knob; a list sweeps)
    spp: Any = MISSING  # an int or a list of ints (xN = N accumulated 1-spp frames)
    seeds: int = 3  # number of seeds per cell: seed0 .. seed0 + seeds - 1
    seed0: int = 0
    warmup: int = 16
    res: int = 64
    width: Optional[int] = None  # default: res
    height: Optional[int] = None  # default: res
    accel: str = "auto"  # ray-query backend: auto | brute | bvh | embree
    bvh_compact: bool = True  # the JAX BVH compacts live rays as they finish (static; recorded, hashed)
    embree_threads: int = 0  # Embree query threads (0: min(2, cores); static; recorded, hashed)
    reference: ReferenceCfg = field(default_factory=ReferenceCfg)
    name: str = "${now:%Y-%m-%d_%H-%M-%S}"
    results_dir: str = "${oc.env:RESTIRJAX_RESULTS,results}"
    assets_dir: Optional[str] = None  # default: $RESTIRJAX_ASSETS
    proxy_fallback: bool = True  # asset scene missing -> its *_proxy, labelled "(proxy)"
    allow_partial: Optional[bool] = None  # None: the step's setting
    allow_nonfinite: Optional[bool] = None  # None: the step's setting
    force: bool = False  # re-render runs even if their records exist
    timing_mode: bool = False  # diagnostics out of the compiled graph (viscache.diagnostics=false) for timing rows
    budget_ms: Any = None  # a time budget per image (ms) or a list: each variant renders the frames that fill it
    budget_calib_frames: int = 16  # frames of the calibration pass that measures ms/frame for budget runs
    carries: bool = True  # read the carried knob values earlier steps decided (<results_dir>/carries.json)
    flip: bool = True
    progress: bool = True
    jax_cache: bool = True  # persistent compilation cache (helps launcher subprocesses)
    jax_cache_dir: Optional[str] = None  # default: <results_dir>/.jax_cache


def _with_knob_groups(base):
    """``base`` plus one field per knob group: the schema's knob section is generated from the registry."""
    fields = []
    for f in dataclasses.fields(base):
        dflt = field(default=f.default) if f.default is not dataclasses.MISSING else field(default_factory=f.default_factory)
        fields.append((f.name, f.type, dflt))
    fields += [(g, c, field(default_factory=c)) for g, c in KNOB_GROUPS.items()]
    return dataclasses.make_dataclass("LadderConfig", fields, module=__name__)


LadderConfig = _with_knob_groups(_LadderBase)


def register_configs() -> None:
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="ladder_schema", node=LadderConfig)
    # `step_${ladder_tag:${step.id}}` -> step_00 in the output dirs
    OmegaConf.register_new_resolver("ladder_tag", lambda x: f"{int(x):02d}", replace=True)


# ---------------------------------------------------------------------------------------------------
# Knobs: declared once in the renderer (restirjax.knobs); here only their ladder-side views

MAX_SPP = 1 << 20
MAX_SEEDS = 1000
MAX_WARMUP = 1 << 20
TABLE_KINDS = ("metrics", "delta", "ratio", "timing", "equal_time", "pareto", "parity", "cache", "identical",
               "optimum", "per_bounce")
TABLE_METRICS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip", "bias_pct", "ms_per_frame", "rays_traced_pct",
                 "shadow_rays_per_px", "rays_per_px", "mrays_per_s", "vc_traced_pct", "vc_collision_pct",
                 "vc_live_keys_mean", "vc_obs_per_key", "vc_halvings", "vc_flips", "pool_collisions", "pool_mb",
                 "state_mb", "cv_mb", "cv_drop_pct", "rpt_shift_fail_pct", "rpt_rc_pct", "energy_pct", "trunc_err_pct", "trunc_relmse", "trunc_bias_pct")
# pt's per-vertex columns are metrics too: ``<rate>_b<k>`` (runner.PT_BOUNCE_RATES, vertex x_{k+1})
PT_VERTEX_METRIC = re.compile(r"^(rays_per_px|shadow_rays_per_px|alive_pct|pool_hit_pct|cv_skip_pct)_b(\d|[1-5]\d|6[0-4])$")


def is_table_metric(m) -> bool:
    return m in TABLE_METRICS or (isinstance(m, str) and PT_VERTEX_METRIC.match(m) is not None)


def knob_registry():
    from restirjax.knobs import registry

    return registry()


def check_knob(key: str, value: Any, where: str = "") -> Any:
    """Validate one knob value against its declaration; returns it as a plain Python value."""
    from restirjax.knobs import PENDING_CHOICES

    k = knob_registry().get(key)
    if k is None:
        raise LadderConfigError(where + key, value, f"not a declared knob; known knobs: {', '.join(knob_registry())}")
    if isinstance(value, str) and value in PENDING_CHOICES.get(key, {}):
        return value  # a declared but pending choice: its variant lists itself as unavailable (ladder.steps)
    try:
        return k.check(value)
    except ValueError:
        raise LadderConfigError(where + key, value, k.allowed()) from None


def knob_values(cfg) -> dict[str, Any]:
    """The knobs set in ``cfg`` (dotted key -> plain value, or a list of values: a sweep axis); unset
    knobs (``None``) are left out: the run's integrator then uses its own default."""
    out = {}
    for key, k in knob_registry().items():
        v = OmegaConf.select(cfg, key)
        if v is None:
            continue
        v = OmegaConf.to_container(v) if isinstance(v, ListConfig) else v
        if k.kind == "subset" and isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v):
            v = "+".join(v)  # a subset knob's list is one value (a list of lists is its sweep)
        elif k.kind == "subset" and isinstance(v, (list, tuple)):
            v = ["+".join(x) if isinstance(x, (list, tuple)) else x for x in v]
        out[key] = list(v) if isinstance(v, (list, tuple)) else v
    return out


# ---------------------------------------------------------------------------------------------------
# Overrides: the users' `step=17` form


_STEP_RE = re.compile(r"^(~|\+|\+\+)?step=(.*)$")


def _step_name(tok: str) -> str:
    tok = tok.strip()
    if re.fullmatch(r"\d{1,3}", tok):
        return f"step_{int(tok):02d}"
    if re.fullmatch(r"step_\d{1,3}", tok):
        return f"step_{int(tok[5:]):02d}"
    return tok  # glob(...), choice(...), or a bad name: Hydra reports it


def normalize_overrides(overrides: list[str]) -> list[str]:
    """Rewrite ``step=17`` / ``step=00,01`` / ``step=[1,2]`` to the config-group form ``step=step_17``.

    Hydra would parse ``step=17`` as the int 17 and reject it as a group choice; the step is a
    config group whose options are ``configs/step/step_XX.yaml``.
    """
    out = []
    for o in overrides:
        m = _STEP_RE.match(o)
        if not m:
            out.append(o)
            continue
        prefix, val = m.group(1) or "", m.group(2)
        inner, wrap = val, None
        if val.startswith("[") and val.endswith("]"):
            inner, wrap = val[1:-1], "[]"
        if re.fullmatch(r"[\w, ]+", inner or "x"):
            names = ",".join(_step_name(t) for t in inner.split(","))
            val = f"[{names}]" if wrap else names
        out.append(f"{prefix}step={val}")
    return out


NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.,=+@-]{0,199}")


def check_output_names(name: Any = None, results_dir: Any = None) -> None:
    """``name`` is one folder under ``results_dir/step_XX`` (never a path); ``results_dir`` is a real folder
    (not empty, not the filesystem root).  Checked before Hydra creates any output folder."""
    if name is not None and (not isinstance(name, str) or not NAME_RE.fullmatch(name) or ".." in name):
        raise LadderConfigError("name", name, "a folder name: letters, digits and _ . , = + @ - (no '/', "
                                "no '..', not starting with '.' or '-')")
    if results_dir is not None:
        r = str(results_dir).strip()
        if not r or Path(r).expanduser().resolve() == Path(Path(r).anchor or "/"):
            raise LadderConfigError("results_dir", results_dir, "a folder path (not empty, not the filesystem root)")


def check_output_overrides(overrides: list[str]) -> None:
    """``check_output_names`` on the command line's ``name=`` / ``results_dir=`` values (every value of a
    ``-m`` comma list)."""
    for o in overrides:
        m = re.match(r"^(?:\+\+|\+)?(name|results_dir)=(.*)$", o)
        if not m:
            continue
        key, val = m.groups()
        vals = val.split(",") if key == "name" else [val]
        for v in vals:
            check_output_names(**{key: v.strip().strip("'\"")})


def has_override(overrides: list[str], key: str) -> bool:
    return any(re.match(rf"^(\+\+|\+)?{re.escape(key)}=", o) for o in overrides)


# ---------------------------------------------------------------------------------------------------
# Plain views of a config


def as_list(x) -> list:
    if x is None:
        return []
    if isinstance(x, (ListConfig, list, tuple)):
        return list(x)
    return [x]


def step_tag(step_id: int) -> str:
    return f"{int(step_id):02d}"


def resolution(cfg) -> tuple[int, int]:
    w = cfg.width if cfg.width is not None else cfg.res
    h = cfg.height if cfg.height is not None else cfg.res
    return w, h


def _check_int(key, v, lo, hi):
    if isinstance(v, bool) or not isinstance(v, int) or not (lo <= v <= hi):
        raise LadderConfigError(key, v, f"an integer in [{lo}, {hi}]")
    return v


def validate(cfg: DictConfig) -> None:
    """Check the whole config before any rendering; raise ``LadderConfigError`` on the first problem.

    Availability (implemented or not) is not an error here: see ``ladder.steps.availability``.
    """
    from restirjax.accel import BACKENDS
    from restirjax.render import MAX_RESOLUTION
    from restirjax.scene import SCENE_NAMES

    check_output_names(cfg.name, cfg.results_dir)
    check_unknown_keys(cfg)
    scenes = as_list(cfg.scene)
    if not scenes:
        raise LadderConfigError("scene", cfg.scene, f"a scene name or a non-empty list of: {', '.join(SCENE_NAMES)}")
    for s in scenes:
        if s not in SCENE_NAMES:
            raise LadderConfigError("scene", s, f"one of {', '.join(SCENE_NAMES)}")
    spps = as_list(cfg.spp)
    if not spps:
        raise LadderConfigError("spp", cfg.spp, f"an integer or a non-empty list of integers in [1, {MAX_SPP}]")
    for v in spps:
        _check_int("spp", v, 1, MAX_SPP)
    _check_int("seeds", cfg.seeds, 1, MAX_SEEDS)
    _check_int("seed0", cfg.seed0, 0, 2**32 - 1 - cfg.seeds)
    _check_int("warmup", cfg.warmup, 0, MAX_WARMUP)
    check_budgets(cfg)
    _check_int("res", cfg.res, 1, MAX_RESOLUTION)
    for k in ("width", "height"):
        if cfg[k] is not None:
            _check_int(k, cfg[k], 1, MAX_RESOLUTION)
    _check_int("reference.spp", cfg.reference.spp, 1, 1 << 24)
    _check_int("reference.truncation_b", cfg.reference.get("truncation_b", -1), -1, 64)
    if cfg.reference.sampler not in KNOWN_SAMPLERS:
        raise LadderConfigError("reference.sampler", cfg.reference.sampler, f"one of {list(KNOWN_SAMPLERS)}")
    if cfg.accel not in BACKENDS:
        raise LadderConfigError("accel", cfg.accel, f"one of {list(BACKENDS)}")
    if not isinstance(cfg.bvh_compact, bool):
        raise LadderConfigError("bvh_compact", cfg.bvh_compact, "true or false")
    _check_int("embree_threads", cfg.embree_threads, 0, 256)
    # knobs: every set knob (a scalar, or a non-empty list: a sweep axis) against its declaration
    for key, val in knob_values(cfg).items():
        vals = val if isinstance(val, list) else [val]
        if not vals:
            raise LadderConfigError(key, val, "a value or a non-empty list of values")
        for x in vals:
            check_knob(key, x)
    # the step
    st = cfg.step
    labels = []
    for i, v in enumerate(st.variants):
        where = f"step.variants[{i}]"
        if v.integrator not in KNOWN_INTEGRATORS:
            raise LadderConfigError(f"{where}.integrator", v.integrator, f"one of {list(KNOWN_INTEGRATORS)}")
        if v.sampler is not None:
            check_knob("sampler", v.sampler, where=f"{where}.")
        for f_ in v.features:
            if f_ not in KNOWN_FEATURES:
                raise LadderConfigError(f"{where}.features", f_, f"a list of {list(KNOWN_FEATURES)}")
        for key, val in v.params.items():
            check_knob(key, OmegaConf.to_container(val) if isinstance(val, ListConfig) else val,
                       where=f"{where}.params.")
        if v.label in labels:
            raise LadderConfigError(f"{where}.label", v.label, "unique labels within a step")
        labels.append(v.label)
    if not labels:
        raise LadderConfigError("step.variants", [], "a non-empty list of variants")
    if st.baseline != "reference" and st.baseline not in labels:
        raise LadderConfigError("step.baseline", st.baseline, f"'reference' or one of the step's variants {labels}")
    for key, vals in st.sweep.items():
        vals = as_list(vals)
        if not vals:
            raise LadderConfigError(f"step.sweep.{key}", vals, "a non-empty list of values")
        for val in vals:
            check_knob(key, val, where="step.sweep.")
    from .carries import CarryError, check_rules

    try:
        check_rules(st)
    except CarryError as e:
        raise LadderConfigError("step.carry_rules", "", str(e)) from None
    for k in st.tables.kinds:
        if k not in TABLE_KINDS:
            raise LadderConfigError("step.tables.kinds", k, f"a list of {list(TABLE_KINDS)}")
    for grp in ("delta_metrics", "ratio_metrics"):
        for m in st.tables[grp]:
            if not is_table_metric(m):
                raise LadderConfigError(f"step.tables.{grp}", m, f"a list of {list(TABLE_METRICS)} or pt's per-vertex "
                                        f"<rate>_b<k> (rate rays_per_px | shadow_rays_per_px | alive_pct | "
                                        f"pool_hit_pct, k in [0, 64])")
    if st.tables.equal_time_metric not in TABLE_METRICS:
        raise LadderConfigError("step.tables.equal_time_metric", st.tables.equal_time_metric,
                                f"one of {list(TABLE_METRICS)}")
    # the variant filter must name something the step has
    for name in as_list(cfg.variant):
        if not any(name in (v.label, v.integrator) for v in st.variants):
            known = sorted(set(labels) | {v.integrator for v in st.variants})
            raise LadderConfigError("variant", name, f"a label or integrator of step {st.id}: {known}")


def _unknown_keys(node, schema, prefix: str = "") -> list[tuple[str, Any]]:
    """Keys of ``node`` that the typed schema does not declare (``+key=value`` adds them past Hydra's struct
    check); open dicts of the schema (``step.sweep``, ``step.carry_rules``, a variant's ``params``) hold any key."""
    out = []
    if not isinstance(node, DictConfig) or not isinstance(schema, DictConfig):
        return out
    if OmegaConf.get_type(schema) in (dict, None):
        return out  # an open dict: its keys are data
    declared = set(schema.keys())  # (``k in schema`` is False for a declared key whose default is MISSING)
    for k in node.keys():
        if k not in declared:
            out.append((prefix + str(k), OmegaConf.select(node, str(k), throw_on_missing=False)))
        elif prefix + str(k) == "step.variants" and isinstance(node._get_node(k), ListConfig):
            vschema = OmegaConf.structured(VariantCfg)
            for i, v in enumerate(node._get_node(k)):
                out += _unknown_keys(v, vschema, f"step.variants[{i}].")
        else:
            out += _unknown_keys(node._get_node(k), schema._get_node(k), f"{prefix}{k}.")
    return out


def check_unknown_keys(cfg) -> None:
    """A key no part of the ladder reads is an error, never silently ignored (a row must say what rendered)."""
    unknown = _unknown_keys(cfg, OmegaConf.structured(LadderConfig))
    for key, val in unknown:
        if key.split(".", 1)[0] in KNOB_GROUPS:
            known = ", ".join(k for k in knob_registry() if k.split(".", 1)[0] == key.split(".", 1)[0])
            raise LadderConfigError(key, val, f"not a declared knob; declared {key.split('.', 1)[0]}.* knobs: {known}")
        raise LadderConfigError(key, val, "not a ladder config key (see `ladder.config.LadderConfig` and "
                                          "results/README.md)")


def budgets(cfg) -> list[float]:
    """The job's time budgets in ms (``budget_ms``: none, one, or a list), validated."""
    return [float(b) for b in as_list(cfg.get("budget_ms", None))]


def check_budgets(cfg) -> None:
    from .budget import MAX_BUDGET_MS

    allowed = f"a number of milliseconds in (0, {MAX_BUDGET_MS:g}] or a non-empty list of them"
    raw = cfg.get("budget_ms", None)
    if raw is None:
        return
    vals = as_list(raw)
    if not vals:
        raise LadderConfigError("budget_ms", raw, allowed)
    for b in vals:
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not math.isfinite(b) or not 0 < b <= MAX_BUDGET_MS:
            raise LadderConfigError("budget_ms", b, allowed)
    _check_int("budget_calib_frames", cfg.budget_calib_frames, 1, 1 << 16)


# ---------------------------------------------------------------------------------------------------
# One planned run and the boundary into the renderer


@dataclass(frozen=True)
class RunSpec:
    """One render: plain, hashable Python values only."""

    scene: str  # the scene asked for (a matrix name)
    scene_used: str  # the scene rendered (a *_proxy when the asset is absent)
    variant: str  # the step's label
    integrator: str
    sampler: str  # the light sampler the run used (vanilla: its NEE sampler; ReSTIR: its local-light sampling)
    features: tuple
    width: int
    height: int
    spp: int
    seed: int
    warmup: int
    accel: str
    applied: tuple  # ((dotted key, value), ...) the knobs set for this run (what ``to_runtime`` applies)
    knobs: tuple  # ((dotted key, value), ...) the effective value of every knob the integrator consumes
    bvh_compact: bool = True
    embree_threads: int = 0
    static: str = ""  # repr of the RenderConfig (every static field, capacities included): part of the run key
    budget_ms: float = 0.0  # > 0: a budget run (spp is 0 until its calibration sets the frames that fill it)

    def knob_dict(self) -> dict[str, Any]:
        return dict(self.knobs)


def to_runtime(run: RunSpec):
    """``(RenderConfig static, Params traced)`` for one run: its set knobs on top of its integrator's
    preset, through the renderer's one boundary (``restirjax.knobs.configure``)."""
    from restirjax.knobs import KnobError, configure

    try:
        c = configure(run.integrator, dict(run.applied), run.width, run.height, run.seed, features=run.features)
    except KnobError as e:
        raise LadderConfigError(e.key, e.value, e.allowed) from None
    return c.cfg, c.params


def sampler_used(rc) -> str:
    """What a row's ``sampler`` column says: the light sampler that ran."""
    if rc.restir is None:
        return rc.sampler
    return "presampled_tiles(pdf_mipmap)" if rc.restir.presampled_tiles else rc.restir.local_sampler
