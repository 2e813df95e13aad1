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
    integrator: str = "vanilla"  # vanilla | rtxdi_falcor | rtxdi_library | restir_2d | restir_3d | pt
    sampler: Optional[str] = "power"  # emissive sampler: uniform | power | light_bvh | pdf_mipmap
    features: List[str] = field(default_factory=list)  # e.g. [viscache]
    params: Dict[str, Any] = field(default_factory=dict)  # dotted knob -> value, for this variant only
    note: str = ""


@dataclass
class TablesCfg:
    kinds: List[str] = field(default_factory=lambda: ["metrics", "timing", "equal_time"])
    delta_metrics: List[str] = field(default_factory=lambda: ["err_pct", "art5", "rmse"])
    ratio_metrics: List[str] = field(default_factory=lambda: ["rays_traced_pct"])
    equal_time_metric: str = "err_pct"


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
    allow_partial: bool = True  # run the implemented subset (tables.md lists what was skipped)
    allow_nonfinite: bool = False


@dataclass
class ReferenceCfg:
    spp: int = 1024
    sampler: str = "power"


@dataclass
class ViscacheCfg:
    ct: float = 2.0  # trust count before a cell may skip shadow rays (step 12 decides)
    vt: float = 0.1  # visibility-variance threshold in [0, 1] (step 12/13 decide)
    decay_period: int = 64  # frames
    accel_decay_disagree: float = 0.0  # half-decay on disagreement (seed: broken, default off)
    wilson: bool = False  # two-tier Wilson-interval ct (step 18)


@dataclass
class PoolCfg:
    slots_per_cell: int = 128  # WS_CELL_POOL_N (static capacity)
    k_pre: int = 32  # wsInitialCandidates
    k_pool: int = 16  # wsCellPoolDrawK (<= slots_per_cell)
    m_cap: int = 5  # wsMCap
    prepass_sampler: str = "pdf_mipmap"
    read_convention: str = "reader_eval"  # conv_a | conv_b_writer_pdf | reader_eval
    bayer_n: int = 4  # N x N Bayer subframes
    prepass: bool = False
    footprint_px: float = 16.0  # restir_3d cell size in pixels at the shading point (0 disables the pool)
    fresh: bool = True  # false: pool-only (no fresh K-RIS merged; the notebook's PoolOnly failure)
    insert: str = "overwrite"  # overwrite | bitterli_ris (Bitterli RIS at insert with the writer's p_hat)


@dataclass
class SpatialCfg:
    radius: float = 30.0  # pixels
    samples: int = 1
    iterations: int = 1


@dataclass
class RestirCfg:
    bias_correction: str = "basic"  # off | basic | pairwise | raytraced
    m_cap: int = 20  # maxHistoryLength
    boiling_filter: float = 0.0
    spatial: SpatialCfg = field(default_factory=SpatialCfg)


@dataclass
class MainCfg:
    sampler: str = "light_bvh"  # main-pass emissive sampler of the restir variants


@dataclass
class PtCfg:
    bounces: int = 0


@dataclass
class LadderConfig:
    step: StepCfg = field(default_factory=StepCfg)
    scene: Any = MISSING  # a scene name or a list (the step sets its list; scene= overrides it)
    variant: Any = None  # None: the step's variants; a label/integrator name or a list filters them
    sampler: Optional[str] = None  # overrides every variant's sampler
    spp: Any = MISSING  # an int or a list of ints (xN = N accumulated 1-spp frames)
    seeds: int = 3  # number of seeds per cell: seed0 .. seed0 + seeds - 1
    seed0: int = 0
    warmup: int = 16
    res: int = 64
    width: Optional[int] = None  # default: res
    height: Optional[int] = None  # default: res
    accel: str = "auto"
    reference: ReferenceCfg = field(default_factory=ReferenceCfg)
    viscache: ViscacheCfg = field(default_factory=ViscacheCfg)
    pool: PoolCfg = field(default_factory=PoolCfg)
    restir: RestirCfg = field(default_factory=RestirCfg)
    main: MainCfg = field(default_factory=MainCfg)
    pt: PtCfg = field(default_factory=PtCfg)
    name: str = "${now:%Y-%m-%d_%H-%M-%S}"
    results_dir: str = "${oc.env:RESTIRJAX_RESULTS,results}"
    assets_dir: Optional[str] = None  # default: $RESTIRJAX_ASSETS
    proxy_fallback: bool = True  # asset scene missing -> its *_proxy, labelled "(proxy)"
    allow_partial: Optional[bool] = None  # None: the step's setting
    allow_nonfinite: Optional[bool] = None  # None: the step's setting
    force: bool = False  # re-render runs even if their records exist
    flip: bool = True
    progress: bool = True
    jax_cache: bool = True  # persistent compilation cache (helps launcher subprocesses)
    jax_cache_dir: Optional[str] = None  # default: <results_dir>/.jax_cache


