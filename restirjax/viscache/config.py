"""Visibility-cache configuration: the static structure (``VisCacheStatic``) and the traced knobs
(``VisCacheParams``), declared as knobs (``restirjax/knobs.py``; spec: ``../shared/docs/viscache.md`` §2).

A variant gets the cache only with the ladder feature ``features: [viscache]`` (``configure(...,
features=("viscache",))``); without it ``RenderConfig.viscache`` is None and no ``viscache.*`` knob is
consumed.  ``viscache.mode=off`` with the feature keeps the cache out of the compiled frame (only the
mode knob is consumed, so such a row says ``off`` and nothing else).
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from ..knobs import knob, traced_fields
from ..types import pytree_dataclass

MODES = ("off", "skip", "cv_rr")
STAGES = ("nee", "candidate", "final", "bias")  # the stage index is its position (RNG, counters)
WRITERS = ("all", "bayer")
SKIP_VALUES = ("mean", "binary")
DEFAULT_STAGES = {"skip": ("nee", "candidate", "final"), "cv_rr": ("nee", "final"), "off": ()}
CV_STAGES = ("nee", "final")  # the stages whose visibility enters the estimate linearly (§1.1)
MAX_CAPACITY_LOG2 = 26
MAX_VERTICES = 64  # vertices k per stage (RNG stream layout: stage * MAX_VERTICES + k)
VIS_SECONDARY = ("off", "read", "readwrite")  # pt.vis_secondary (pathtracing.md §3.2)
# The integrators that host the cache (pt: at every path vertex, gated by pt.vis_secondary; bdpt: its connections'
# shadow rays, stage nee, keyed by the camera vertex's cell and the light vertex's bucket).
HOSTS = ("vanilla", "rtxdi_falcor", "rtxdi_library", "restir_2d", "restir_3d", "pt", "bdpt")


class VisCacheConfigError(ValueError):
    """A bad visibility-cache setting; names the key, the value and what is allowed."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is not allowed: {allowed}")


def _on(vc) -> bool:
    return vc.mode != "off"


def _skip(vc) -> bool:
    return vc.mode == "skip"


def _cv(vc) -> bool:
    return vc.mode == "cv_rr"


def _band_vt(vc) -> bool:
    return vc.mode != "off" and not vc.wilson


def _band_wilson(vc) -> bool:
    return vc.mode != "off" and vc.wilson


def _secondary(vc) -> bool:
    return vc.mode != "off" and vc.vis_secondary != "off"


def _gates(vc) -> bool:
    return vc.mode != "off" and vc.gate_stats


def canonical_stages(value) -> tuple:
    """A stage list (list / tuple, or ``nee+final`` / ``nee,final``) as a tuple in ``STAGES`` order."""
    if isinstance(value, str):
        value = [s for s in value.replace("+", ",").split(",") if s.strip()]
    value = [str(s).strip() for s in value]
    bad = [s for s in value if s not in STAGES]
    if bad or not value or len(set(value)) != len(value):
        raise VisCacheConfigError("viscache.stages", list(value), f"a non-empty list of {list(STAGES)}")
    return tuple(s for s in STAGES if s in value)


