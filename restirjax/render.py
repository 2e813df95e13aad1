"""Frames and renders: the one jit-compiled ``frame`` and the host loop that accumulates frames.

``frame(cfg, scene, accel, state, params, frame_index) -> (state, radiance, stats)`` is compiled once
per static ``RenderConfig`` (and scene shape); everything numeric (seed, frame index, knobs) is traced,
so sweeping it never recompiles.  ``render`` accumulates ``spp`` 1-spp frames after ``warmup`` frames
(DESIGN.md §8); same config + seed + backend gives the same image bit for bit.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .accel import Accel, build_accel
from .integrators import cv as cv_cells
from .integrators import rtxdi
from .integrators.gbuffer import ORBIT_PERIOD, gbuffer_pass
from .integrators.bdpt import BDPTConfigError, BDPTParams, BDPTStatic, bdpt_pass
from .integrators.bdpt import LIGHT_SAMPLER as BDPT_SAMPLER
from .integrators.bdpt import make_params as make_bdpt_params
from .integrators.pt import PTConfigError, PTParams, PTStatic, pt_pass, vertex_zeros
from .integrators import restir_pt as rpt_mod
from .integrators.restir_pt import RestirPTConfigError, RestirPTParams, RestirPTStatic, restir_pt_pass
from .integrators.pt import make_params as make_pt_params
from .integrators.vanilla import nee_pass
from .knobs import knob
from .lights.samplers import SAMPLERS, prepare_scene
from .pipeline import Counters, FrameIn, FrameState, FrameVars, Screen, run_stages
from .restir.config import PRESETS, RestirConfigError, RestirParams, RestirStatic, check_params, make_restir_params
from .types import pytree_dataclass
from .viscache import stage as vc_stage
from .viscache.config import MAX_VERTICES as VC_MAX_VERTICES
from .viscache.config import VisCacheParams, VisCacheStatic

VARIANTS = ("vanilla",) + tuple(PRESETS) + ("pt", "bdpt", "restir_pt")
PT_FAMILY = ("pt", "bdpt", "restir_pt")  # the integrators with a PTStatic / PTParams (bdpt, restir_pt: pt.max_bounces,
# pt.bounces only)
FEATURES = ("viscache",)  # ladder variant features the renderer implements
MAX_RESOLUTION = 8192


class ConfigError(ValueError):
    """A config value outside its allowed range; the message names the key, the value and the range."""


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Static render configuration: changing any field recompiles ``frame``.

    ``variant``: ``vanilla`` or a ReSTIR preset (``rtxdi_falcor``, ``rtxdi_library``); ``restir`` (static
    ReSTIR structure) defaults to the preset's and may be replaced to change capacities or modes.
    ``sampler`` is the light sampler of vanilla's and pt's NEE (ReSTIR presets name their own).
    ``viscache``: the visibility cache's static structure (None: no cache; ``restirjax/viscache/``).
    ``pt``: the path tracer's static structure (``integrators/pt.py``; variant ``pt``, defaulted there).
    """

    variant: str = "vanilla"
    sampler: str = knob("power", "sampler", "choice", choices=SAMPLERS, used_by=("vanilla", "pt", "restir_pt"),
                        doc="the light sampler of vanilla's, pt's and restir_pt's NEE (every path vertex; restir_pt: "
                            "uniform or power)")
    width: int = 64
    height: int = 64
    restir: RestirStatic | None = None
    viscache: VisCacheStatic | None = None
    pt: PTStatic | None = None  # the path tracer's static structure (variant pt, bdpt; None otherwise)
    bdpt: BDPTStatic | None = None  # bdpt's static structure (variant bdpt; None otherwise)
    rpt: RestirPTStatic | None = None  # restir_pt's static structure (variant restir_pt; None otherwise)

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ConfigError(f"variant={self.variant!r} is not one of {VARIANTS}")
        if self.variant in PRESETS and self.restir is None:
            object.__setattr__(self, "restir", PRESETS[self.variant][0])
        if self.variant in PT_FAMILY and self.pt is None:
            object.__setattr__(self, "pt", PTStatic())
        if self.variant == "bdpt" and self.bdpt is None:
            object.__setattr__(self, "bdpt", BDPTStatic())
        if self.variant == "restir_pt" and self.rpt is None:
            object.__setattr__(self, "rpt", RestirPTStatic())
        if self.pt is not None and (self.variant not in PT_FAMILY or not isinstance(self.pt, PTStatic)):
            raise ConfigError(f"pt={self.pt!r} must be a PTStatic, and only for variant {' or '.join(PT_FAMILY)}")
        if self.bdpt is not None and (self.variant != "bdpt" or not isinstance(self.bdpt, BDPTStatic)):
            raise ConfigError(f"bdpt={self.bdpt!r} must be a BDPTStatic, and only for variant 'bdpt'")
        if self.rpt is not None and (self.variant != "restir_pt" or not isinstance(self.rpt, RestirPTStatic)):
            raise ConfigError(f"rpt={self.rpt!r} must be a RestirPTStatic, and only for variant 'restir_pt'")
        if self.variant == "restir_pt":
            if self.pt != PTStatic(max_bounces=self.pt.max_bounces):
                raise ConfigError("restir_pt consumes only pt.max_bounces of PTStatic; its other fields must keep "
                                  "their defaults")
            if self.sampler not in rpt_mod.SAMPLERS:
                raise ConfigError(f"sampler={self.sampler!r} is not allowed for restir_pt: one of "
                                  f"{list(rpt_mod.SAMPLERS)} (a context-free light pmf: a shift keeps the last edge's "
                                  f"light density)")
            if self.restir is not None or (self.viscache is not None and self.viscache.on):
                raise ConfigError("restir_pt takes no restir= and no visibility cache")
        if self.variant == "bdpt":
            if self.pt != PTStatic(max_bounces=self.pt.max_bounces):
                raise ConfigError("bdpt consumes only pt.max_bounces of PTStatic; its other fields must keep their "
                                  "defaults")
            if self.sampler != BDPT_SAMPLER:
                raise ConfigError(f"sampler={self.sampler!r} is not allowed for bdpt: its light pmf is always "
                                  f"{BDPT_SAMPLER!r} (pathtracing.md §5)")
            if self.restir is not None:
                raise ConfigError("bdpt takes no restir= (its visibility cache answers the connections only)")
        if self.pt is not None:  # pt's ReSTIR structure: its primary DI variant's, or restir_3d's pool
            rv = self.pt.restir_variant
            if rv is None and self.restir is not None:
                raise ConfigError("restir= is given for pt without a ReSTIR part (pt.di_primary=vanilla, "
                                  "pt.di_secondary != pool)")
            if rv is not None and self.restir is None:
                object.__setattr__(self, "restir", PRESETS[rv][0])
            if rv is not None and self.pt.di_secondary == "pool" and not (self.restir.pool and
                                                                         self.restir.cell_space == "world"):
                raise ConfigError("pt.di_secondary=pool reads a world-space cell pool: restir must be restir_3d's")
        if self.sampler not in SAMPLERS:
            raise ConfigError(f"sampler={self.sampler!r} is not one of {SAMPLERS}")
        for k in ("width", "height"):
            v = getattr(self, k)
            if not isinstance(v, int) or not (1 <= v <= MAX_RESOLUTION):
                raise ConfigError(f"{k}={v!r} must be an integer in [1, {MAX_RESOLUTION}]")
        if self.viscache is not None and not isinstance(self.viscache, VisCacheStatic):
            raise ConfigError(f"viscache={self.viscache!r} must be a VisCacheStatic or None")
        vc = self.viscache
        if self.pt is not None and vc is not None and vc.on and vc.vis_secondary != "off" and \
                self.pt.max_bounces >= VC_MAX_VERTICES:  # the cache's vertex index k = j - 1 < 64
            raise PTConfigError("pt.max_bounces", self.pt.max_bounces,
                                f"an integer in [0, {VC_MAX_VERTICES - 1}] with the visibility cache at secondary "
                                f"vertices (pt.vis_secondary={vc.vis_secondary})")
        if self.pt is not None and self.pt.compact and vc is not None and vc.on and vc.vis_secondary != "off":
            raise PTConfigError("pt.compact", True, f"false with the visibility cache at secondary vertices "
                                f"(pt.vis_secondary={vc.vis_secondary}): its records are not compaction-invariant yet")

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    @property
    def screen(self) -> Screen:
        return Screen(self.width, self.height)

    @property
    def samplers_needed(self) -> tuple[str, ...]:
        """Light samplers whose host structures this config uses (``prepare_scene`` builds them)."""
        if self.restir is None:
            return (self.sampler,)
        r = self.restir
        need = ("pdf_mipmap",) if r.presampled_tiles else (r.local_sampler,)
        if r.pool and r.prepass and r.prepass_sampler not in need:
            need = need + (r.prepass_sampler,)
        if self.pt is not None and self.sampler not in need:  # pt's NEE / RIS at the other vertices
            need = need + (self.sampler,)
        return need