def register_configs() -> None:
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="ladder_schema", node=LadderConfig)
    # `step_${ladder_tag:${step.id}}` -> step_00 in the output dirs
    OmegaConf.register_new_resolver("ladder_tag", lambda x: f"{int(x):02d}", replace=True)


# ---------------------------------------------------------------------------------------------------
# Knob table: type, range, traced/static


@dataclass(frozen=True)
class Knob:
    kind: str  # int | float | bool | choice
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple = ()
    traced: bool = True

    def allowed(self) -> str:
        if self.kind == "choice":
            return f"one of {list(self.choices)}"
        if self.kind == "bool":
            return "true or false"
        return f"{'an integer' if self.kind == 'int' else 'a number'} in [{_num(self.lo)}, {_num(self.hi)}]"


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


BIAS_MODES = ("off", "basic", "pairwise", "raytraced")
READ_CONVENTIONS = ("conv_a", "conv_b_writer_pdf", "reader_eval")

KNOBS: dict[str, Knob] = {
    "viscache.ct": Knob("float", 0.0, 1e9),
    "viscache.vt": Knob("float", 0.0, 1.0),
    "viscache.decay_period": Knob("int", 1, 1 << 20),
    "viscache.accel_decay_disagree": Knob("float", 0.0, 1.0),
    "viscache.wilson": Knob("bool", traced=False),
    "pool.slots_per_cell": Knob("int", 1, 4096, traced=False),
    "pool.k_pre": Knob("int", 1, 1024),
    "pool.k_pool": Knob("int", 1, 4096),
    "pool.m_cap": Knob("int", 1, 10**6),
    "pool.prepass_sampler": Knob("choice", choices=KNOWN_SAMPLERS, traced=False),
    "pool.read_convention": Knob("choice", choices=READ_CONVENTIONS, traced=False),
    "pool.bayer_n": Knob("int", 1, 16, traced=False),
    "pool.footprint_px": Knob("float", 0.0, 1e4),
    "pool.prepass": Knob("bool", traced=False),
    "pool.fresh": Knob("bool", traced=False),
    "pool.insert": Knob("choice", choices=("overwrite", "bitterli_ris"), traced=False),
    "restir.bias_correction": Knob("choice", choices=BIAS_MODES, traced=False),
    "restir.m_cap": Knob("int", 1, 10**6),
    "restir.boiling_filter": Knob("float", 0.0, 1.0),
    "restir.spatial.radius": Knob("float", 0.0, 1e4),
    "restir.spatial.samples": Knob("int", 0, 64),
    "restir.spatial.iterations": Knob("int", 0, 16, traced=False),
    "main.sampler": Knob("choice", choices=KNOWN_SAMPLERS, traced=False),
    "pt.bounces": Knob("int", 0, 64, traced=False),
}
TRACED_KNOBS = tuple(k for k, v in KNOBS.items() if v.traced)

MAX_SPP = 1 << 20
MAX_SEEDS = 1000
MAX_WARMUP = 1 << 20
TABLE_KINDS = ("metrics", "delta", "ratio", "timing", "equal_time", "parity")
TABLE_METRICS = ("err_pct", "art5", "rmse", "relmse", "psnr", "flip", "bias_pct", "ms_per_frame", "rays_traced_pct",
                 "shadow_rays_per_px", "rays_per_px", "mrays_per_s")


def check_knob(key: str, value: Any) -> Any:
    """Validate one knob value against ``KNOBS``; returns it as a plain Python value."""
    k = KNOBS.get(key)
    if k is None:
        raise LadderConfigError(key, value, f"not a declared knob; known knobs: {', '.join(KNOBS)}")
    if k.kind == "choice":
        if value not in k.choices:
            raise LadderConfigError(key, value, k.allowed())
        return value
    if k.kind == "bool":
        if not isinstance(value, bool):
            raise LadderConfigError(key, value, k.allowed())
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LadderConfigError(key, value, k.allowed())
    if k.kind == "int" and not float(value).is_integer():
        raise LadderConfigError(key, value, k.allowed())
    if not (math.isfinite(float(value)) and k.lo <= value <= k.hi):
        raise LadderConfigError(key, value, k.allowed())
    return int(value) if k.kind == "int" else float(value)