@dataclasses.dataclass(frozen=True)
class VisCacheStatic:
    """Static visibility-cache structure (changing a field recompiles ``frame``)."""

    mode: str = knob("skip", "viscache.mode", "choice", choices=MODES, used_by=HOSTS,
                     doc="estimator: off, skip (biased), cv_rr (cached mean as control variate + Russian roulette; unbiased)")
    stages: tuple | None = knob(None, "viscache.stages", "subset", choices=STAGES, used_by=HOSTS, when=_on,
                                when_doc="viscache.mode!=off",
                                doc="stages the cache answers (unset: skip: nee+candidate+final; cv_rr: nee+final)")
    capacity: int = knob(0, "viscache.capacity", "int", 0, 1 << MAX_CAPACITY_LOG2, pow2=True, used_by=HOSTS,
                         when=_on, when_doc="viscache.mode!=off", doc="table slots (0: auto, 16 per receiver cell)")
    bucket_slots: int = knob(4, "viscache.bucket_slots", "int", 1, 32, used_by=HOSTS, when=_on,
                             when_doc="viscache.mode!=off", doc="linear-probe length J")
    gate_stats: bool = knob(True, "viscache.gate_stats", "bool", used_by=HOSTS, when=_on,
                            when_doc="viscache.mode!=off", doc="allocate U, Y, S1, N1 (the cwf and posb_quant gates)")
    normal_addr: bool = knob(False, "viscache.normal_addr", "bool", used_by=HOSTS, when=_on,
                             when_doc="viscache.mode!=off", doc="normal octant in the receiver key")
    writers: str = knob("all", "viscache.writers", "choice", choices=WRITERS, used_by=HOSTS, when=_on,
                        when_doc="viscache.mode!=off", doc="lanes that update the table (bayer: this frame's Bayer phase)")
    skip_value: str = knob("mean", "viscache.skip_value", "choice", choices=SKIP_VALUES, used_by=HOSTS, when=_skip,
                           when_doc="viscache.mode=skip", doc="value of a skipped nee/final query")
    wilson: bool = knob(False, "viscache.wilson", "bool", used_by=HOSTS, when=_on, when_doc="viscache.mode!=off",
                        doc="two-tier Wilson band instead of vt / se")
    diagnostics: bool = knob(True, "viscache.diagnostics", "bool", used_by=HOSTS, when=_on,
                             when_doc="viscache.mode!=off",
                             doc="per-pixel AOVs, the mixed-key margin, vc_flips (false: out of the compiled graph)")
    # pt's gating of the cache at x_j, j >= 2.  Declared here, not on PTStatic, so that it is consumed only by
    # a pt variant *with* the cache (a knob's ``when`` sees its owner's static config: here VisCacheStatic).
    vis_secondary: str = knob("readwrite", "pt.vis_secondary", "choice", choices=VIS_SECONDARY, used_by=("pt",),
                              when=_on, when_doc="viscache.mode!=off",
                              doc="the cache at path vertices x_j, j >= 2 (pathtracing.md §3.2): off (they always "
                                  "trace; cache at x_1 only) | read (answered, their traced rays do not train it) | "
                                  "readwrite (answered and recorded, every vertex's records in the frame's one update)")

    def __post_init__(self):
        if self.mode not in MODES:
            raise VisCacheConfigError("viscache.mode", self.mode, f"one of {list(MODES)}")
        st = DEFAULT_STAGES[self.mode] if self.stages is None else canonical_stages(self.stages)
        object.__setattr__(self, "stages", st)
        if self.mode == "cv_rr":
            bad = [s for s in st if s not in CV_STAGES]
            if bad:
                raise VisCacheConfigError(
                    "viscache.stages", list(st), f"with viscache.mode=cv_rr, a subset of {list(CV_STAGES)} (candidate "
                    f"discards and ray-traced MIS weights are nonlinear in V: {bad} can only be answered by skip)")
        c = self.capacity
        if not (isinstance(c, int) and (c == 0 or (1 <= c <= 1 << MAX_CAPACITY_LOG2 and c & (c - 1) == 0))):
            raise VisCacheConfigError("viscache.capacity", c, "0 (auto) or a power of two in [1, 2**26]")
        if self.vis_secondary not in VIS_SECONDARY:
            raise VisCacheConfigError("pt.vis_secondary", self.vis_secondary, f"one of {list(VIS_SECONDARY)}")
        if not (isinstance(self.bucket_slots, int) and 1 <= self.bucket_slots <= 32):
            raise VisCacheConfigError("viscache.bucket_slots", self.bucket_slots, "an integer in [1, 32]")

    @property
    def on(self) -> bool:
        return self.mode != "off"

    def answers(self, stage: str) -> bool:
        return self.on and stage in self.stages


def auto_capacity(width: int, height: int, footprint_px: float = 4.0) -> int:
    """C = clip(next_pow2(16 * ceil(W / fp) * ceil(H / fp)), 2**16, 2**23) (spec §6; fp = the default 4 px:
    the footprint is traced, the capacity static).  1920 x 1080: 2**21."""
    cells = math.ceil(width / footprint_px) * math.ceil(height / footprint_px)
    c = 1 << max(int(16 * cells - 1).bit_length(), 0)
    return int(min(max(c, 1 << 16), 1 << 23))


def capacity_of(vc: VisCacheStatic, width: int, height: int) -> int:
    return vc.capacity or auto_capacity(width, height)