@pytree_dataclass
class Params:
    """Traced knobs (a sweep over them never recompiles)."""

    seed: jax.Array  # () uint32
    camera_orbit: jax.Array = knob(0.0, "camera_orbit", "float", 0.0, 100.0, used_by=VARIANTS,
                                   doc="amplitude of the animated camera path (a sway of 2 % x scene size per unit, "
                                       "period 32 frames; 0: static).  > 0: ``render`` accumulates only the frames "
                                       "at the home position (every 16th), so the image is scored against the static "
                                       "reference while the frames between move the camera and feed the caches")
    restir: RestirParams | None = None
    viscache: VisCacheParams | None = None
    pt: PTParams | None = None
    bdpt: BDPTParams | None = None
    rpt: RestirPTParams | None = None


def make_params(seed: int = 0, cfg: RenderConfig | None = None, camera_orbit: float = 0.0, viscache=None,
                pt=None, bdpt=None, rpt=None, **restir) -> Params:
    """Traced parameters; for a ReSTIR variant, its preset's knobs with ``restir`` overrides applied.
    ``viscache``: a ``VisCacheParams`` or a dict of its fields (the declared defaults when None and
    ``cfg`` has a cache)."""
    if not (0 <= int(seed) < 2**32):
        raise ConfigError(f"seed={seed} must be in [0, 2**32)")
    rp = None
    if cfg is not None and cfg.restir is not None:
        rv = cfg.pt.restir_variant if cfg.pt is not None else cfg.variant
        knobs = dict(PRESETS[rv][1]) if rv in PRESETS else {}
        unknown = set(restir) - set(RestirParams.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown restir knob(s) {sorted(unknown)}; known: {sorted(RestirParams.__dataclass_fields__)}")
        knobs.update(restir)
        try:
            check_params(cfg.restir, knobs)
            rp = make_restir_params(**knobs)
        except RestirConfigError as e:
            raise ConfigError(str(e)) from None
    elif restir:
        raise ConfigError(f"restir knobs {sorted(restir)} given for variant without ReSTIR")
    vp = None
    if cfg is not None and cfg.viscache is not None:
        from .viscache.config import make_params as vc_params

        vp = viscache if isinstance(viscache, VisCacheParams) else vc_params(**dict(viscache or {}))
    elif viscache:
        raise ConfigError("viscache knobs given for a config without a visibility cache (RenderConfig.viscache)")
    ptp = None
    if cfg is not None and cfg.pt is not None:
        try:
            ptp = pt if isinstance(pt, PTParams) else make_pt_params(cfg.pt, **dict(pt or {}))
        except PTConfigError as e:
            raise ConfigError(str(e)) from None
    elif pt:
        raise ConfigError("pt knobs given for a variant other than pt or bdpt")
    bp = None
    if cfg is not None and cfg.bdpt is not None:
        try:
            bp = bdpt if isinstance(bdpt, BDPTParams) else make_bdpt_params(**dict(bdpt or {}))
        except BDPTConfigError as e:
            raise ConfigError(str(e)) from None
    elif bdpt:
        raise ConfigError("bdpt knobs given for a variant other than bdpt")
    rpp = None
    if cfg is not None and cfg.rpt is not None:
        try:
            rpp = rpt if isinstance(rpt, RestirPTParams) else rpt_mod.make_params(cfg.rpt, **dict(rpt or {}))
        except RestirPTConfigError as e:
            raise ConfigError(str(e)) from None
    elif rpt:
        raise ConfigError("restir_pt knobs given for a variant other than restir_pt")
    return Params(seed=jnp.asarray(seed, dtype=jnp.uint32), camera_orbit=jnp.asarray(camera_orbit, dtype=jnp.float32),
                  restir=rp, viscache=vp, pt=ptp, bdpt=bp, rpt=rpp)


@pytree_dataclass
class FrameStats:
    """Per-frame counters: int32 scalars on the device (one frame's counts fit int32); ``render`` sums
    them across frames on the host in 64 bits (``sum_stats``), so long or large renders never wrap."""

    shaded: jax.Array  # pixels whose camera ray hit geometry
    shadow_rays: jax.Array  # shadow rays actually traced
    vis_queries: jax.Array  # visibility queries the estimator would issue with no early-out / cache
    rays: jax.Array  # all rays: camera + shadow + BSDF
    nonfinite: jax.Array  # NaN/Inf pixel values in this frame's radiance
    pool_collisions: jax.Array  # restir_3d pool writers dropped because another cell owns their bucket
    cv_records: jax.Array  # pt's radiance CV: records offered to the cells' update (0 with pt.cv.mode off)
    cv_drops: jax.Array  # of those, dropped because another cell owns their bucket
    rpt_shifts: jax.Array  # restir_pt: shifts attempted (valid base sample, offset with a primary hit)
    rpt_shift_fails: jax.Array  # of those, failed (F' = 0)
    rpt_rc_shifts: jax.Array  # of the attempted, by reconnection (base k_rc >= 2; the rest replay the whole path)
    # the visibility cache's counters (pipeline.Counters; 0 without a cache)
    vc_queries: jax.Array
    vc_traced: jax.Array
    vc_skip_vis: jax.Array
    vc_skip_occ: jax.Array
    vc_probes: jax.Array
    vc_obs: jax.Array
    vc_collisions: jax.Array
    vc_claims: jax.Array
    vc_halvings: jax.Array
    vc_live_keys: jax.Array
    vc_flips: jax.Array
    # pt only: the per-bounce counter table (integrators/pt.py VERTEX_FIELDS x (max_bounces + 1)); not a
    # STAT_FIELDS scalar; ``stats_summary`` names its entries pt_{field}_b{k}
    pt_vertex: Any = None

    @staticmethod
    def zeros(cfg: "RenderConfig | None" = None) -> "FrameStats":
        """Zero stats (with ``cfg`` of variant pt: with a zero per-bounce table, the structure its frames have)."""
        pv = vertex_zeros(cfg.pt) if cfg is not None and cfg.variant == "pt" else None
        return FrameStats(*(jnp.int32(0),) * len(STAT_FIELDS), pt_vertex=pv)


STAT_FIELDS = tuple(f.name for f in dataclasses.fields(FrameStats) if f.name != "pt_vertex")
VC_FIELDS = tuple(k for k in STAT_FIELDS if k.startswith("vc_"))


def sum_stats(frames) -> FrameStats:
    """Exact 64-bit host totals (numpy int64 fields) of a sequence of ``FrameStats`` (device int32 or
    host values; fetched from the device in one ``device_get``)."""
    frames = jax.device_get(list(frames))
    pv = [f.pt_vertex for f in frames if f.pt_vertex is not None]
    return FrameStats(*(np.sum(np.asarray([getattr(f, k) for f in frames], np.int64).reshape(-1), dtype=np.int64)
                        for k in STAT_FIELDS),
                      pt_vertex=np.sum(np.asarray(pv, np.int64), axis=0, dtype=np.int64) if pv else None)


def passes(cfg: RenderConfig) -> tuple:
    """The frame's stages in order, ``((name, stage), ...)``: the one place each integrator's pass order
    is written (``frame`` runs it; ``bench.restir`` times it stage by stage)."""
    if cfg.variant == "bdpt":
        out = (("gbuffer", gbuffer_pass), ("bdpt", bdpt_pass))
    elif cfg.variant == "restir_pt":
        out = (("gbuffer", gbuffer_pass), ("restir_pt", restir_pt_pass))
    elif cfg.variant == "pt":
        if cfg.pt.di_primary != "vanilla":  # x_1's DI: the ReSTIR variant's passes, then the path from x_1
            out = (("gbuffer", gbuffer_pass),) + rtxdi.passes(cfg.restir) + (("pt", pt_pass),)
        elif cfg.pt.pool_fill:  # x_1's writers fill the pool the secondary vertices of later frames read
            out = (("gbuffer", gbuffer_pass), ("pool_fill", rtxdi.pool_fill_pass), ("pt", pt_pass))
        else:
            out = (("gbuffer", gbuffer_pass), ("pt", pt_pass))
    elif cfg.restir is None:
        out = (("gbuffer", gbuffer_pass), ("nee", nee_pass))
    else:
        out = (("gbuffer", gbuffer_pass),) + rtxdi.passes(cfg.restir)
    if vc_stage.enabled(cfg):
        out = out + (("viscache", vc_stage.update_pass),)
    return out


def init_state(cfg: RenderConfig, scene) -> FrameState:
    """Persistent per-frame state (vanilla: none; ReSTIR: last reservoirs and surfaces, the cell pool;
    with a visibility cache: its empty table)."""
    state = rtxdi.init_state(cfg.restir, scene, cfg.screen) if cfg.restir is not None else FrameState()
    if vc_stage.enabled(cfg):
        state = state.replace(viscache=vc_stage.init(cfg, scene), vc_aov=vc_stage.init_aov(cfg))
    if cfg.pt is not None and cfg.pt.cv_mode != "off":
        state = state.replace(cv=cv_cells.empty(cfg.pt.cv_cells or cv_cells.auto_cells(cfg.width, cfg.height)))
    if cfg.variant == "restir_pt":
        state = state.replace(rpt=rpt_mod.init_state(cfg.n_pixels), has_prev=jnp.asarray(False))
    return state


def prepare(scene, cfg: RenderConfig):
    """Attach the light-sampling structures ``cfg`` needs (built once per scene, cached)."""
    for k in cfg.samplers_needed:
        scene = prepare_scene(scene, k)
    return scene


def frame_stats(cfg: RenderConfig, c: Counters, L, pt_vertex=None) -> FrameStats:
    """The frame's stats from its stages' counters (every ray: camera + shadow + BSDF)."""
    return FrameStats(shaded=c.shaded, shadow_rays=c.shadow_rays, vis_queries=c.vis_queries,
                      rays=(cfg.n_pixels + c.shadow_rays + c.bsdf_rays).astype(jnp.int32),
                      nonfinite=jnp.sum(jnp.any(~jnp.isfinite(L), axis=-1)).astype(jnp.int32),
                      pool_collisions=c.pool_collisions, cv_records=c.cv_records, cv_drops=c.cv_drops,
                      rpt_shifts=c.rpt_shifts, rpt_shift_fails=c.rpt_shift_fails, rpt_rc_shifts=c.rpt_rc_shifts,
                      **{k: getattr(c, k) for k in VC_FIELDS},
                      pt_vertex=pt_vertex)


def _frame(cfg: RenderConfig, scene, accel, state, params, frame_index):
    fin = FrameIn(scene=scene, accel=accel, state=state, params=params, frame=frame_index)
    v = run_stages(passes(cfg), cfg, fin, FrameVars.start(state))
    return v.next, v.L.reshape(cfg.height, cfg.width, 3), frame_stats(cfg, v.counters, v.L, v.pt_vertex)


# Module-level jitted entry points: their caches persist across calls and Hydra jobs in one process.
frame = jax.jit(_frame, static_argnums=(0,))


def _accumulate(cfg: RenderConfig, scene, accel, state, params, frame0, n_frames):
    """Sum and sum of squares of ``n_frames`` frames from ``frame0`` in one compiled loop.

    Used for references and statistical tests. Returns (state, sum, sum_sq, stats totals).  The totals
    are int32 (the device has no int64): callers keep ``n_frames`` x a frame's counts below 2**31 and
    sum longer runs chunk by chunk on the host (``ensure_reference`` does).
    """
    def body(i, carry):
        st, acc, acc2, tot = carry
        st, L, s = _frame(cfg, scene, accel, st, params, frame0 + i.astype(jnp.uint32))
        L = jnp.where(jnp.isfinite(L), L, 0.0)  # counted in s.nonfinite, never averaged in silently
        tot = jax.tree.map(lambda a, b: a + b, tot, s)
        return st, acc + L, acc2 + L * L, tot
    zero = FrameStats.zeros(cfg)
    acc0 = jnp.zeros((cfg.height, cfg.width, 3), jnp.float32)
    return jax.lax.fori_loop(0, n_frames, body, (state, acc0, acc0, zero))


accumulate = jax.jit(_accumulate, static_argnums=(0,))


@jax.jit
def _add_frame(acc, L):
    return acc + jnp.where(jnp.isfinite(L), L, 0.0)


@dataclasses.dataclass
class RenderResult:
    image: np.ndarray  # (H, W, 3) float32 mean of the accumulated frames
    spp: int
    stats: dict[str, float]  # totals and per-pixel rates over the measured frames
    ms_per_frame: float  # median device-synchronised time per measured frame
    frame_ms: list[float]
    compile_s: float
    vc_margin: float = float("nan")  # the cache's mixed-key margin after the last frame (diagnostics; NaN: none)
    state: Any = None  # the FrameState after the last frame

    @property
    def image_hash(self) -> str:
        """Identity of the image's bits (sha256 prefix): "identical to R" columns compare these."""
        import hashlib

        return hashlib.sha256(np.ascontiguousarray(self.image).tobytes()).hexdigest()[:16]

    @property
    def stats_hash(self) -> str:
        """Identity of the integer counters (totals) of the measured frames."""
        import hashlib

        blob = ",".join(f"{k}={int(self.stats[k])}" for k in STAT_FIELDS if k in self.stats)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stats_summary(total: FrameStats, cfg: RenderConfig, n_frames: int) -> dict[str, float]:
    """Totals (exact integers, as floats) and per-pixel rates from 64-bit totals (``sum_stats``)."""
    t = {k: int(np.asarray(getattr(total, k), np.int64)) for k in STAT_FIELDS}
    n = cfg.n_pixels * max(n_frames, 1)
    return {
        **{k: float(v) for k, v in t.items()},
        "rays_traced_pct": 100.0 * t["shadow_rays"] / t["vis_queries"] if t["vis_queries"] else 0.0,
        "shadow_rays_per_px": t["shadow_rays"] / n,
        "rays_per_px": t["rays"] / n,
        # the cache (cache off: 100 % of its (zero) eligible queries traced)
        "vc_traced_pct": 100.0 * t["vc_traced"] / t["vc_queries"] if t["vc_queries"] else 100.0,
        "vc_collision_pct": 100.0 * t["vc_collisions"] / (t["vc_obs"] + t["vc_collisions"])
        if t["vc_obs"] + t["vc_collisions"] else 0.0,
        "vc_live_keys_mean": t["vc_live_keys"] / max(n_frames, 1),
        "cv_drop_pct": 100.0 * t["cv_drops"] / t["cv_records"] if t["cv_records"] else 0.0,
        "rpt_shift_fail_pct": 100.0 * t["rpt_shift_fails"] / t["rpt_shifts"] if t["rpt_shifts"] else 0.0,
        "rpt_rc_pct": 100.0 * t["rpt_rc_shifts"] / t["rpt_shifts"] if t["rpt_shifts"] else 0.0,
        "vc_obs_per_key": t["vc_obs"] / t["vc_live_keys"] if t["vc_live_keys"] else 0.0,
        **pt_bounce_stats(total, cfg, n_frames),
    }


def state_memory(state: FrameState) -> dict[str, float]:
    """MiB held across frames (exact, from the arrays' shapes): ``state_mb`` (the whole ``FrameState``: reservoirs,
    surfaces, pool, hash keys, visibility cache, radiance cells), ``pool_mb`` (the cell pool's slots and hash keys)
    and ``cv_mb`` (pt's radiance cells)."""
    mib = lambda tree: sum(int(a.size) * a.dtype.itemsize for a in jax.tree.leaves(tree)) / 2**20  # noqa: E731
    return {"state_mb": mib(state), "pool_mb": mib((state.pool, state.keys)), "cv_mb": mib(state.cv)}


def pt_bounce_stats(total: FrameStats, cfg: RenderConfig, n_frames: int) -> dict[str, float]:
    """pt's per-bounce columns (pathtracing.md §1.6), k = 0 ... pt.max_bounces (vertex x_{k+1}; a sweep over
    pt.bounces keeps the same keys): the totals ``pt_{alive,shadow_rays,bsdf_rays,rr_kills}_b{k}`` and
    ``pt_rays_b{k}`` (shadow + BSDF rays at x_{k+1}: rays = camera rays + sum_k pt_rays_b{k}), and the rates
    ``pt_rays_per_px_b{k}``, ``pt_shadow_rays_per_px_b{k}``, ``pt_alive_pct_b{k}`` (lanes alive at x_{k+1},
    % of pixels) and ``pt_pool_hit_pct_b{k}`` (pt.di_secondary = pool: % of the live lanes at x_{k+1} whose cell
    the pool holds) and ``pt_cv_skip_pct_b{k}`` (pt.cv.mode != off: % of the lanes reaching x_{k+1} that the
    radiance control variate ended there).  Empty for the other integrators."""
    if total.pt_vertex is None:
        return {}
    from .integrators.pt import VERTEX_FIELDS

    t = np.asarray(total.pt_vertex, np.int64)
    n = cfg.n_pixels * max(n_frames, 1)
    out = {}
    for k in range(t.shape[1]):
        col = dict(zip(VERTEX_FIELDS, (int(x) for x in t[:, k])))
        out.update({f"pt_{f}_b{k}": float(v) for f, v in col.items()})
        rays = col["shadow_rays"] + col["bsdf_rays"]
        out[f"pt_rays_b{k}"] = float(rays)
        out[f"pt_rays_per_px_b{k}"] = rays / n
        out[f"pt_shadow_rays_per_px_b{k}"] = col["shadow_rays"] / n
        out[f"pt_alive_pct_b{k}"] = 100.0 * col["alive"] / n
        out[f"pt_pool_hit_pct_b{k}"] = 100.0 * col["pool_hits"] / col["alive"] if col["alive"] else 0.0
        reach = col["alive"] + col["cv_skips"]  # lanes that reached x_{k+1}: shaded, or ended there by the CV
        out[f"pt_cv_skip_pct_b{k}"] = 100.0 * col["cv_skips"] / reach if reach else 0.0
    return out


HOME_PERIOD = int(ORBIT_PERIOD) // 2  # frames between two home positions of the animated camera (sin and sin 2x: 0)


def render(scene, cfg: RenderConfig, spp: int, *, seed: int = 0, warmup: int = 0,
           accel: Accel | None = None, params: Params | None = None, progress: Any = None,
           timing: bool = True) -> RenderResult:
    """Accumulate ``spp`` 1-spp frames after ``warmup`` frames (frames are timed one by one).  With
    ``params.camera_orbit`` > 0 the accumulated frames are the camera's home frames (indices 0 mod 16, the first at
    or after ``warmup``) and the 15 frames between two of them run unaccumulated: the image then has the static
    camera's expectation, rendered with caches that saw the camera move (stats and times: the home frames).

    ``progress``: a tqdm-like object with ``update(n)`` or None.  Non-finite pixel values are counted
    in ``stats['nonfinite']`` and left out of the mean (they are never silently averaged in).
    """
    if not isinstance(spp, int) or spp <= 0:
        raise ConfigError(f"spp={spp!r} must be an integer > 0")
    if not isinstance(warmup, int) or warmup < 0:
        raise ConfigError(f"warmup={warmup!r} must be an integer >= 0")
    scene = prepare(scene, cfg)
    accel = accel if accel is not None else build_accel(scene)
    params = params if params is not None else make_params(seed, cfg)
    state = init_state(cfg, scene)
    t0 = time.perf_counter()
    _, L, _ = frame(cfg, scene, accel, state, params, jnp.uint32(0))  # throwaway: compile
    jax.block_until_ready(L)
    compile_s = time.perf_counter() - t0  # first call: compile + one frame
    home = HOME_PERIOD if float(np.asarray(params.camera_orbit)) > 0 else 1  # measured frames: home positions
    first = -(-warmup // home) * home  # the first measured frame index (warm-up frames come before it)
    for i in range(first):
        state, L, s = frame(cfg, scene, accel, state, params, jnp.uint32(i))
    jax.block_until_ready((state, L))  # the first timed frame must not pay for the warm-up frames
    acc = jnp.zeros((cfg.height, cfg.width, 3), jnp.float32)
    per_frame = []  # each frame's int32 stats stay on the device; summed in 64 bits on the host at the end
    times = []
    for i in range(spp):
        f = first + i * home
        for g in range(f - home + 1, f) if i else ():  # a moving camera: the frames between two home frames
            state, _L, _s = frame(cfg, scene, accel, state, params, jnp.uint32(g))
        if i and home > 1:
            jax.block_until_ready(state)
        t1 = time.perf_counter()
        state, L, s = frame(cfg, scene, accel, state, params, jnp.uint32(f))
        if timing:
            jax.block_until_ready(L)
            times.append(1e3 * (time.perf_counter() - t1))
        acc = _add_frame(acc, L)
        per_frame.append(s)
        if progress is not None:
            progress.update(1)
    image = np.asarray(acc) / spp
    total = sum_stats(per_frame)
    if not times:
        times = [float("nan")]
    margin = float("nan")
    if getattr(state, "viscache", None) is not None and cfg.viscache.diagnostics:
        margin = float(np.asarray(state.viscache.margin))
    return RenderResult(image=image.astype(np.float32), spp=spp, stats={**stats_summary(total, cfg, spp),
                                                                      **state_memory(state)},
                        ms_per_frame=float(np.median(times)), frame_ms=times, compile_s=compile_s,
                        vc_margin=margin, state=state)