def knob_values(cfg) -> dict[str, Any]:
    """Every declared knob's value in ``cfg`` (dotted key -> plain value)."""
    return {key: OmegaConf.select(cfg, key) for key in KNOBS}


def knob_defaults() -> dict[str, Any]:
    """The schema's default (the canonical carry) of every declared knob."""
    base = OmegaConf.structured(LadderConfig)
    return {key: OmegaConf.select(base, key) for key in KNOBS}


def check_knob_set(knobs: dict[str, Any], where: str = "") -> None:
    """Cross-knob rules (e.g. the pool cannot be smaller than the number of draws from it)."""
    kp, n = knobs.get("pool.k_pool"), knobs.get("pool.slots_per_cell")
    if kp is not None and n is not None and kp > n:
        raise LadderConfigError(f"{where}pool.k_pool", kp, f"an integer in [1, pool.slots_per_cell={n}]")
    kpre = knobs.get("pool.k_pre")
    if kpre is not None and n is not None and kpre > 8 * n:  # pre-pass candidates per slot, sanity cap
        raise LadderConfigError(f"{where}pool.k_pre", kpre, f"an integer in [1, 8·pool.slots_per_cell={8 * n}]")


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
    _check_int("res", cfg.res, 1, MAX_RESOLUTION)
    for k in ("width", "height"):
        if cfg[k] is not None:
            _check_int(k, cfg[k], 1, MAX_RESOLUTION)
    _check_int("reference.spp", cfg.reference.spp, 1, 1 << 24)
    if cfg.reference.sampler not in KNOWN_SAMPLERS:
        raise LadderConfigError("reference.sampler", cfg.reference.sampler, f"one of {list(KNOWN_SAMPLERS)}")
    if cfg.accel not in BACKENDS:
        raise LadderConfigError("accel", cfg.accel, f"one of {list(BACKENDS)}")
    if cfg.sampler is not None and cfg.sampler not in KNOWN_SAMPLERS:
        raise LadderConfigError("sampler", cfg.sampler, f"one of {list(KNOWN_SAMPLERS)}")
    # knobs: every declared knob and the cross rules
    knobs = {key: check_knob(key, val) for key, val in knob_values(cfg).items()}
    check_knob_set(knobs)
    # the step
    st = cfg.step
    labels = []
    for i, v in enumerate(st.variants):
        where = f"step.variants[{i}]"
        if v.integrator not in KNOWN_INTEGRATORS:
            raise LadderConfigError(f"{where}.integrator", v.integrator, f"one of {list(KNOWN_INTEGRATORS)}")
        if v.sampler is not None and v.sampler not in KNOWN_SAMPLERS:
            raise LadderConfigError(f"{where}.sampler", v.sampler, f"one of {list(KNOWN_SAMPLERS)}")
        for f_ in v.features:
            if f_ not in KNOWN_FEATURES:
                raise LadderConfigError(f"{where}.features", f_, f"a list of {list(KNOWN_FEATURES)}")
        vk = dict(knobs)
        for key, val in v.params.items():
            vk[key] = check_knob(key, val)
        check_knob_set(vk, where=f"{where}.params.")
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
            check_knob(key, val)
    for k in st.tables.kinds:
        if k not in TABLE_KINDS:
            raise LadderConfigError("step.tables.kinds", k, f"a list of {list(TABLE_KINDS)}")
    for grp in ("delta_metrics", "ratio_metrics"):
        for m in st.tables[grp]:
            if m not in TABLE_METRICS:
                raise LadderConfigError(f"step.tables.{grp}", m, f"a list of {list(TABLE_METRICS)}")
    if st.tables.equal_time_metric not in TABLE_METRICS:
        raise LadderConfigError("step.tables.equal_time_metric", st.tables.equal_time_metric,
                                f"one of {list(TABLE_METRICS)}")
    # the variant filter must name something the step has
    for name in as_list(cfg.variant):
        if not any(name in (v.label, v.integrator) for v in st.variants):
            known = sorted(set(labels) | {v.integrator for v in st.variants})
            raise LadderConfigError("variant", name, f"a label or integrator of step {st.id}: {known}")


# ---------------------------------------------------------------------------------------------------
# One planned run and the boundary into the renderer


