"""ReSTIR DI configuration: the static structure (``RestirStatic``) and the traced knobs (``RestirParams``).

Static (hashable; changing it recompiles): candidate-count capacities, local sampler, presampled tiles
on/off and their shape, which passes run, bias-correction modes, spatial sample/iteration capacities.
Traced (a sweep never recompiles): the actual candidate counts (<= capacity), history cap, thresholds,
spatial radius / samples / iterations / disocclusion boost, boiling-filter strength.

Presets (restir_reference.md §2.0, §7; DESIGN.md §5):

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

import jax
import jax.numpy as jnp

from ..lights.samplers import SAMPLERS
from ..types import pytree_dataclass

BIAS_TEMPORAL = ("off", "basic", "raytraced")
BIAS_SPATIAL = ("off", "basic", "pairwise", "raytraced")
POOL_INSERT = ("overwrite", "bitterli_ris")
MAX_SPATIAL_SAMPLES = 32  # RTXDI's cap (a 32-bit mask of accepted neighbours)


class RestirConfigError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class RestirStatic:
    max_local: int = 24
    max_infinite: int = 8
    max_env: int = 8
    max_brdf: int = 1
    local_sampler: str = "pdf_mipmap"
    presampled_tiles: bool = True
    tile_count: int = 128
    tile_size: int = 1024
    candidate_visibility: bool = True
    temporal: bool = True
    spatial: bool = True
    bias_temporal: str = "basic"
    bias_spatial: str = "basic"
    max_spatial_samples: int = 8
    max_spatial_iterations: int = 5
    permutation_sampling: bool = False
    boiling_group: int = 8  # pixels per side of a boiling-filter tile
    # Cell pool (restir_2d: screen-tile cells).  pool = False: no pool (the RTXDI presets).
    pool: bool = False
    slots_per_cell: int = 128  # WS_CELL_POOL_N
    pool_tile: int = 16  # screen-tile cell size in pixels (restir_2d)
    max_k_pool: int = 32  # capacity of pool.k_pool
    bayer_n: int = 4  # N x N Bayer subframes coordinate the pool fill
    cell_space: str = "screen"  # screen: tiles of pool_tile px (restir_2d); world: hash grid (restir_3d)
    hash_capacity: int = 0  # world cells in the hash table (a power of two; 0: hashgrid.auto_capacity)
    read_convention: str = "reader_eval"  # reader_eval | conv_b_writer_pdf | conv_a (restir/pool.py)
    # Pool fill.  prepass: before the main pass reads, this Bayer phase's writers also run K-RIS with
    # ``k_pre`` local candidates from ``prepass_sampler`` (shading-agnostic by default) and insert the
    # winners in a second set of slots (the notebook's wsCellPoolPrePass; off is canonical).
    prepass: bool = False
    prepass_sampler: str = "pdf_mipmap"
    max_k_pre: int = 64  # capacity of k_pre
    # Failed approaches kept as switches (the notebook's diagnoses): fresh = False is "pool-only" (the
    # pixel reservoir draws from the pool alone; fresh winners still fill it); insert = "bitterli_ris"
    # resamples the writer's winner into the slot's reservoir with the writer's target instead of
    # overwriting the slot.
    fresh: bool = True
    insert: str = "overwrite"

    def __post_init__(self):
        for k in ("max_local", "max_infinite", "max_env", "max_brdf"):
            v = getattr(self, k)
            if not isinstance(v, int) or not 0 <= v <= 1024:
                raise RestirConfigError(f"restir.{k}={v!r} must be an integer in [0, 1024]")
        if self.bias_temporal not in BIAS_TEMPORAL:
            raise RestirConfigError(f"restir.bias_temporal={self.bias_temporal!r} is not one of {BIAS_TEMPORAL}")
        if self.bias_spatial not in BIAS_SPATIAL:
            raise RestirConfigError(f"restir.bias_spatial={self.bias_spatial!r} is not one of {BIAS_SPATIAL}")
        if not 1 <= self.max_spatial_samples <= MAX_SPATIAL_SAMPLES:
            raise RestirConfigError(f"restir.max_spatial_samples={self.max_spatial_samples} outside [1, {MAX_SPATIAL_SAMPLES}]")
        if not 1 <= self.max_spatial_iterations <= 16:
            raise RestirConfigError(f"restir.max_spatial_iterations={self.max_spatial_iterations} outside [1, 16]")
        if self.pool and not (1 <= self.slots_per_cell <= 4096 and 1 <= self.max_k_pool <= 4096 and self.pool_tile >= 1):
            raise RestirConfigError("pool: slots_per_cell in [1, 4096], max_k_pool in [1, 4096], pool_tile >= 1")
        if self.read_convention not in ("reader_eval", "conv_b_writer_pdf", "conv_a"):
            raise RestirConfigError(f"pool.read_convention={self.read_convention!r} is not one of "
                                    "('reader_eval', 'conv_b_writer_pdf', 'conv_a')")
        if self.prepass_sampler not in SAMPLERS:
            raise RestirConfigError(f"pool.prepass_sampler={self.prepass_sampler!r} is not one of {SAMPLERS}")
        if not 1 <= self.max_k_pre <= 1024:
            raise RestirConfigError(f"pool.max_k_pre={self.max_k_pre} outside [1, 1024]")
        if self.insert not in POOL_INSERT:
            raise RestirConfigError(f"pool.insert={self.insert!r} is not one of {POOL_INSERT}")
        if self.cell_space not in ("screen", "world"):
            raise RestirConfigError(f"restir.cell_space={self.cell_space!r} is not one of ('screen', 'world')")
        for k in ("tile_count", "tile_size", "bayer_n", "hash_capacity"):
            v = getattr(self, k)
            if k == "hash_capacity" and v == 0:
                continue
            if v < 1 or v & (v - 1):
                raise RestirConfigError(f"restir.{k}={v} must be a power of two >= 1")


@pytree_dataclass
class RestirParams:
    n_local: jax.Array  # () int32 local-light candidates (<= max_local)
    n_infinite: jax.Array  # () int32
    n_env: jax.Array  # () int32
    n_brdf: jax.Array  # () int32
    m_cap: jax.Array  # () float maxHistoryLength (temporal M clamp = m_cap * M_current)
    normal_threshold: jax.Array  # () cos: neighbours with dot(n, n') below are rejected (0.5)
    depth_threshold: jax.Array  # () relative depth difference allowed (0.1)
    spatial_radius: jax.Array  # () pixels (30 Falcor, 32 RTXDI)
    spatial_samples: jax.Array  # () int32 neighbours per spatial pass (<= max_spatial_samples)
    spatial_iterations: jax.Array  # () int32 spatial passes (<= max_spatial_iterations)
    disocclusion_boost: jax.Array  # () int32 neighbours when the centre's M < m_cap
    boiling_strength: jax.Array  # () in [0, 1]; 0 = off
    k_pool: jax.Array  # () int32 pool draws per pixel (<= max_k_pool, <= slots_per_cell)
    footprint_px: jax.Array  # () world cell size in pixels at the shading point (restir_3d; 0 = no pool)
    k_pre: jax.Array  # () int32 pre-pass local candidates per writer (<= max_k_pre; pool.prepass only)


def make_restir_params(n_local=24, n_infinite=8, n_env=8, n_brdf=1, m_cap=20.0, normal_threshold=0.5,
                       depth_threshold=0.1, spatial_radius=30.0, spatial_samples=1, spatial_iterations=5,
                       disocclusion_boost=1, boiling_strength=0.0, k_pool=16, footprint_px=16.0, k_pre=32) -> RestirParams:
    i = lambda v: jnp.asarray(v, dtype=jnp.int32)  # noqa: E731
    f = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    return RestirParams(n_local=i(n_local), n_infinite=i(n_infinite), n_env=i(n_env), n_brdf=i(n_brdf),
                        m_cap=f(m_cap), normal_threshold=f(normal_threshold), depth_threshold=f(depth_threshold),
                        spatial_radius=f(spatial_radius), spatial_samples=i(spatial_samples),
                        spatial_iterations=i(spatial_iterations), disocclusion_boost=i(disocclusion_boost),
                        boiling_strength=f(boiling_strength), k_pool=i(k_pool), footprint_px=f(footprint_px),
                        k_pre=i(k_pre))


def check_params(st: RestirStatic, p: dict) -> None:
    """Validate traced knob values (host side) against the static capacities; clear messages."""
    caps = {"n_local": st.max_local, "n_infinite": st.max_infinite, "n_env": st.max_env, "n_brdf": st.max_brdf,
            "spatial_samples": st.max_spatial_samples, "spatial_iterations": st.max_spatial_iterations,
            "disocclusion_boost": MAX_SPATIAL_SAMPLES}
    if st.pool:
        caps["k_pool"] = min(st.max_k_pool, st.slots_per_cell)
    if st.pool and st.prepass:
        caps["k_pre"] = st.max_k_pre
    for k, cap in caps.items():
        if k in p and not (0 <= int(p[k]) <= cap):
            raise RestirConfigError(f"restir.{k}={p[k]} outside [0, {cap}] (its static capacity)")
    if "m_cap" in p and not (p["m_cap"] >= 1):
        raise RestirConfigError(f"restir.m_cap={p['m_cap']} must be >= 1")
    if "boiling_strength" in p and not (0 <= p["boiling_strength"] <= 1):
        raise RestirConfigError(f"restir.boiling_strength={p['boiling_strength']} outside [0, 1]")
    if "footprint_px" in p and not (0 <= p["footprint_px"] <= 1e4):
        raise RestirConfigError(f"pool.footprint_px={p['footprint_px']} outside [0, 1e4] (0 disables the pool)")
    if "spatial_radius" in p and not (p["spatial_radius"] >= 0):
        raise RestirConfigError(f"restir.spatial_radius={p['spatial_radius']} must be >= 0")
    if "normal_threshold" in p and not (-1 <= p["normal_threshold"] <= 1):
        raise RestirConfigError(f"restir.normal_threshold={p['normal_threshold']} outside [-1, 1]")
    if "depth_threshold" in p and not (p["depth_threshold"] >= 0):
        raise RestirConfigError(f"restir.depth_threshold={p['depth_threshold']} must be >= 0")


_R2D = dict(n_local=8, n_infinite=4, n_env=4, n_brdf=0, m_cap=5.0, spatial_radius=30.0, spatial_samples=1,
            spatial_iterations=1, disocclusion_boost=1, boiling_strength=0.0, k_pool=16)

PRESETS = {
    # The notebook's "RTXDI's exact data structure": pixel reservoir + screen-space tile pool, its knobs
    # named as the cell-pool variant's (pool.k_pool 16, pool.m_cap 5, slots 128, Bayer 4x4), fresh
    # shading-conditional candidates from the light BVH, spatial reuse 1 x 1 at radius 30, Basic.
    "restir_2d": (
        RestirStatic(max_local=8, max_infinite=4, max_env=4, max_brdf=0, local_sampler="light_bvh",
                     presampled_tiles=False, bias_temporal="basic", bias_spatial="basic", max_spatial_samples=4,
                     max_spatial_iterations=1, pool=True, slots_per_cell=128, pool_tile=16, max_k_pool=32, bayer_n=4),
        dict(_R2D),
    ),
    # World-space cell pool addressed by the multilevel hash grid, entry level from the pixel footprint
    # (pool.footprint_px = 16: a cell spans one 16 px screen tile at the shading point).
    "restir_3d": (
        RestirStatic(max_local=8, max_infinite=4, max_env=4, max_brdf=0, local_sampler="light_bvh",
                     presampled_tiles=False, bias_temporal="basic", bias_spatial="basic", max_spatial_samples=4,
                     max_spatial_iterations=1, pool=True, slots_per_cell=128, max_k_pool=32, bayer_n=4,
                     cell_space="world", hash_capacity=0),
        dict(_R2D, footprint_px=16.0),
    ),
    "rtxdi_falcor": (
        RestirStatic(max_local=24, max_infinite=8, max_env=8, max_brdf=1, local_sampler="pdf_mipmap",
                     presampled_tiles=True, bias_temporal="basic", bias_spatial="basic", max_spatial_samples=8,
                     max_spatial_iterations=5, permutation_sampling=False),
        dict(n_local=24, n_infinite=8, n_env=8, n_brdf=1, m_cap=20.0, spatial_radius=30.0, spatial_samples=1,
             spatial_iterations=5, disocclusion_boost=1, boiling_strength=0.0),
    ),
    "rtxdi_library": (
        RestirStatic(max_local=8, max_infinite=1, max_env=1, max_brdf=1, local_sampler="uniform",
                     presampled_tiles=False, bias_temporal="raytraced", bias_spatial="basic",
                     max_spatial_samples=8, max_spatial_iterations=1, permutation_sampling=True),
        dict(n_local=8, n_infinite=1, n_env=1, n_brdf=1, m_cap=20.0, spatial_radius=32.0, spatial_samples=1,
             spatial_iterations=1, disocclusion_boost=8, boiling_strength=0.2),
    ),
}
