"""ReSTIR DI configuration: the static structure (``RestirStatic``) and the traced knobs (``RestirParams``).

Static (hashable; changing it recompiles): candidate-count capacities, local sampler, presampled tiles
on/off and their shape, which passes run, bias-correction modes, spatial sample/iteration capacities.
Traced (a sweep never recompiles): the actual candidate counts (<= capacity), history cap, thresholds,
spatial radius / samples / iterations / disocclusion boost, boiling-filter strength.

Every user-facing field is declared with ``knob`` (its ladder key, range, consumers and per-preset default:
``restirjax/knobs.py``); ``PRESETS`` is generated from those declarations.  Presets (restir_reference.md
§2.0, §7; DESIGN.md §5):

| knob                     | rtxdi_falcor (the notebook's "RTXDI default") | rtxdi_library (RTXDI's own) |
|--------------------------|-----------------------------------------------|-----------------------------|
| local / inf / env / BRDF | 24 / 8 / 8 / 1                                | 8 / 1 / 1 / 1               |
| local light sampling     | presampled power tiles (pdf mipmap), 128x1024 | uniform                     |
| candidate visibility     | on                                            | on                          |
| temporal bias correction | basic                                         | raytraced                   |
| spatial bias correction  | basic                                         | basic                       |
| maxHistoryLength (mCap)  | 20                                            | 20                          |
| spatial radius / samples | 30 px / 1                                     | 32 px / 1                   |
| spatial iterations       | 5                                             | 1                           |
| disocclusion boost       | none (= samples)                              | 8                           |
| permutation sampling     | off                                           | on                          |
| boiling filter strength  | 0 (off)                                       | 0.2                         |
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from .. import rng
from ..knobs import Knob, KnobError, knob, knobs, preset, preset_values
from ..lights.samplers import SAMPLERS
from ..types import pytree_dataclass

BIAS_TEMPORAL = ("off", "basic", "raytraced")
BIAS_SPATIAL = ("off", "basic", "pairwise", "raytraced")
POOL_INSERT = ("overwrite", "bitterli_ris")
READ_CONVENTIONS = ("reader_eval", "conv_b_writer_pdf", "conv_a")
MAX_SPATIAL_SAMPLES = 32  # RTXDI's cap (a 32-bit mask of accepted neighbours)
MAX_SPATIAL_ITERATIONS = rng.RESTIR_SPATIAL_PASS.capacity  # one declared RNG stream per spatial pass


class RestirConfigError(ValueError):
    pass


R2D, R3D, FALCOR, LIBRARY = "restir_2d", "restir_3d", "rtxdi_falcor", "rtxdi_library"
POOLS = (R2D, R3D)
RTXDI = (FALCOR, LIBRARY)
ALL = (FALCOR, LIBRARY, R2D, R3D)
MAX_CANDIDATES = rng.CANDIDATE_CAPACITY  # candidates per pixel and type: the RNG streams' declared capacity


def _prepass_on(st) -> bool:
    return st.pool and st.prepass


def _no_tiles(st) -> bool:
    return not st.presampled_tiles


@dataclasses.dataclass(frozen=True)
class RestirStatic:
    """Static ReSTIR structure.  Fields declared with ``knob`` are user-facing knobs (restirjax/knobs.py);
    ``preset`` fields are capacities and fixed modes that differ per preset."""

    # candidate-count capacities (raised by the traced counts that exceed them)
    max_local: int = preset(24, rtxdi_library=8, restir_2d=8, restir_3d=8)
    max_infinite: int = preset(8, rtxdi_library=1, restir_2d=4, restir_3d=4)
    max_env: int = preset(8, rtxdi_library=1, restir_2d=4, restir_3d=4)
    max_brdf: int = preset(1, restir_2d=0, restir_3d=0)
    local_sampler: str = knob("pdf_mipmap", "main.sampler", "choice", choices=SAMPLERS, used_by=ALL,
                              when=_no_tiles, when_doc="restir.presampled_tiles=false", rtxdi="localLightSampling",
                              presets={LIBRARY: "uniform", R2D: "light_bvh", R3D: "light_bvh"},
                              doc="local-light sampler of the main pass's candidates")
    presampled_tiles: bool = knob(True, "restir.presampled_tiles", "bool", used_by=ALL,
                                  presets={LIBRARY: False, R2D: False, R3D: False},

                                  rtxdi="presampledTiles (128 × 1024)", doc="RTXDI's presampled light tiles (pdf mipmap) for local candidates")
    tile_count: int = 128
    tile_size: int = 1024
    candidate_visibility: bool = knob(True, "restir.candidate_visibility", "bool", used_by=ALL,
                                      rtxdi="testCandidateVisibility", doc="one shadow ray to the initial winner")
    temporal: bool = True
    spatial: bool = True
    bias_temporal: str = knob("basic", "restir.temporal.bias_correction", "choice", choices=BIAS_TEMPORAL,
                              used_by=ALL, presets={LIBRARY: "raytraced"}, follows="restir.bias_correction",
                              follow_map=(("pairwise", "basic"),),

                              rtxdi="temporalBiasCorrection", doc="temporal bias correction (unset: follows restir.bias_correction)")
    bias_spatial: str = knob("basic", "restir.bias_correction", "choice", choices=BIAS_SPATIAL, used_by=ALL,

                             rtxdi="spatialBiasCorrection", doc="spatial bias correction (and the temporal one unless set)")
    max_spatial_samples: int = preset(8, restir_2d=4, restir_3d=4)
    max_spatial_iterations: int = preset(5, rtxdi_library=1, restir_2d=1, restir_3d=1)
    permutation_sampling: bool = knob(False, "restir.temporal.permutation_sampling", "bool", used_by=ALL,
                                      presets={LIBRARY: True},
                                      rtxdi="enablePermutationSampling", doc="RTXDI's temporal permutation sampling")
    boiling_group: int = 8  # pixels per side of a boiling-filter tile
    # Cell pool (restir_2d: screen-tile cells).  pool = False: no pool (the RTXDI presets).
    pool: bool = preset(False, restir_2d=True, restir_3d=True)
    slots_per_cell: int = knob(128, "pool.slots_per_cell", "int", 1, 4096, used_by=POOLS,
                               rtxdi="(cell pool) slots per cell", doc="WS_CELL_POOL_N (static capacity)")
    pool_tile: int = 16  # screen-tile cell size in pixels (restir_2d)
    max_k_pool: int = 32  # capacity of pool.k_pool
    bayer_n: int = knob(4, "pool.bayer_n", "int", 1, 16, pow2=True, used_by=POOLS,
                        doc="N x N Bayer subframes coordinate the pool fill")
    cell_space: str = preset("screen", restir_3d="world")  # screen: tiles of pool_tile px; world: hash grid
    hash_capacity: int = 0  # world cells in the hash table (a power of two; 0: hashgrid.auto_capacity)
    read_convention: str = knob("reader_eval", "pool.read_convention", "choice", choices=READ_CONVENTIONS,
                                used_by=POOLS, doc="how a reader weights a slot (restir/pool.py)")
    # Pool fill.  prepass: before the main pass reads, this Bayer phase's writers also run K-RIS with
    # ``k_pre`` local candidates from ``prepass_sampler`` (shading-agnostic by default) and insert the
    # winners in a second set of slots (the notebook's wsCellPoolPrePass; off is canonical).
    prepass: bool = knob(False, "pool.prepass", "bool", used_by=POOLS, doc="the pool pre-pass")
    prepass_sampler: str = knob("pdf_mipmap", "pool.prepass_sampler", "choice", choices=SAMPLERS, used_by=POOLS,
                                when=_prepass_on, when_doc="pool.prepass=true")
    max_k_pre: int = 64  # capacity of k_pre
    # Failed approaches kept as switches (the notebook's diagnoses): fresh = False is "pool-only" (the
    # pixel reservoir draws from the pool alone; fresh winners still fill it); insert = "bitterli_ris"
    # resamples the writer's winner into the slot's reservoir with the writer's target instead of
    # overwriting the slot.
    fresh: bool = knob(True, "pool.fresh", "bool", used_by=POOLS, doc="false: pool-only (no fresh K-RIS merged)")
    insert: str = knob("overwrite", "pool.insert", "choice", choices=POOL_INSERT, used_by=POOLS,
                       doc="bitterli_ris: RIS at insert with the writer's target")

    def __post_init__(self):
        for f in dataclasses.fields(self):  # the declared knobs: their own type and range
            for k in f.metadata.get("knobs", ()):
                try:
                    k.check(getattr(self, f.name))
                except KnobError as e:
                    raise RestirConfigError(str(e)) from None
        for k in ("max_local", "max_infinite", "max_env", "max_brdf", "max_k_pre"):
            v = getattr(self, k)
            if not isinstance(v, int) or not (0 if k != "max_k_pre" else 1) <= v <= MAX_CANDIDATES:
                raise RestirConfigError(f"restir.{k}={v!r} must be an integer in [0, {MAX_CANDIDATES}]")
        if not 1 <= self.max_spatial_samples <= MAX_SPATIAL_SAMPLES:
            raise RestirConfigError(f"restir.max_spatial_samples={self.max_spatial_samples} outside [1, {MAX_SPATIAL_SAMPLES}]")
        if not 1 <= self.max_spatial_iterations <= MAX_SPATIAL_ITERATIONS:
            raise RestirConfigError(f"restir.max_spatial_iterations={self.max_spatial_iterations} outside "
                                    f"[1, {MAX_SPATIAL_ITERATIONS}]")
        if self.pool and not (1 <= self.max_k_pool <= 4096 and self.pool_tile >= 1):
            raise RestirConfigError("pool: max_k_pool in [1, 4096], pool_tile >= 1")
        if self.cell_space not in ("screen", "world"):
            raise RestirConfigError(f"restir.cell_space={self.cell_space!r} is not one of ('screen', 'world')")
        for k in ("tile_count", "tile_size", "hash_capacity"):
            v = getattr(self, k)
            if k == "hash_capacity" and v == 0:
                continue
            if v < 1 or v & (v - 1):
                raise RestirConfigError(f"restir.{k}={v} must be a power of two >= 1")


@pytree_dataclass
class RestirParams:
    """Traced ReSTIR knobs (jax scalars; a sweep never recompiles).  Declared with ``knob``: the ladder key,
    range, consumers, per-preset default and the static capacity a count raises."""

    n_local: jax.Array = knob(24, "restir.candidates.local", "int", 0, MAX_CANDIDATES, used_by=ALL,
                              capacity="max_local", presets={LIBRARY: 8, R2D: 8, R3D: 8},
                              rtxdi="localLightCandidateCount", doc="local-light candidates per pixel")
    n_infinite: jax.Array = knob(8, "restir.candidates.infinite", "int", 0, MAX_CANDIDATES, used_by=ALL,
                                 capacity="max_infinite", presets={LIBRARY: 1, R2D: 4, R3D: 4},
                                 rtxdi="infiniteLightCandidateCount", doc="sun candidates")
    n_env: jax.Array = knob(8, "restir.candidates.env", "int", 0, MAX_CANDIDATES, used_by=ALL, capacity="max_env",
                            presets={LIBRARY: 1, R2D: 4, R3D: 4},
                            rtxdi="envLightCandidateCount", doc="environment candidates")
    n_brdf: jax.Array = knob(1, "restir.candidates.brdf", "int", 0, MAX_CANDIDATES, used_by=ALL,
                             capacity="max_brdf", presets={R2D: 0, R3D: 0},
                             rtxdi="brdfCandidateCount", doc="BRDF-ray candidates")
    m_cap: jax.Array = knobs(20.0,
                             Knob("restir.m_cap", "int", 1, 10**6, used_by=RTXDI,
                                  rtxdi="maxHistoryLength", doc="maxHistoryLength (temporal M clamp = m_cap * M_current)"),
                             Knob("pool.m_cap", "int", 1, 10**6, used_by=POOLS,
                                  rtxdi="maxHistoryLength", doc="wsMCap: the cell-pool variants' pixel-reservoir history cap"),
                             presets={R2D: 5.0, R3D: 5.0})
    normal_threshold: jax.Array = knob(0.5, "restir.normal_threshold", "float", -1.0, 1.0, used_by=ALL,
                                       doc="neighbours with dot(n, n') below are rejected")
    depth_threshold: jax.Array = knob(0.1, "restir.depth_threshold", "float", 0.0, 1e6, used_by=ALL,
                                      doc="relative depth difference allowed (0 disables the test)")
    spatial_radius: jax.Array = knob(30.0, "restir.spatial.radius", "float", 0.0, 1e4, used_by=ALL,
                                     presets={LIBRARY: 32.0},
                                     rtxdi="samplingRadius", doc="pixels (30 Falcor, 32 RTXDI)")
    spatial_samples: jax.Array = knob(1, "restir.spatial.samples", "int", 0, MAX_SPATIAL_SAMPLES, used_by=ALL,
                                      capacity="max_spatial_samples",
                                      rtxdi="spatialSampleCount", doc="neighbours per spatial pass")
    spatial_iterations: jax.Array = knob(5, "restir.spatial.iterations", "int", 0, MAX_SPATIAL_ITERATIONS,
                                         used_by=ALL, capacity="max_spatial_iterations",
                                         presets={LIBRARY: 1, R2D: 1, R3D: 1},
                                         rtxdi="spatialIterations", doc="spatial passes")
    disocclusion_boost: jax.Array = knob(1, "restir.spatial.disocclusion_boost", "int", 0, MAX_SPATIAL_SAMPLES,
                                         used_by=ALL, capacity="max_spatial_samples", clipped=True,
                                         presets={LIBRARY: 8},

                                         rtxdi="disocclusionBoostSamples", doc="neighbours when the centre's M < m_cap")
    boiling_strength: jax.Array = knob(0.0, "restir.boiling_filter", "float", 0.0, 1.0, used_by=ALL,
                                       presets={LIBRARY: 0.2},
                                       rtxdi="boilingFilterStrength", doc="boiling-filter strength; 0 = off")
    k_pool: jax.Array = knob(16, "pool.k_pool", "int", 0, 4096, used_by=POOLS, capacity="max_k_pool",
                             hi_field="slots_per_cell",
                             rtxdi="(cell pool) draws per pixel", doc="wsCellPoolDrawK: pool draws per pixel")
    footprint_px: jax.Array = knob(16.0, "pool.footprint_px", "float", 0.0, 1e4, used_by=(R3D,),
                                   doc="world cell size in pixels at the shading point (0: no pool)")
    k_pre: jax.Array = knob(32, "pool.k_pre", "int", 0, MAX_CANDIDATES, used_by=POOLS, capacity="max_k_pre",
                            when=_prepass_on, when_doc="pool.prepass=true",
                            doc="wsInitialCandidates: pre-pass local candidates per writer")


def make_restir_params(**knobs) -> RestirParams:
    """Traced parameters from plain values; fields not given take ``RestirParams``' declared defaults."""
    fields = {f.name: f for f in dataclasses.fields(RestirParams)}
    unknown = set(knobs) - set(fields)
    if unknown:
        raise RestirConfigError(f"unknown restir knob(s) {sorted(unknown)}; known: {sorted(fields)}")
    out = {}
    for name, f in fields.items():
        v = knobs.get(name, f.default)
        out[name] = jnp.asarray(v, dtype=jnp.float32 if isinstance(f.default, float) else jnp.int32)
    return RestirParams(**out)


def check_params(st: RestirStatic, p: dict) -> None:
    """Validate traced knob values (host side) against their declared ranges and the static capacities."""
    for f in dataclasses.fields(RestirParams):
        if f.name not in p:
            continue
        v = p[f.name]
        for k in f.metadata.get("knobs", ()):
            lo, hi = k.lo, k.hi
            if k.capacity and not k.clipped:
                hi = min(hi, getattr(st, k.capacity))
            if k.hi_field and st.pool:
                hi = min(hi, getattr(st, k.hi_field))
            if k.when is not None and not k.when(st):
                continue
            if not (math.isfinite(float(v)) and lo <= v <= hi):
                cap = " (its static capacity)" if k.capacity and hi == getattr(st, k.capacity) else ""
                raise RestirConfigError(f"restir.{f.name}={v} outside [{lo:g}, {hi:g}]{cap}")
            break


def _preset(name: str):
    st = RestirStatic(**preset_values(RestirStatic, name))
    pv = preset_values(RestirParams, name)
    return st, pv


# The four ReSTIR presets, generated from the per-preset defaults declared on the fields above:
# ``PRESETS[name] = (RestirStatic, {RestirParams field: value})``.
PRESETS = {name: _preset(name) for name in ALL}