@dataclass(frozen=True)
class RunSpec:
    """One render: plain, hashable Python values only."""

    scene: str  # the scene asked for (a matrix name)
    scene_used: str  # the scene rendered (a *_proxy when the asset is absent)
    variant: str  # the step's label
    integrator: str
    sampler: str
    features: tuple
    width: int
    height: int
    spp: int
    seed: int
    warmup: int
    accel: str
    knobs: tuple  # ((dotted key, value), ...) sorted
    # Knobs set on purpose for this run (variant params, the step's sweep, or a value that differs from
    # the carry default): the only ones that override an RTXDI preset's own values.
    explicit: tuple = ()

    def knob_dict(self) -> dict[str, Any]:
        return dict(self.knobs)


def _restir_runtime(run: RunSpec):
    """RenderConfig + Params of an RTXDI preset run: the preset's values, explicit knobs on top."""
    from restirjax.render import RenderConfig, make_params
    from restirjax.restir.config import PRESETS

    st, _ = PRESETS[run.integrator]
    k = run.knob_dict()
    ex = set(run.explicit)
    knobs: dict[str, Any] = {}
    if st.pool:
        # The cell-pool variants' defaults are the ladder's carries: every pool/restir knob applies.
        ex = ex | {"restir.bias_correction", "restir.spatial.radius", "restir.spatial.samples",
                   "restir.spatial.iterations"}
        st = dataclasses.replace(st, slots_per_cell=int(k["pool.slots_per_cell"]), bayer_n=int(k["pool.bayer_n"]),
                                 read_convention=k["pool.read_convention"],
                                 local_sampler=k["main.sampler"],
                                 max_k_pool=max(st.max_k_pool, int(k["pool.k_pool"])),
                                 prepass=bool(k["pool.prepass"]), prepass_sampler=k["pool.prepass_sampler"],
                                 max_k_pre=max(st.max_k_pre, int(k["pool.k_pre"])),
                                 fresh=bool(k["pool.fresh"]), insert=k["pool.insert"])
        knobs["k_pool"] = int(k["pool.k_pool"])
        if st.prepass:
            knobs["k_pre"] = int(k["pool.k_pre"])
        knobs["m_cap"] = float(k["pool.m_cap"])
        if st.cell_space == "world":
            knobs["footprint_px"] = float(k["pool.footprint_px"])
    if "restir.bias_correction" in ex:
        mode = k["restir.bias_correction"]
        st = dataclasses.replace(st, bias_spatial=mode, bias_temporal="basic" if mode == "pairwise" else mode)
    for key, name in ((("pool.m_cap" if st.pool else "restir.m_cap"), "m_cap"), ("restir.boiling_filter", "boiling_strength"),
                      ("restir.spatial.radius", "spatial_radius"), ("restir.spatial.samples", "spatial_samples"),
                      ("restir.spatial.iterations", "spatial_iterations")):
        if key in ex:
            knobs[name] = k[key]
    if knobs.get("spatial_samples", 0) > st.max_spatial_samples:
        st = dataclasses.replace(st, max_spatial_samples=int(knobs["spatial_samples"]))
    if knobs.get("spatial_iterations", 0) > st.max_spatial_iterations:
        st = dataclasses.replace(st, max_spatial_iterations=int(knobs["spatial_iterations"]))
    rc = RenderConfig(variant=run.integrator, sampler=run.sampler, width=int(run.width), height=int(run.height),
                      restir=st)
    return rc, make_params(int(run.seed), rc, **knobs)


def to_runtime(run: RunSpec):
    """``(RenderConfig static, Params traced)`` for one run.

    Traced knobs reach ``Params`` when it has a field of that name (``viscache.vt`` ->
    ``viscache_vt``); knobs the renderer does not know yet are accepted and recorded, not passed.
    """
    import jax.numpy as jnp

    from restirjax.render import Params, RenderConfig, make_params
    from restirjax.restir.config import PRESETS

    if run.integrator in PRESETS:
        return _restir_runtime(run)
    rc = RenderConfig(variant=run.integrator, sampler=run.sampler, width=int(run.width), height=int(run.height))
    params = make_params(int(run.seed))
    fields = {f.name: f for f in dataclasses.fields(Params)}
    changes = {}
    for key, val in run.knobs:
        fname = key.replace(".", "_")
        if KNOBS[key].traced and fname in fields:
            dtype = jnp.int32 if KNOBS[key].kind == "int" else jnp.float32
            changes[fname] = jnp.asarray(val, dtype=dtype)
    if changes:
        params = params.replace(**changes)
    return rc, params