@pytree_dataclass
class VisCacheParams:
    """Traced visibility-cache knobs (a sweep over any of them never recompiles)."""

    footprint_px: jax.Array = knob(4.0, "viscache.footprint_px", "float", 1e-3, 1e4, used_by=HOSTS, when=_on,
                                   when_doc="viscache.mode!=off", doc="receiver cell size in pixels ('cell4x4')")
    light_angle: jax.Array = knob(0.0625, "viscache.light_angle", "float", 1e-6, math.pi, used_by=HOSTS, when=_on,
                                  when_doc="viscache.mode!=off", doc="light-bucket angular size (rad)")
    env_bins: jax.Array = knob(16, "viscache.env_bins", "int", 1, 1024, used_by=HOSTS, when=_on,
                               when_doc="viscache.mode!=off", doc="octahedral sky bins per side")
    pt_level_offset: jax.Array = knob(0, "viscache.pt_level_offset", "int", 0, 8, used_by=("pt",), when=_secondary,
                                      when_doc="pt.vis_secondary!=off",
                                      doc="extra receiver levels at pt's vertices k >= 1 (x_2 ...)")
    ct: jax.Array = knob(2.0, "viscache.ct", "float", 0.0, math.inf, inf_ok=True, used_by=HOSTS, when=_on,
                         when_doc="viscache.mode!=off", doc="boot threshold: a key may skip only when N >= ct (.inf: never)")
    vt: jax.Array = knob(0.1, "viscache.vt", "float", 0.0, 1.0, used_by=HOSTS, when=_band_vt,
                         when_doc="viscache.wilson=false", doc="band half-width: vis if mu >= 1 - vt, occ if mu <= vt")
    decay_period: jax.Array = knob(64, "viscache.decay_period", "int", 1, 1 << 20, used_by=HOSTS, when=_on,
                                   when_doc="viscache.mode!=off", doc="half-life P in frames")
    accel_decay_disagree: jax.Array = knob(0.0, "viscache.accel_decay_disagree", "float", 0.0, 1.0, used_by=HOSTS,
                                           when=_on, when_doc="viscache.mode!=off",
                                           doc="ad: extra halving when a frame's traced batch disagrees with mu by > ad (0: off)")
    se: jax.Array = knob(math.inf, "viscache.se", "float", 0.0, math.inf, inf_ok=True, used_by=HOSTS, when=_band_vt,
                         when_doc="viscache.wilson=false", doc="standard-error gate sqrt(mu(1-mu)/N) <= se")
    fd: jax.Array = knob(0, "viscache.fd", "int", 0, 1 << 20, used_by=HOSTS, when=_on, when_doc="viscache.mode!=off",
                         doc="frames-since-disagreement gate (0: off)")
    cwf: jax.Array = knob(1.0, "viscache.cwf", "float", 0.0, 1.0, used_by=HOSTS, when=_gates,
                          when_doc="viscache.gate_stats=true", doc="receiver-gradient gate (1: off)")
    posb_quant: jax.Array = knob(0, "viscache.posb_quant", "int", 0, 4, used_by=HOSTS, when=_gates,
                                 when_doc="viscache.gate_stats=true", doc="light-endpoint split level q (0: off)")
    wilson_z: jax.Array = knob(1.645, "viscache.wilson_z", "float", 1e-6, 10.0, used_by=HOSTS, when=_band_wilson,
                               when_doc="viscache.wilson=true", doc="Wilson score z")
    wilson_eps: jax.Array = knob(0.01, "viscache.wilson_eps", "float", 1e-9, 0.5 - 1e-9, used_by=HOSTS,
                                 when=_band_wilson, when_doc="viscache.wilson=true", doc="Wilson band epsilon")
    q_min: jax.Array = knob(0.0625, "viscache.q_min", "float", 1e-6, 1.0, used_by=HOSTS, when=_cv,
                            when_doc="viscache.mode=cv_rr", doc="cv_rr: minimum trace probability at trusted keys")
    q_scale: jax.Array = knob(2.0, "viscache.q_scale", "float", 0.0, 1e3, used_by=HOSTS, when=_cv,
                              when_doc="viscache.mode=cv_rr", doc="cv_rr: q = clip(q_scale sqrt(mu(1-mu)), q_min, 1)")
    probe_rate: jax.Array = knob(0.0, "viscache.probe_rate", "float", 0.0, 1.0, used_by=HOSTS, when=_skip,
                                 when_doc="viscache.mode=skip", doc="skip: trace probability at trusted keys")
    cache_depth: jax.Array = knob(0, "pt.cache_depth", "int", 0, MAX_VERTICES, used_by=("pt",), when=_secondary,
                                  when_doc="pt.vis_secondary!=off",
                                  doc="the cache answers pt's x_j only for j <= cache_depth (0: every vertex; 1: x_1 "
                                      "only: the queries at x_{j >= 2} trace and record nothing)")
    n_evict: jax.Array = knob(0.125, "viscache.n_evict", "float", 0.0, 1.0, used_by=HOSTS, when=_on,
                              when_doc="viscache.mode!=off", doc="eviction threshold on N")


INT_FIELDS = tuple(f.name for f in dataclasses.fields(VisCacheParams) if isinstance(f.default, int))


def make_params(**values) -> VisCacheParams:
    """Traced parameters from plain values (fields not given take their declared defaults)."""
    fields = traced_fields(VisCacheParams, values, VisCacheConfigError, "viscache")
    out = {}
    for name, f in fields.items():
        v = values.get(name, f.default)
        out[name] = jnp.asarray(v, dtype=jnp.int32 if name in INT_FIELDS else jnp.float32)
    return VisCacheParams(**out)


__all__ = ["VisCacheStatic", "VisCacheParams", "VisCacheConfigError", "make_params", "auto_capacity", "capacity_of",
           "canonical_stages", "MODES", "STAGES", "HOSTS", "CV_STAGES", "MAX_VERTICES", "VIS_SECONDARY"]
