"""``pt``: the multibounce path tracer (pathtracing.md §0–1): NEE + BSDF-sampling MIS at every vertex.

Conventions (§0).  Vertices: x_0 camera, x_1 the primary hit (the G-buffer), x_2, ...  **b =
``pt.bounces`` = the number of indirect bounces** = the number of vertices after x_1 that receive
next-event estimation: NEE runs at x_1 ... x_{b+1}; the BSDF ray leaving x_{b+1} is traced only to
collect emission (as ``vanilla``'s BSDF ray at x_1).  The longest path has b + 2 edges.  b = 0 is direct
light only and equals ``vanilla`` bit for bit (both call ``vanilla.shade_vertex`` at x_1).

| restirjax | pbrt-v4 ``PathIntegrator`` | Mitsuba 3 ``path`` |
|---|---|---|
| ``pt.bounces`` = b | ``maxdepth`` = b + 1 (1 = direct lighting; default 5) | ``max_depth`` = b + 2 (1 = visible emitters, 2 = direct; default -1 = inf) |
| RR decides the continuation from x_j for j >= ``pt.rr_start`` | continuation from x_j rouletted for j >= 2 (``depth > 1``), only when max beta < 1 | ``rr_depth`` (default 5) = rr_start |
| survival P = min(``pt.rr_pmax``, max_c beta) | P = min(1, max_c beta) | P = min(0.95, max_c beta eta^2) |

Estimator (§1.1): I = L_e(x_1 -> x_0) + sum_{j=1}^{b+1} beta_j (D_j + E_{j+1}), with D_j the NEE term at
x_j (light pmf of the scene's sampler ``RenderConfig.sampler`` conditioned on (x_j, n_j), power-heuristic
MIS against the BSDF pdf for triangle and environment lights, weight 1 for point lights and the sun)
and E_{j+1} the emission the BSDF ray from x_j finds (MIS-weighted against the same light pmf, divided
by the roulette's survival P_j).  Throughput beta_{j+1} = beta_j f cos / (p_b P_j).  Emitters scatter like
any surface; the sun is NEE-only; a miss sees the environment.

Russian roulette (§1.4): at x_j with ``pt.rr`` and j >= ``pt.rr_start``, P_j = min(``pt.rr_pmax``,
max_c(beta_j * f cos / p_b)); the BSDF ray (continuation *and* its emission) survives iff u < P_j.  The
MIS densities ignore P_j.  P_j = 1 elsewhere (rr_start >= 2 keeps b = 0 = vanilla).

Wavefront (§1.5): lanes = pixels.  x_1 is shaded outside the loop (it is vanilla's vertex); x_2 ...
x_{b+1} run in one ``lax.while_loop`` with b traced up to the static ``pt.max_bounces``, so a sweep over
b (and over every ``PTParams`` field) compiles once and the body is traced once.  Every random number is
a function of (seed, frame, stream, vertex j, pixel): j = 1 uses ``rng.NEE_SAMPLE`` / ``rng.BSDF_SAMPLE``
exactly as vanilla; j >= 2 draws (N, 3) tables from ``rng.PT_NEE_SAMPLE`` / ``rng.PT_BSDF_SAMPLE`` at
index j; the roulette draws ``rng.PT_RR_DRAW`` at index j.  Nothing depends on lane order.

Lane compaction (static ``pt.compact``, off by default): at the start of a vertex, when the live lanes fit the
next static size of ``compaction_sizes`` (N, N/4, ... >= ``pt.compact_min_lanes``), they are stably partitioned
to the front (a cumsum scatter, as ``accel/bvh.py``), every per-lane array and the lane's pixel ``pix`` with
them, and the vertex runs on that prefix (``lax.switch`` over the sizes: one compiled branch each).  Draws inside
a prefix are the pixels' rows of the full tables (``rng.lanes``), pool writers are tie-broken by pixel, and the
radiance is scattered back to pixel order once at the end.  Counters, the per-vertex table and the pool are
identical with and without; the image agrees to a few ulps (XLA's FMA contraction follows its fusions, which
differ between a prefix and the full array).  Refused with the visibility cache at secondary vertices.

Counters: ``vis_queries`` (live vertices), ``shadow_rays`` and ``bsdf_rays`` are sums over the vertices; the
per-bounce table (``VERTEX_FIELDS``: alive, shadow_rays, bsdf_rays, rr_kills at each vertex x_{k+1}, k = 0 ...
max_bounces) reaches the render's stats as ``pt_{field}_b{k}`` (``render.stats_summary``).  ``pt.only_bounce``
= k renders only bounce k's terms beta_{k+1} (D_{k+1} + E_{k+2}) of the same paths (§1.6).

DI at secondary vertices (§1.2, static ``pt.di_secondary``): ``vanilla`` (the vertex routine above at every
vertex) or ``ris`` (``ris_vertex``: fresh RIS over ``pt.n_local_secondary`` candidates from the light sampler,
stream ``rng.PT_DI_SAMPLE`` at index j * 32 + i, one shadow ray; ``pt.di_mis`` none: no MIS with the BSDF ray,
which then adds no emission and is not traced at x_{b+1}; proxy: power heuristic with the sampler's density
pmf pdf_omega on both sides).  ``pool`` (§3.1, ``pool_vertex``): the fresh RIS (M = 1) merged with
``pt.k_pool_secondary`` slots of x_j's cell of the previous frames' restir_3d pool (reader-evaluated targets, Basic
MIS against the writers), one shadow ray, no MIS with the BSDF ray.  x_j's cell comes from the lane's footprint
(``restir/levels.py``, §2: ``pt.level_rule`` camera / primary / cone / pdf / fixed, ``pt.level_bias`` at j >= 2,
``pt.level_dither``, ``pt.jitter``, ``pt.read_fallback``; stream ``rng.PT_CELL_DRAW``), slots from
``rng.PT_POOL_READ``.  Writers: x_1's Bayer-phase pixels (with ``pt.di_primary = restir_3d`` its own pool pass,
else ``rtxdi.pool_fill``) and, with ``pt.pool_write_depth`` != 1, the same pixels' x_j (``pool_write``).  Reads
see the previous frame's pool (the frame's inserts land in the next state), so nothing depends on lane order.
``pt.key_normal`` keys every cell of the pool by the normal octant too, and ``pt.write_levels`` makes every writer
also insert at that many coarser levels (§2's multilevel fill; ``pool.Addressing``).  Slots record their write
frame, and ``pt.pool_max_age`` (traced; 0 = never) makes secondary reads skip older ones (§3.1 item 6).

Radiance control variate (static ``pt.cv.mode``, ``integrators/cv.py``; pathtracing.md §3.4 CV-L): before x_j,
j >= ``pt.cv.start``, is shaded, ``rad`` adds beta_j alpha g (1 - B/q) and continues with beta_j B/q (B = 0 ends the
lane there; stream ``rng.PT_CV_DRAW`` at index j); ``biased_terminate`` adds beta_j g and ends trusted lanes whose
path spread exceeds the cell.  The cells are the previous frames' (``FrameState.cv``); this frame's Bayer-phase
lanes record R̂ for the next.  With ``pt.only_bounce`` = k the CV term at x_j counts as bounce j - 1's (the sum over
k still is the full image); the per-bounce table's ``cv_skips`` counts the lanes it ended.

ReSTIR DI at x_1 (static ``pt.di_primary`` = restir_3d | rtxdi_falcor): that variant's passes (``render.passes``)
run after the G-buffer with all its knobs; their radiance is L_e + D_1 and the path continues from x_1 with
vanilla's BSDF sample (its emission is not collected: the ReSTIR estimate has BRDF candidates of its own).  b = 0
is that variant's image.

Visibility cache (pathtracing.md §3.2, viscache.md §3.4): ``pt`` is a cache host (``viscache.config.HOSTS``,
ladder ``features: [viscache]``).  x_1's NEE shadow ray asks the cache as vanilla does (stage ``nee``, vertex
0: b = 0 with the cache is vanilla with the cache, bit for bit).  x_j, j >= 2, asks it as stage ``nee``,
vertex k = j - 1 (a traced index: the trace decision's stream is keyed by (seed, frame, stage, vertex), the
receiver cell adds ``viscache.pt_level_offset`` levels at k >= 1), gated by the static ``pt.vis_secondary``
(a ``VisCacheStatic`` field, so consumed only with the cache on): ``off`` -- x_{j >= 2} always trace;
``read`` -- answered, their records dropped (the table learns from x_1 only: bitwise the table of ``off``);
``readwrite`` -- the loop writes each vertex's lane records into row j - 2 of a (max_bounces, N) buffer
(rows it does not reach carry no observation) and ``pt_pass`` hands them with x_1's to the frame's one update
(one integer scatter, order-free).  The cache changes neither the path nor beta: a skip's error is scaled by
beta_j; cv_rr (V̂ = mu + B (V - mu) / q) keeps every vertex's term unbiased.  ``ris`` vertices ask it for the
winner's shadow ray the same way.  With the cache at x_{j >= 2}, ``pt.max_bounces`` <= 63 (the cache's
vertex index k < 64).  The traced ``pt.cache_depth`` = D (a ``VisCacheParams`` field, consumed with
``pt.vis_secondary != off``) limits the cache to x_j, j <= D (0: every vertex): deeper queries trace, are no
cache queries (vc_queries) and record nothing.  At x_{j >= 2} a cache that trusts nothing (ct = inf)
gives pt's radiance to float rounding, not bit for bit (its extra consumers of the light sample change XLA's
fusion of the loop body); at x_1 the vertex routine's barrier keeps the bits.
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..geometry import offset_origin
from ..knobs import checked_values, knob
from ..lights.lights import emitted, env_pdf, env_radiance, triangle_light_pdf
from ..lights.samplers import light_pmf, sample_light
from ..pipeline import Counters
from ..restir import reservoir as rs
from ..restir import hashgrid, levels
from ..restir import pool as pool_mod
from ..restir.bridge import evaluate, surface_of
from ..sampling import dot, power_heuristic, safe_div
from ..types import pytree_dataclass
from ..viscache import config as vc_config
from ..viscache import query as vc_query
from ..viscache import stage as vc_stage
from . import cv as cv_mod
from . import rtxdi
from .gbuffer import GBuffer
from .vanilla import VertexTerms, shade_vertex, vanilla_uniforms

MAX_BOUNCES = rng.PT_MAX_VERTICES - 2  # 64: NEE at j <= 65 stays inside the streams' capacity
DI_SECONDARY = ("vanilla", "ris", "pool")  # pathtracing.md §1.2, §3.1
DI_PRIMARY = ("vanilla", "restir_3d", "rtxdi_falcor")  # the DI variant at x_1 (§1.2)
DI_MIS = ("none", "proxy")
PT = ("pt",)
MAX_READ_FALLBACK = 3  # pt.read_fallback's bound (one hash lookup per coarser level tried)
MAX_WRITE_LEVELS = 3  # pt.max_write_levels' bound (one claim and insert per coarser level written)


def _pool(st) -> bool:
    return st.di_secondary == "pool"


def _cv(st) -> bool:
    return st.cv_mode != "off"


def _cv_rad(st) -> bool:
    return st.cv_mode == "rad"


def _rule(*rules):
    return lambda st: st.di_secondary == "pool" and st.level_rule in rules


class PTConfigError(ValueError):
    """A bad path-tracer setting; names the key, the value and what is allowed."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r} is not allowed: {allowed}")


@dataclasses.dataclass(frozen=True)
class PTStatic:
    """Static path-tracer structure (changing a field recompiles ``frame``)."""

    max_bounces: int = knob(8, "pt.max_bounces", "int", 0, MAX_BOUNCES, used_by=PT + ("bdpt", "restir_pt"),
                            doc="static capacity of pt.bounces (the while loop's bound; 0: no loop is compiled); "
                                "bdpt's and restir_pt's too")
    di_secondary: str = knob("vanilla", "pt.di_secondary", "choice", choices=DI_SECONDARY, used_by=PT,
                             doc="DI estimator at x_j, j >= 2: vanilla (NEE + MIS with the BSDF ray, as x_1) | ris "
                                 "(fresh K-candidate RIS from the light sampler, one shadow ray, no MIS: the BSDF ray "
                                 "leaving x_j adds no emission and is traced only to continue) | pool (the fresh RIS "
                                 "merged with pt.k_pool_secondary slots of x_j's cell of the primary-written "
                                 "restir_3d pool, Basic MIS against the writers; no MIS with the BSDF ray)")
    di_primary: str = knob("vanilla", "pt.di_primary", "choice", choices=DI_PRIMARY, used_by=PT,
                           doc="the DI estimator at x_1: vanilla (NEE + MIS, the vertex routine) | restir_3d | "
                               "rtxdi_falcor (that ReSTIR variant's passes, with its knobs, shade x_1; the BSDF ray "
                               "from x_1 then only continues the path: its emission is the ReSTIR estimate's)")
    level_rule: str = knob("camera", "pt.level_rule", "choice", choices=levels.LEVEL_RULES, used_by=PT,
                           when=_pool, when_doc="pt.di_secondary=pool",
                           doc="the grid level of x_j, j >= 2 (pathtracing.md §2): camera (the pixel footprint at "
                               "|x_j - eye|) | primary (s_1) | cone (ray cone + BSDF-lobe spread) | pdf (path "
                               "spread from the BSDF pdfs) | fixed (pt.level_fixed); at x_1 all are restir_3d's")
    level_dither: bool = knob(False, "pt.level_dither", "bool", used_by=PT, when=_pool,
                              when_doc="pt.di_secondary=pool",
                              doc="stochastic level choice floor(l) + [u < frac(l)] instead of round(l) (x_j, j >= 2)")
    compact: bool = knob(False, "pt.compact", "bool", used_by=PT,
                         doc="lane compaction (pathtracing.md §1.5): when the live lanes fit the next static size "
                             "(N, N/4, ... >= pt.compact_min_lanes) they are stably partitioned to the front and "
                             "later vertices run on that prefix; every random number is the pixel's, so the paths "
                             "and counters do not change (the image to a few ulps: FMA contraction)")
    compact_min_lanes: int = knob(8192, "pt.compact_min_lanes", "int", 1, 1 << 30, used_by=PT,
                                  when=lambda st: st.compact, when_doc="pt.compact=true",
                                  doc="the smallest compaction size (the BVH's floor, 2^13; each size is a branch "
                                      "of the compiled loop body)")
    key_normal: bool = knob(False, "pt.key_normal", "bool", used_by=PT, when=_pool, when_doc="pt.di_secondary=pool",
                            doc="the normal octant (3 sign bits, as SHaRC) joins every cell key of the pool (x_1's "
                                "writers and readers too), so opposite-facing surfaces in one cube own separate cells")
    max_write_levels: int = knob(2, "pt.max_write_levels", "int", 0, MAX_WRITE_LEVELS, used_by=PT, when=_pool,
                                 when_doc="pt.di_secondary=pool",
                                 doc="static capacity of pt.write_levels (0: no pyramid-write code is compiled)")
    max_k_pool_secondary: int = knob(16, "pt.max_k_pool_secondary", "int", 1, 4096, used_by=PT, when=_pool,
                                     when_doc="pt.di_secondary=pool",
                                     doc="static capacity of pt.k_pool_secondary (the slot loop's bound)")
    max_local_secondary: int = knob(8, "pt.max_local_secondary", "int", 1, rng.PT_DI_CANDIDATES, used_by=PT,
                                                    when=lambda st: st.di_secondary in ("ris", "pool"),
                                    when_doc="pt.di_secondary=ris|pool",
                                    doc="static capacity of pt.n_local_secondary (the RIS candidate loop's bound)")
    di_mis: str = knob("none", "pt.di_mis", "choice", choices=DI_MIS, used_by=PT,
                       when=lambda st: st.di_secondary == "ris", when_doc="pt.di_secondary=ris",
                       doc="MIS of a RIS vertex against its BSDF ray (pt.di_secondary = ris; inert with vanilla): "
                           "none (RIS weight 1, BSDF-hit emission 0) | proxy (power heuristic with the light "
                           "sampler's density pmf pdf_omega on both sides: bounded where light sampling alone "
                           "has infinite variance, e.g. next to an emitting wall)")

    cv_mode: str = knob("off", "pt.cv.mode", "choice", choices=cv_mod.MODES, used_by=PT,
                        doc="the per-cell radiance control variate at x_j, j >= pt.cv.start (pathtracing.md §3.4, "
                            "integrators/cv.py): off | rad (cell mean + Russian-rouletted residual: unbiased) | "
                            "biased_terminate (the cell mean replaces the rest of the path where the cell is trusted "
                            "and the path spread exceeds the cell: biased, a failed-approach candidate)")
    cv_cells: int = knob(0, "pt.cv.cells", "int", 0, 1 << 26, pow2=True, used_by=PT, when=_cv,
                         when_doc="pt.cv.mode=rad|biased_terminate",
                         doc="buckets of the radiance cells (24 B each: key, count, mean RGB, m2 of luminance); 0: "
                             "auto, the power of two >= half the pixel count (2^20 at 1920x1080, the spec's), at least "
                             "1024 (the per-frame update touches the whole table: a 2^20 table costs 2x a 64² frame "
                             "on the CPU)")
    cv_q_rule: str = knob("pixel", "pt.cv.q_rule", "choice", choices=cv_mod.Q_RULES, used_by=PT, when=_cv_rad,
                          when_doc="pt.cv.mode=rad",
                          doc="the CV's survival rule: cell (q = clip(kappa rho_c, q_min, 1), rho_c the cell's relative "
                              "RMS residual: the spec's) | pixel (q = clip(kappa |beta| RMS residual / the pixel's "
                              "current estimate, q_min, 1): ADRRS's efficiency-optimal survival; our definition)")
    cv_bayer_n: int = knob(2, "pt.cv.bayer_n", "int", 1, 16, used_by=PT, when=_cv,
                           when_doc="pt.cv.mode=rad|biased_terminate",
                           doc="the Bayer phase of the CV's writers: 1 in bayer_n^2 pixels records its path's R̂ a frame")

    def __post_init__(self):
        m = self.max_bounces
        if isinstance(m, bool) or not isinstance(m, int) or not 0 <= m <= MAX_BOUNCES:
            raise PTConfigError("pt.max_bounces", m, f"an integer in [0, {MAX_BOUNCES}]")
        if self.di_secondary not in DI_SECONDARY:
            raise PTConfigError("pt.di_secondary", self.di_secondary, f"one of {list(DI_SECONDARY)}")
        if self.di_primary not in DI_PRIMARY:
            raise PTConfigError("pt.di_primary", self.di_primary, f"one of {list(DI_PRIMARY)}")
        if self.di_secondary == "pool" and self.di_primary not in ("vanilla", "restir_3d"):
            raise PTConfigError("pt.di_primary", self.di_primary, "vanilla or restir_3d with pt.di_secondary=pool "
                                "(the secondary vertices read the restir_3d cell pool, which x_1 writes)")
        if self.level_rule not in levels.LEVEL_RULES:
            raise PTConfigError("pt.level_rule", self.level_rule, f"one of {list(levels.LEVEL_RULES)}")
        if not isinstance(self.compact, bool):
            raise PTConfigError("pt.compact", self.compact, "true or false")
        c = self.compact_min_lanes
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 1 << 30:
            raise PTConfigError("pt.compact_min_lanes", c, f"an integer in [1, {1 << 30}]")
        c = self.max_write_levels
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= MAX_WRITE_LEVELS:
            raise PTConfigError("pt.max_write_levels", c, f"an integer in [0, {MAX_WRITE_LEVELS}]")
        if not isinstance(self.key_normal, bool):
            raise PTConfigError("pt.key_normal", self.key_normal, "true or false")
        c = self.max_k_pool_secondary
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 4096:
            raise PTConfigError("pt.max_k_pool_secondary", c, "an integer in [1, 4096]")
        if self.cv_mode not in cv_mod.MODES:
            raise PTConfigError("pt.cv.mode", self.cv_mode, f"one of {list(cv_mod.MODES)}")
        c = self.cv_cells
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c <= 1 << 26 or c & (c - 1):
            raise PTConfigError("pt.cv.cells", c, f"0 (auto) or a power of two in [1, {1 << 26}]")
        if self.cv_q_rule not in cv_mod.Q_RULES:
            raise PTConfigError("pt.cv.q_rule", self.cv_q_rule, f"one of {list(cv_mod.Q_RULES)}")
        c = self.cv_bayer_n
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= 16:
            raise PTConfigError("pt.cv.bayer_n", c, "an integer in [1, 16]")
        if self.di_mis not in DI_MIS:
            raise PTConfigError("pt.di_mis", self.di_mis, f"one of {list(DI_MIS)}")
        c = self.max_local_secondary
        if isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= rng.PT_DI_CANDIDATES:
            raise PTConfigError("pt.max_local_secondary", c, f"an integer in [1, {rng.PT_DI_CANDIDATES}]")

    @property
    def restir_variant(self) -> str | None:
        """The ReSTIR preset whose static structure and knobs this path tracer uses (None: none): its primary DI
        variant, or restir_3d for the cell pool that ``pt.di_secondary = pool`` reads."""
        if self.di_primary != "vanilla":
            return self.di_primary
        return "restir_3d" if self.di_secondary == "pool" else None

    @property
    def pool_fill(self) -> bool:
        """x_1 runs no ReSTIR but its Bayer-phase writers fill the restir_3d pool (vanilla DI at x_1, pool at x_j)."""
        return self.di_primary == "vanilla" and self.di_secondary == "pool"


@pytree_dataclass
class PTParams:
    """Traced path-tracer knobs (a sweep over any of them never recompiles)."""

    bounces: jax.Array = knob(4, "pt.bounces", "int", 0, MAX_BOUNCES, used_by=PT + ("bdpt", "restir_pt"),
                              doc="b: indirect bounces, NEE at x_1 ... x_{b+1} (0: direct light only = vanilla; "
                                  "pbrt maxdepth = b + 1, Mitsuba max_depth = b + 2); at most pt.max_bounces.  "
                                  "bdpt: paths of at most b + 2 edges (s + t <= b + 3), pt's path set")
    rr: jax.Array = knob(True, "pt.rr", "bool", used_by=PT, doc="Russian roulette on the continuation")
    rr_start: jax.Array = knob(3, "pt.rr_start", "int", 1, MAX_BOUNCES + 1, used_by=PT,
                               when_params=lambda p: bool(p.rr), when_doc="pt.rr=true",
                               doc="first vertex j whose continuation is rouletted (>= 2 keeps b = 0 = vanilla)")
    rr_pmax: jax.Array = knob(0.95, "pt.rr_pmax", "float", 1e-6, 1.0, used_by=PT,
                              when_params=lambda p: bool(p.rr), when_doc="pt.rr=true",
                              doc="survival cap: P = min(rr_pmax, max_c beta) (0.95 as Mitsuba, 1 ~ pbrt); the spec's "
                                  "(0, 1] floored at 1e-6 so a survivor's weight 1/P stays finite in float32")
    only_bounce: jax.Array = knob(-1, "pt.only_bounce", "int", -1, MAX_BOUNCES, used_by=PT + ("bdpt",),
                                  doc="k >= 0: keep only the paths with exactly k indirect bounces, "
                                      "beta_{k+1} (D_{k+1} + E_{k+2}) (no visible emission); -1: all.  The paths "
                                      "and counters do not change, so the images of k = 0 ... b plus L_e sum to "
                                      "the full image")
    n_local_secondary: jax.Array = knob(4, "pt.n_local_secondary", "int", 1, rng.PT_DI_CANDIDATES, used_by=PT,
                                        when=lambda st: st.di_secondary in ("ris", "pool"),
                                        when_doc="pt.di_secondary=ris|pool",
                                        doc="RIS candidates per secondary vertex (pt.di_secondary = ris or pool; inert "
                                            "with vanilla); at most pt.max_local_secondary")
    k_pool_secondary: jax.Array = knob(8, "pt.k_pool_secondary", "int", 0, 4096, used_by=PT, when=_pool,
                                       when_doc="pt.di_secondary=pool",
                                       doc="pool slots resampled at a secondary vertex (at most pool.slots_per_cell "
                                           "and pt.max_k_pool_secondary; 0: the fresh RIS alone)")
    level_bias: jax.Array = knob(0.0, "pt.level_bias", "float", -23.0, 23.0, used_by=PT, when=_pool,
                                 when_doc="pt.di_secondary=pool",
                                 doc="levels added at x_j, j >= 2 (coarser cells for > 0; x_1 keeps restir_3d's)")
    c_cone: jax.Array = knob(0.25, "pt.c_cone", "float", 1e-6, 1e6, used_by=PT, when=_rule("cone"),
                             when_doc="pt.level_rule=cone", doc="cell size per unit cone width (rule cone)")
    cone_lambert: jax.Array = knob(1.0, "pt.cone_lambert", "float", 0.0, 10.0, used_by=PT, when=_rule("cone"),
                                   when_doc="pt.level_rule=cone",
                                   doc="cone spread (rad) added by a Lambert-lobe bounce (rule cone)")
    c_pdf: jax.Array = knob(0.1, "pt.c_pdf", "float", 1e-6, 1e6, used_by=PT, when=_rule("pdf"),
                            when_doc="pt.level_rule=pdf",
                            doc="cell size per unit path spread (rule pdf; sqrt of NRC's 0.01, recalled)")
    level_fixed: jax.Array = knob(12, "pt.level_fixed", "int", 0, 23, used_by=PT, when=_rule("fixed"),
                                  when_doc="pt.level_rule=fixed", doc="the one grid level of rule fixed (cell base 2^L)")
    jitter: jax.Array = knob(0.0, "pt.jitter", "float", 0.0, 4.0, used_by=PT, when=_pool,
                             when_doc="pt.di_secondary=pool",
                             doc="tangent-plane lookup jitter at x_j, j >= 2, in units of the footprint s_j")
    pool_write_depth: jax.Array = knob(1, "pt.pool_write_depth", "int", 0, MAX_BOUNCES + 1, used_by=PT, when=_pool,
                                       when_doc="pt.di_secondary=pool",
                                       doc="vertices x_j, j <= depth, of Bayer-phase pixels write their fresh RIS "
                                           "winner into the pool (1: x_1 only; 0: every vertex); writes land in the "
                                           "next frame's pool")
    read_fallback: jax.Array = knob(0, "pt.read_fallback", "int", 0, MAX_READ_FALLBACK, used_by=PT, when=_pool,
                                    when_doc="pt.di_secondary=pool",
                                    doc="a reader whose cell at L is empty retries L+1 ... L+read_fallback")
    pool_max_age: jax.Array = knob(0, "pt.pool_max_age", "int", 0, 1 << 30, used_by=PT, when=_pool,
                                   when_doc="pt.di_secondary=pool",
                                   doc="a secondary vertex reads only slots written at most this many frames ago "
                                       "(0: any age); the slots of cells that screen coverage does not refresh "
                                       "expire (§3.1 item 6)")
    write_levels: jax.Array = knob(0, "pt.write_levels", "int", 0, MAX_WRITE_LEVELS, used_by=PT, when=_pool,
                                   when_doc="pt.di_secondary=pool",
                                   doc="every pool writer (x_1's and the secondary ones) also inserts its winner at "
                                       "L+1 ... L+write_levels (pyramid writes); at most pt.max_write_levels")
    cv_start: jax.Array = knob(2, "pt.cv.start", "int", 2, MAX_BOUNCES + 1, used_by=PT, when=_cv,
                               when_doc="pt.cv.mode=rad|biased_terminate",
                               doc="first vertex x_j that the radiance control variate may end (x_1 never)")
    cv_alpha: jax.Array = knob(1.0, "pt.cv.alpha", "float", 0.0, 1.0, used_by=PT, when=_cv_rad,
                               when_doc="pt.cv.mode=rad",
                               doc="CV coefficient: R̂' = alpha g + (B/q)(R̂ - alpha g) (0: plain Russian roulette)")
    cv_kappa: jax.Array = knob(2.0, "pt.cv.kappa", "float", 0.0, 1e6, used_by=PT, when=_cv_rad,
                               when_doc="pt.cv.mode=rad",
                               doc="survival scale: q = clip(kappa rho_c, q_min, 1), rho_c the cell's relative RMS "
                                   "residual of luminance")
    cv_q_min: jax.Array = knob(0.0625, "pt.cv.q_min", "float", 1e-6, 1.0, used_by=PT, when=_cv_rad,
                               when_doc="pt.cv.mode=rad",
                               doc="survival floor (1: the CV never ends a path: the no-CV image)")
    cv_n_min: jax.Array = knob(16, "pt.cv.n_min", "int", 1, 1 << 24, used_by=PT, when=_cv,
                               when_doc="pt.cv.mode=rad|biased_terminate",
                               doc="samples a cell needs before it is trusted (q = 1, no termination before)")
    cv_m_cap: jax.Array = knob(256, "pt.cv.m_cap", "int", 1, 1 << 24, used_by=PT, when=_cv,
                               when_doc="pt.cv.mode=rad|biased_terminate",
                               doc="a cell's count saturates here (forgetting: older frames weigh less)")
    cv_footprint_px: jax.Array = knob(8.0, "pt.cv.footprint_px", "float", 1e-3, 1e4, used_by=PT, when=_cv,
                                      when_doc="pt.cv.mode=rad|biased_terminate",
                                      doc="a radiance cell spans this many pixels at the vertex's camera distance "
                                          "(SHaRC's voxel rule; our definition)")


PARAM_DTYPES = {"bounces": jnp.int32, "rr": jnp.bool_, "rr_start": jnp.int32, "rr_pmax": jnp.float32,
                "only_bounce": jnp.int32, "n_local_secondary": jnp.int32, "k_pool_secondary": jnp.int32,
                "level_bias": jnp.float32, "c_cone": jnp.float32, "cone_lambert": jnp.float32, "c_pdf": jnp.float32,
                "level_fixed": jnp.int32, "jitter": jnp.float32, "read_fallback": jnp.int32,
                "pool_write_depth": jnp.int32, "write_levels": jnp.int32, "pool_max_age": jnp.int32,
                "cv_start": jnp.int32, "cv_alpha": jnp.float32, "cv_kappa": jnp.float32, "cv_q_min": jnp.float32,
                "cv_n_min": jnp.int32, "cv_m_cap": jnp.int32, "cv_footprint_px": jnp.float32}

# Per-bounce counters (pathtracing.md §1.6): rows of ``trace_paths``' (len(VERTEX_FIELDS), max_bounces + 1)
# int32 table; column k is vertex x_{k+1} (bounce k; column 0 is the primary hit x_1, camera rays are not
# in the table).  ``render.stats_summary`` names them ``pt_{field}_b{k}``.
VERTEX_FIELDS = (
    "alive",  # lanes with a surface at x_{k+1} (the vertex's DI queries: vis_queries summed over k)
    "shadow_rays",  # shadow rays traced at x_{k+1} (sum over k = FrameStats.shadow_rays)
    "bsdf_rays",  # BSDF rays traced from x_{k+1} (continuation or emission; sum + camera + shadow = rays)
    "rr_kills",  # lanes whose BSDF ray from x_{k+1} the roulette refused (a valid sample that was needed)
    "pool_hits",  # pt.di_secondary = pool: live lanes at x_{k+1}, k >= 1, whose cell the pool holds (reads ran)
    "cv_skips",  # pt.cv.mode != off: lanes the radiance control variate ended at x_{k+1} (not in alive)
)


def check_params(st: PTStatic, values: dict) -> dict:
    """The plain values of ``PTParams`` (declared defaults for fields not given; the default b is capped
    at ``st.max_bounces``), range-checked against their declarations and ``st`` (b <= pt.max_bounces);
    ``PTConfigError`` names the key."""
    b0 = next(f.default for f in dataclasses.fields(PTParams) if f.name == "bounces")
    out = checked_values(PTParams, values, PTConfigError, "pt",
                         {"bounces": min(b0, st.max_bounces)})  # the default b, within a smaller capacity
    if out["bounces"] > st.max_bounces:
        raise PTConfigError("pt.bounces", out["bounces"],
                            f"an integer in [0, pt.max_bounces={st.max_bounces}] (raise pt.max_bounces, a static knob)")
    for name, cap, lo in (("n_local_secondary", "max_local_secondary", 1), ("k_pool_secondary", "max_k_pool_secondary", 0),
                          ("write_levels", "max_write_levels", 0)):
        bound = getattr(st, cap)  # a traced count within its static capacity (unset: the default, capped)
        if name not in values:
            out[name] = min(out[name], bound)
        if out[name] > bound:
            raise PTConfigError(f"pt.{name}", out[name], f"an integer in [{lo}, pt.{cap}={bound}] (raise pt.{cap}, "
                                                         f"a static knob)")
    return out


def make_params(st: PTStatic | None = None, **values) -> PTParams:
    """Traced parameters from plain values (checked by ``check_params``)."""
    vals = check_params(st if st is not None else PTStatic(), values)
    return PTParams(**{k: jnp.asarray(v, dtype=PARAM_DTYPES[k]) for k, v in vals.items()})


def roulette(on, j, start, pmax, T, u):
    """Russian roulette of a continuation from vertex ``j`` (pt's rule, also bdpt's on both subpaths): survival
    P = min(``pmax``, max_c T) where ``on`` and j >= ``start`` (else 1), T (N, 3) the throughput after the
    continuation's BSDF weight; a lane survives where its uniform ``u`` < P (P = 1: always).  Returns (survive,
    1 / P on survivors and 0 elsewhere)."""
    P = jnp.where(on & (j >= start), jnp.minimum(pmax, jnp.max(T, axis=-1)), 1.0)
    survive = u < P
    return survive, jnp.where(survive, 1.0 / jnp.where(survive, P, 1.0), 0.0)


def _next_vertex(scene, g: GBuffer, wi, h, alive) -> GBuffer:
    """The surface the BSDF ray from ``g`` along ``wi`` hit (``alive`` lanes), as a G-buffer-like record."""
    f = scene.features
    tri = jnp.clip(h.tri, 0, f.n_tris - 1)
    o = offset_origin(scene, g.x, g.n, wi)  # where ``rayquery.closest`` started the ray
    x = jnp.where(alive[:, None], o + jnp.where(alive, h.t, 0.0)[:, None] * wi, 0.0)
    ng = scene.tri_normal[tri]
    n = jnp.where((dot(ng, -wi) >= 0)[:, None], ng, -ng)
    return GBuffer(hit=alive, x=x, n=n, tri=jnp.where(alive, h.tri, -1), mat=scene.tri_mat[tri], wo=-wi,
                   depth=jnp.where(alive, h.t, jnp.inf), Le=g.Le)


def compaction_sizes(n: int, min_lanes: int) -> tuple[int, ...]:
    """The static lane counts of pt.compact's loop branches: n, ceil(n/4), ... while >= ``min_lanes`` (the JAX
    BVH's factor 4)."""
    sizes = [n]
    while sizes[-1] // 4 >= min_lanes:
        sizes.append(-(-sizes[-1] // 4))
    return tuple(sizes)


def vertex_zeros(st: PTStatic) -> jax.Array:
    """An empty per-bounce counter table (len(VERTEX_FIELDS), st.max_bounces + 1)."""
    return jnp.zeros((len(VERTEX_FIELDS), st.max_bounces + 1), jnp.int32)


def _vertex_counts(t, pool_hits=None, shadow_rays=None, cv_skips=None) -> jax.Array:
    """One vertex's column of the per-bounce table, from its ``VertexTerms`` (gate extra: (1/P, kills))."""
    c = t.counters
    hits = jnp.int32(0) if pool_hits is None else jnp.sum(pool_hits).astype(jnp.int32)
    skips = jnp.int32(0) if cv_skips is None else jnp.sum(cv_skips).astype(jnp.int32)
    sh = c.shadow_rays if shadow_rays is None else shadow_rays
    return jnp.stack([c.vis_queries, sh, c.bsdf_rays, jnp.sum(t.gate[1]).astype(jnp.int32), hits, skips])


def fresh_ris(scene, g: GBuffer, sampler: str, st: PTStatic, p: PTParams, seed, frame, j) -> rs.Reservoir:
    """x_j's fresh RIS reservoir: K = ``pt.n_local_secondary`` candidates (light from ``sampler`` conditioned on
    (x_j, n_j), a uniform uv on it; source density pmf in the (light, uv) measure, target p_hat = lum(F), F = L f
    cos / pdf_omega as ``restir.bridge.evaluate``), stream ``rng.PT_DI_SAMPLE`` at index j * 32 + i; W = sum w /
    (K p_hat(y)), M = 1 on live lanes (one domain, as a restir_3d pool slot)."""
    n_px = g.hit.shape[0]
    s = surface_of(g)
    K = jnp.clip(jnp.asarray(p.n_local_secondary, jnp.int32), 1, st.max_local_secondary)
    C = rng.PT_DI_CANDIDATES

    def cand(i, r):
        u = rng.uniform(rng.PT_DI_SAMPLE, seed, frame, (n_px, 4), j * C + i, bound=rng.PT_MAX_VERTICES * C)
        light, pmf = sample_light(sampler, scene, g.x, g.n, u[:, 0])
        _F, ph, _ls, live = evaluate(scene, s, light, u[:, 1:3])
        live = live & (pmf > 0)
        return rs.stream(r, jnp.where(live, light, -1), u[:, 1:3], ph, safe_div(1.0, pmf), u[:, 3], 0.0)

    r = rs.finalize(jax.lax.fori_loop(0, K, cand, rs.empty(n_px)), 1.0, K.astype(jnp.float32))
    return r.replace(M=jnp.where(g.hit, 1.0, 0.0))


def bsdf_continuation(scene, accel, g: GBuffer, u_b, gate):
    """The BSDF sample at ``g`` (``vanilla.shade_vertex``'s: the same sample, weight and gate) and its ray, traced
    where ``gate`` lets it.  Returns (wi, p_b, f cos / p_b, traced, hit, rays, what the gate returned)."""
    wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u_b)
    cos_b = dot(g.n, wi)
    ok = g.hit & (p_b > 0) & (cos_b > 0)
    weight = bsdf_eval(scene, g.mat, g.n, g.wo, wi) * safe_div(cos_b, p_b)[:, None]
    mask, extra = gate(weight, ok)
    traced = ok & mask
    h, n_bsdf = rayquery.closest(accel, scene, g.x, g.n, wi, traced)
    return wi, p_b, weight, traced, h, n_bsdf, extra


def ris_vertex(scene, accel, g: GBuffer, sampler: str, st: PTStatic, p: PTParams, seed, frame, j, u_b, gate, qr=None):
    """x_j's terms with ``pt.di_secondary = ris`` (§1.2): the ``fresh_ris`` reservoir, one shadow ray to the
    winner: D_j = F(y) V(y) W w_l(y), unbiased over every light (p_hat > 0 wherever F > 0; E[g(Y) W] = integral
    of g).

    ``pt.di_mis = none``: w_l = 1 and the emission the BSDF ray from x_j finds has weight 0, so ``L_bsdf`` is
    0 and the ray is traced only where the path continues.  ``proxy``: w_l = h_2(q_l, p_b) at the winner and
    the BSDF-hit emission gets h_2(p_b, q_l), with the proxy density q_l = pmf(light | x_j, n_j) pdf_omega,
    evaluated the same way on both sides (vanilla's MIS; 1 and 0 for delta lights and the sun).  The BSDF
    sample, its weight and the gate are those of ``vanilla.shade_vertex``.  ``qr``: the visibility cache that
    may answer the winner's shadow ray (stage ``nee``, vertex j - 1), or None."""
    f = scene.features
    n_px = g.hit.shape[0]
    s = surface_of(g)
    proxy = st.di_mis == "proxy"
    r = fresh_ris(scene, g, sampler, st, p, seed, frame, j)
    F, _ph, ls, live = evaluate(scene, s, r.light, r.uv)
    live = live & (r.W > 0)
    ans = rayquery.shadow_cached(qr, "nee", j - 1, accel, scene, g.x, g.n, r.light, ls.wi, ls.dist, live)
    w_l = jnp.ones(n_px)
    emitters = f.n_emissive > 0 or f.has_env
    if proxy and emitters:
        li = jnp.where(r.light >= 0, r.light, 0)
        mis_able = (~ls.delta) & ((li < f.n_emissive) | (f.has_env & (li == f.env_index)))
        q_l = light_pmf(sampler, scene, g.x, g.n, li) * ls.pdf
        w_l = jnp.where(mis_able, power_heuristic(q_l, bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)), 1.0)
    L_light = rayquery.shadowed(ans, F * (r.W * w_l)[:, None], live)  # no cache: where(live & V, F W w_l, 0)

    wi, p_b, weight, traced, h, n_bsdf, extra = bsdf_continuation(scene, accel, g, u_b, gate)
    L_bsdf = jnp.zeros_like(L_light)
    if proxy and emitters:  # the emission the BSDF ray finds, weighted against the proxy density (as vanilla)
        contrib = jnp.zeros_like(L_light)
        if f.n_emissive > 0:
            hit_tri = jnp.where(traced, h.tri, -1)
            tri = jnp.clip(hit_tri, 0, f.n_tris - 1)
            cos_l = -dot(scene.tri_normal[tri], wi)
            lt = scene.tri_light[tri]
            hit_l = (hit_tri >= 0) & (lt >= 0)
            q = light_pmf(sampler, scene, g.x, g.n, lt) * triangle_light_pdf(scene, lt, h.t, cos_l)
            contrib = contrib + jnp.where(hit_l[:, None], emitted(scene, hit_tri, cos_l) *
                                          power_heuristic(p_b, q)[:, None], 0.0)
        if f.has_env:
            miss = traced & (h.tri < 0)
            q = light_pmf(sampler, scene, g.x, g.n, jnp.full(n_px, f.env_index)) * env_pdf(scene, wi)
            contrib = contrib + jnp.where(miss[:, None], env_radiance(scene, wi) * power_heuristic(p_b, q)[:, None], 0.0)
        L_bsdf = jnp.where(traced[:, None], contrib * weight, 0.0)
    counters = Counters.zeros().set(vis_queries=jnp.sum(g.hit), bsdf_rays=n_bsdf) + ans.counters
    return VertexTerms(L_light, L_bsdf, counters, ans, wi, weight, traced, h, extra, g)


@dataclasses.dataclass(frozen=True)
class PoolView:
    """What a secondary vertex reads of the restir_3d cell pool (pathtracing.md §3.1): the previous frames'
    pool and hash keys (this frame's inserts are applied after the frame, so reads never see them), the
    pool's static slot count and read convention, and the footprint inputs of §2."""

    pool: Any  # restir.pool.Pool of the previous frame
    keys: Any  # (capacity,) uint32 hash keys of the previous frame
    slots: int  # pool.slots_per_cell (static)
    convention: str  # pool.read_convention (static)
    footprint_px: Any  # () pool.footprint_px (0: the pool is off)
    cam: Any  # this frame's camera
    height: int  # the image height (static)
    writers: Any = None  # (N,) bool: the pixels of this frame's Bayer phase (secondary writers)
    next_pool: Any = None  # the pool after x_1's inserts: secondary writers insert into it (the next frame's)
    next_keys: Any = None
    addr: Any = pool_mod.PLAIN  # the pool's addressing (normal keys, pyramid writes; ``rtxdi.pool_addressing``)
    lane_ids: Any = None  # (n,) each lane's pixel where compaction permuted the lanes (None: lane = pixel)


def _cell_point(g: GBuffer, fp, p: PTParams, st: PTStatic, base, u):
    """x_j's §2 level (dither u[:, 0]) and its jittered lookup point (u[:, 1:3])."""
    L0 = levels.level(fp.s, base, jnp.asarray(p.level_bias, jnp.float32), st.level_dither, u[:, 0])
    return L0, levels.jittered(g.x, g.n, fp.s, jnp.asarray(p.jitter, jnp.float32), u[:, 1:3])


def pool_write(scene, pv: PoolView, st: PTStatic, p: PTParams, g: GBuffer, fp, fresh: rs.Reservoir, u_w, frame, j):
    """Secondary writers (§3.1 item 3): lanes at x_j with j <= pt.pool_write_depth (0: every vertex) whose pixel is
    in this frame's Bayer phase insert their fresh winner into slot hash(pixel, frame, j) mod S of x_j's cell (its
    level as the reads', with independent dither / jitter draws ``u_w``: ``rng.PT_CELL_DRAW`` columns 3-5), claiming
    empty buckets as restir_3d's writers do (``pool.claim_slots``: one writer per slot, the largest pixel index).
    Only fresh winners are written (no M feedback).  A vertex with no writer (the default depth 1 at every x_j)
    skips the table scatters.  Returns (pool, keys, collisions)."""
    n_px = g.hit.shape[0]
    depth = jnp.asarray(p.pool_write_depth, jnp.int32)
    want = pv.writers & g.hit & ((depth == 0) | (j <= depth)) & (pv.footprint_px > 0)

    def write(P, keys):
        base = levels.base_size(scene)
        lv, x = _cell_point(g, fp, p, st, base, u_w)
        tag = pv.addr.tag(g.n)
        lane = jnp.arange(n_px, dtype=jnp.int32) if pv.lane_ids is None else pv.lane_ids
        cell, check, _ = hashgrid.lookup(keys, x, lv, base, tag)
        keys, dst, coll = pool_mod.claim_slots(keys, cell, check, want, lane, frame, pv.slots, P.res.light.shape[0], j)
        s = surface_of(g)
        pdf_w = pool_mod.writer_pdf(scene, s, fresh, pv.convention)
        P = pool_mod.insert_at(P, dst, fresh, s, pdf_w, frame)
        if pv.addr.max_write_levels:  # pyramid writes (pt.write_levels)
            P, keys, c_up = pool_mod.insert_coarser(scene, P, keys, x, lv, tag, want, lane, frame, pv.slots, fresh, s,
                                                    pdf_w, pv.addr.write_levels, pv.addr.max_write_levels, j)
            coll = coll + c_up
        return P, keys, coll

    return jax.lax.cond(jnp.any(want), write, lambda P, keys: (P, keys, jnp.int32(0)), pv.next_pool, pv.next_keys)


def cell_lookup(scene, pv: PoolView, st: PTStatic, p: PTParams, g: GBuffer, fp, u):
    """x_j's cell of the pool (§2): its level from the footprint ``fp.s`` (+ pt.level_bias; dithered with
    pt.level_dither), the point jittered by pt.jitter s_j in the tangent plane, and up to pt.read_fallback coarser
    levels tried where the cell is empty.  ``u``: (N, 3) dither, jitter u, jitter v (``rng.PT_CELL_DRAW`` columns
    0-2 at index j).  Returns (bucket (N,), found (N,) bool)."""
    base = levels.base_size(scene)
    L0, x = _cell_point(g, fp, p, st, base, u)
    tag = pv.addr.tag(g.n)
    cell, _check, found = hashgrid.lookup(pv.keys, x, L0, base, tag)
    for i in range(1, MAX_READ_FALLBACK + 1):  # static bound; pt.read_fallback (traced) says how many apply
        Li = jnp.minimum(L0 + i, hashgrid.N_LEVELS - 1)
        ci, _ck, fi = hashgrid.lookup(pv.keys, x, Li, base, tag)
        retry = ~found & fi & (i <= p.read_fallback)
        cell, found = jnp.where(retry, ci, cell), found | retry
    return cell, found


def pool_vertex(scene, accel, g: GBuffer, sampler: str, st: PTStatic, p: PTParams, seed, frame, j, u_b, gate, qr,
                pv: PoolView, fp):
    """x_j's terms with ``pt.di_secondary = pool`` (§3.1): the ``fresh_ris`` reservoir (M = 1) merged with
    k = min(pt.k_pool_secondary, slots) uniformly drawn slots of x_j's cell (``cell_lookup``) of the previous
    frames' pool, each slot's target and solid-angle pdf evaluated at x_j (reader_eval), Basic MIS against the
    writers' surfaces (restir_3d's ``pool_pass`` normalisation), then one shadow ray: D_j = F V W.  No temporal
    history, no MIS with the BSDF ray (its emission is not collected, as ``ris`` with di_mis none).  Unbiased
    under the primary pool's conditions (slots value-independent, reader-evaluated targets, MIS summing to one;
    §3.3).  Draws ``rng.PT_CELL_DRAW`` (N, 6) at index j: the read's cell draws, then the write's.  Returns
    (VertexTerms, the lanes whose cell was found, the fresh reservoir, the write's cell draws for ``pool_write``)."""
    n_px = g.hit.shape[0]
    s = surface_of(g)
    fresh = fresh_ris(scene, g, sampler, st, p, seed, frame, j)
    u = rng.uniform(rng.PT_CELL_DRAW, seed, frame, (n_px, 6), j, bound=rng.PT_MAX_VERTICES)
    cell, found = cell_lookup(scene, pv, st, p, g, fp, u[:, :3])
    on = pv.footprint_px > 0
    can_read = found & on & g.hit
    S = pv.slots
    k = jnp.where(on, jnp.minimum(jnp.asarray(p.k_pool_secondary, jnp.int32), S), 0)
    key = rng.key(rng.PT_POOL_READ, seed, frame, j, bound=rng.PT_MAX_VERTICES)
    state0 = rs.combine(rs.empty(n_px), fresh, fresh.p_hat, jnp.full((n_px,), 0.5))
    merged, q, ok, src = pool_mod.read(scene, pv.pool, S, cell, st.max_k_pool_secondary, k, state0, s, key,
                                       can_read, pv.convention, jnp.asarray(p.pool_max_age, jnp.int32), frame)
    r = pool_mod.finalize_read(scene, pv.pool, merged, q, ok, src, k, merged.p_hat * fresh.M, pv.convention)
    F, _ph, ls, live = evaluate(scene, s, r.light, r.uv)
    live = live & (r.W > 0)
    ans = rayquery.shadow_cached(qr, "nee", j - 1, accel, scene, g.x, g.n, r.light, ls.wi, ls.dist, live)
    L_light = rayquery.shadowed(ans, F * r.W[:, None], live)
    wi, _p_b, weight, traced, h, n_bsdf, extra = bsdf_continuation(scene, accel, g, u_b, gate)
    counters = Counters.zeros().set(vis_queries=jnp.sum(g.hit), bsdf_rays=n_bsdf) + ans.counters
    return (VertexTerms(L_light, jnp.zeros_like(L_light), counters, ans, wi, weight, traced, h, extra, g), can_read,
            fresh, u[:, 3:])


def trace_paths(scene, accel, g: GBuffer, sampler: str, st: PTStatic, p: PTParams, seed, frame, qr=None, pv=None,
                primary=None, cvv=None):
    """Radiance (N, 3) of b-bounce paths from the G-buffer ``g``, the frame's ``Counters`` (vis_queries,
    shadow_rays, bsdf_rays and the cache's vc_* query counters summed over the vertices), x_1's shadow
    ``VisAnswer`` (its lane records and diagnostics), the per-bounce counter table (``VERTEX_FIELDS`` x
    (max_bounces + 1), column k = vertex x_{k+1}) and the lane records of x_2 ... x_{max_bounces+1}
    (``viscache.table.Records`` of max_bounces x N lanes, flattened; None unless ``qr`` is set with
    ``pt.vis_secondary = readwrite``; rows of vertices the loop did not reach carry no observation) and, with the
    pool at x_j, (pool, keys) after the secondary writers' inserts (``pool_write``; None otherwise).

    ``qr``: the frame's visibility cache (None: none).  It answers x_1's NEE shadow ray (stage ``nee``, vertex
    0, as vanilla) and, unless ``pt.vis_secondary = off``, x_j's (vertex j - 1, a traced index).

    ``p.only_bounce`` = k >= 0 keeps only the terms beta_{k+1} (D_{k+1} + E_{k+2}) (a select: the paths, their
    random numbers and the counters are those of the full image).

    ``pv``: the ``PoolView`` that ``pt.di_secondary = pool`` reads (None otherwise); the lanes carry their
    §2 footprint from x_1 on.  ``primary``: (radiance L_e + D_1, shadow rays) of the ReSTIR DI variant that
    shaded x_1 (``pt.di_primary != vanilla``): x_1 then only samples the BSDF ray that continues the path (vanilla's
    BSDF stream; its emission is not collected, the ReSTIR estimate covers it).

    ``cvv``: the ``cv.CVView`` of ``pt.cv.mode != off`` (None otherwise); the return then has a seventh entry, the
    frame's CV records (bucket, checksum, valid, R̂, pixel) for ``cv.update``."""
    f = scene.features
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    only = jnp.asarray(p.only_bounce, jnp.int32)
    if f.n_lights == 0:  # nothing emits: vanilla's answer (black without visible emission)
        n_hit = jnp.sum(g.hit).astype(jnp.int32)
        out = (jnp.where(only < 0, g.Le, zero3), Counters.zeros().set(vis_queries=n_hit), None,
               vertex_zeros(st).at[0, 0].set(n_hit), None, None)
        return out + ((None,) if cvv is not None else ())
    emitters = f.n_emissive > 0 or f.has_env  # what a BSDF ray can hit
    b = jnp.clip(jnp.asarray(p.bounces, jnp.int32), 0, st.max_bounces)
    bound = st.max_bounces + 2  # vertex indices j in [1, max_bounces + 1]

    def keep(j):
        """Whether vertex x_j's terms (bounce j - 1) go into the image."""
        return (only < 0) | (only == j - 1)

    def gate_at(j, beta, collect=emitters):
        """The BSDF ray from x_j: traced where it may continue (j <= b) or find emission (``collect``: x_j's DI
        estimator weights that emission), and where it survives the roulette.  Returns (mask, (1/P, kills))."""
        u_rr = rng.uniform(rng.PT_RR_DRAW, seed, frame, beta.shape[:1], j, bound=bound)

        def gate(weight, ok):
            survive, inv_p = roulette(p.rr, j, p.rr_start, p.rr_pmax, beta * weight, u_rr)
            need = (j <= b) | collect
            return survive & need, (inv_p, ok & need & ~survive)
        return gate

    def footprint_step(fp, g, terms, g_n, u_b):
        """The footprint at x_{j+1} (§2) from x_j's and the BSDF ray that reached it."""
        rule = st.level_rule
        pdf_b = bsdf_pdf(scene, g.mat, g.n, g.wo, terms.wi) if rule == "pdf" else None
        spread = levels.lobe_spread(scene, g.mat, u_b[:, 2], p.cone_lambert) if rule == "cone" else None
        return levels.advance(rule, fp, p, t=jnp.where(g_n.hit, terms.hit.t, 0.0), x_next=g_n.x, n_next=g_n.n,
                              wi=terms.wi, pdf_b=pdf_b, spread=spread, eye=pv.cam.origin, cam=pv.cam,
                              height=pv.height, footprint_px=pv.footprint_px, base=levels.base_size(scene))

    def step(j, g, beta, terms):
        """beta_{j+1} and x_{j+1} (alive lanes) after the BSDF ray of x_j."""
        alive = terms.traced & (terms.hit.tri >= 0) & (j <= b)
        beta_n = beta * terms.weight * terms.gate[0][:, None]
        alive = alive & jnp.any(beta_n > 0, axis=-1)
        return _next_vertex(scene, g, terms.wi, terms.hit, alive), jnp.where(alive[:, None], beta_n, 0.0)

    one = jnp.ones((n_px, 3), jnp.float32)
    _u_l, u_b1 = vanilla_uniforms(scene, seed, frame, n_px, need_bsdf=True)
    if primary is None:  # ---- x_1: vanilla's vertex (its streams, its order of summation) ----
        t1 = shade_vertex(scene, accel, g, sampler, _u_l, u_b1, qr, 0, gate=gate_at(1, one))
        g = t1.g  # through the routine's fusion barrier, as vanilla reads it
        # only_bounce: selects (exact), so at -1 the sums are vanilla's, bit for bit
        L = jnp.where(only < 0, g.Le, zero3) + jnp.where(g.hit[:, None] & keep(1),
                                                          t1.L_light + t1.L_bsdf * t1.gate[0][:, None], zero3)
        counters = t1.counters
        per_vertex = vertex_zeros(st).at[:, 0].set(_vertex_counts(t1))
    else:  # ---- x_1 shaded by the ReSTIR DI passes: only its continuation here ----
        L1, sh1 = primary
        wi, _p_b, weight, traced, h, n_bsdf, extra = bsdf_continuation(scene, accel, g, u_b1,
                                                                       gate_at(1, one, collect=False))
        counters = Counters.zeros().set(vis_queries=jnp.sum(g.hit), bsdf_rays=n_bsdf)
        t1 = VertexTerms(zero3, zero3, counters, None, wi, weight, traced, h, extra, g)
        L = jnp.where(only < 0, L1, jnp.where(keep(1) & g.hit[:, None], L1 - g.Le, zero3))
        per_vertex = vertex_zeros(st).at[:, 0].set(_vertex_counts(t1, shadow_rays=sh1))
    if st.max_bounces == 0:
        return (L, counters, t1.ans, per_vertex, None, None) + ((None,) if cvv is not None else ())
    g2, beta2 = step(1, g, one, t1)
    biased = st.cv_mode == "biased_terminate"

    def spread_step(a, g, terms, g_n):
        """The path spread at x_{j+1} (levels' pdf rule, unscaled) from x_j's: + t / sqrt(p_b |cos_{j+1}|)."""
        pdf_b = bsdf_pdf(scene, g.mat, g.n, g.wo, terms.wi)
        d = jnp.where(g_n.hit, terms.hit.t, 0.0) / jnp.sqrt(jnp.maximum(pdf_b * jnp.abs(dot(g_n.n, terms.wi)), 1e-30))
        return a + jnp.where(g_n.hit & jnp.isfinite(d), d, 0.0)

    def cv_vertex(j, gs, beta, cvl, pix_s, n):
        """The radiance CV at x_j (integrators/cv.py): before x_j is shaded, lanes with j >= cv.start add
        beta alpha g (1 - B/q) and go on with beta B/q (B = 0 ends them: no NEE at x_j); biased_terminate adds
        beta g and ends trusted lanes whose spread exceeds the cell.  Returns (g, beta, term, cvl, ended)."""
        L_all, rb, rc, rL, rbeta, a = cvl
        active = gs.hit & (j >= p.cv_start)
        bucket, check, found, size = cv_mod.cell_of(scene, cvv, gs.x, gs.n, p.cv_footprint_px)
        gbar, q, trusted = cv_mod.survival(cvv.cells, bucket, found, p, st.cv_q_rule, beta, L_all)
        if biased:
            ended = active & trusted & (a >= size)
            term = jnp.where(ended[:, None], beta * gbar, 0.0)
            beta_n = jnp.where(ended[:, None], 0.0, beta)
        else:
            u = rng.uniform(rng.PT_CV_DRAW, seed, frame, (n,), j, bound=bound)
            q = jnp.where(active, q, 1.0)
            keep_b = u < q  # q = 1: always
            inv = jnp.where(keep_b, 1.0 / q, 0.0)
            ended = active & ~keep_b
            term = jnp.where(active[:, None], beta * (jnp.asarray(p.cv_alpha, jnp.float32) * gbar) *
                             (1.0 - inv)[:, None], 0.0)
            beta_n = jnp.where(active[:, None], beta * inv[:, None], beta)
        gs = gs.replace(hit=gs.hit & ~ended)
        rec = cvv.writers[pix_s] & gs.hit & active & (rb < 0)  # the lane's first CV vertex where it goes on
        rb = jnp.where(rec, bucket, rb)
        rc = jnp.where(rec, check, rc)
        rL = jnp.where(rec[:, None], L_all + term, rL)
        rbeta = jnp.where(rec[:, None], beta_n, rbeta)
        return gs, beta_n, term, (L_all, rb, rc, rL, rbeta, a), ended
    fp2 = None
    if pv is not None:  # the footprint at x_1 (restir_3d's) and at x_2
        fp2 = footprint_step(levels.start(pv.cam, g.depth, pv.height, pv.footprint_px), g, t1, g2, u_b1)

    # the cache at x_{j >= 2} (pathtracing.md §3.2): off -> no querier; read -> answered, records dropped;
    # readwrite -> every vertex's records, one buffer row per vertex, into the frame's one update
    qr_sec = qr if qr is not None and qr.vc.vis_secondary != "off" else None
    write = qr_sec is not None and qr.vc.vis_secondary == "readwrite" and qr.vc.answers("nee")
    if qr_sec is not None and st.max_bounces + 1 > vc_config.MAX_VERTICES:
        raise PTConfigError("pt.max_bounces", st.max_bounces,
                            f"at most {vc_config.MAX_VERTICES - 1} with the visibility cache at secondary vertices "
                            f"(pt.vis_secondary != off: the cache's vertex index k = j - 1 < {vc_config.MAX_VERTICES})")
    recs = vc_query.empty_records(qr, st.max_bounces, n_px) if write else None

    # ---- x_2 ... x_{b+1}: one traced body (pt.compact: one branch per compaction size) ----
    sizes = compaction_sizes(n_px, st.compact_min_lanes) if st.compact else (n_px,)

    def cond(c):
        return (c[0] <= b + 1) & jnp.any(c[3].hit)

    def vertex(c, n):
        """x_j on lanes [0, n): every lane, or (compaction) the prefix that holds the live ones; lanes >= n are
        dead and keep their values.  Inside a prefix every draw is its lanes' pixels' (``rng.lanes``)."""
        j, L, beta, gj, cnt, pvt, recs, fp, wr, cvl, pix, lvl = c
        part = n < n_px
        cut = (lambda a: a[:n]) if part else (lambda a: a)
        beta_s, g_s, pix_s = cut(beta), jax.tree.map(cut, gj), cut(pix)
        fp_s = None if fp is None else jax.tree.map(cut, fp)
        cvl_s = None if cvl is None else jax.tree.map(cut, cvl)
        cv_term = ended = None
        with rng.lanes(pix_s, n_px) if part else contextlib.nullcontext():
            if cvl_s is not None:  # the radiance CV decides before x_j is shaded
                g_s, beta_s, cv_term, cvl_s, ended = cv_vertex(j, g_s, beta_s, cvl_s, pix_s, n)
            u_l = rng.uniform(rng.PT_NEE_SAMPLE, seed, frame, (n, 3), j, bound=bound) \
                if st.di_secondary == "vanilla" else None
            u_b = rng.uniform(rng.PT_BSDF_SAMPLE, seed, frame, (n, 3), j, bound=bound)
            qj = None
            if qr_sec is not None:  # pt.cache_depth: the cache answers x_j for j <= depth (0: every vertex)
                depth = qr_sec.p.cache_depth
                qj = qr_sec.replace(active=(depth == 0) | (j <= depth), lane_pix=pix_s if part else None)
            hits = None
            if st.di_secondary == "ris":
                t = ris_vertex(scene, accel, g_s, sampler, st, p, seed, frame, j, u_b,
                               gate_at(j, beta_s, collect=emitters and st.di_mis == "proxy"), qj)
            elif st.di_secondary == "pool":
                pv_s = dataclasses.replace(pv, writers=pv.writers[pix_s], lane_ids=pix_s) if part else pv
                t, hits, fresh, u_w = pool_vertex(scene, accel, g_s, sampler, st, p, seed, frame, j, u_b,
                                                  gate_at(j, beta_s, collect=False), qj, pv_s, fp_s)
                if wr is not None:  # secondary writers into the next frame's pool (pt.pool_write_depth)
                    P_w, K_w, coll = pool_write(scene, dataclasses.replace(pv_s, next_pool=wr[0], next_keys=wr[1]),
                                                st, p, t.g, fp_s, fresh, u_w, frame, j)
                    wr = (P_w, K_w)
                    t = t._replace(counters=t.counters.add(pool_collisions=coll))
            else:
                t = shade_vertex(scene, accel, g_s, sampler, u_l, u_b, qj, j - 1, gate=gate_at(j, beta_s))
        zero = jnp.zeros((n, 3), jnp.float32)
        # the vertex's term is rounded before it joins the path's sum (no FMA across the two, in either layout)
        if cvl_s is None:
            L_s = cut(L) + jax.lax.optimization_barrier(
                jnp.where(keep(j), beta_s * (t.L_light + t.L_bsdf * t.gate[0][:, None]), zero))
        else:  # the CV's term joins bounce j - 1's; L_all (every bounce) feeds the CV records
            term = jax.lax.optimization_barrier(beta_s * (t.L_light + t.L_bsdf * t.gate[0][:, None]) + cv_term)
            L_s = cut(L) + jnp.where(keep(j), term, zero)
            cvl_s = (cvl_s[0] + term,) + cvl_s[1:]
        g_n, beta_n = step(j, t.g, beta_s, t)
        if fp_s is not None:
            fp_s = footprint_step(fp_s, t.g, t, g_n, u_b)
        if cvl_s is not None and biased:
            cvl_s = cvl_s[:5] + (spread_step(cvl_s[5], t.g, t, g_n),)
        pvt = jax.lax.dynamic_update_slice(pvt, _vertex_counts(t, hits, cv_skips=ended)[:, None], (0, j - 1))
        if write:  # row j - 2 holds x_j's records in pixel order (the loop visits each j once)
            recs = jax.tree.map(lambda buf, r: buf.at[j - 2, pix_s].set(r) if part else buf.at[j - 2].set(r),
                                recs, t.ans.rec)
        put = (lambda full, a: full.at[:n].set(a)) if part else (lambda full, a: a)
        gj = jax.tree.map(put, gj, g_n)
        fp = None if fp is None else jax.tree.map(put, fp, fp_s)
        cvl = None if cvl is None else jax.tree.map(put, cvl, cvl_s)
        return j + 1, put(L, L_s), put(beta, beta_n), gj, cnt + t.counters, pvt, recs, fp, wr, cvl, pix, lvl

    def partition(c, level):
        """Live lanes (``gj.hit``) stably to the front, every per-lane array with them (``pix`` too)."""
        j, L, beta, gj, cnt, pvt, recs, fp, wr, cvl, pix, _lvl = c
        alive = gj.hit
        n_alive = jnp.sum(alive, dtype=jnp.int32)
        dest = jnp.where(alive, jnp.cumsum(alive, dtype=jnp.int32) - 1,
                         n_alive + jnp.cumsum(~alive, dtype=jnp.int32) - 1)
        perm = lambda a: jnp.zeros_like(a).at[dest].set(a)  # noqa: E731 - a bijection
        fp = None if fp is None else jax.tree.map(perm, fp)
        cvl = None if cvl is None else jax.tree.map(perm, cvl)
        return j, perm(L), perm(beta), jax.tree.map(perm, gj), cnt, pvt, recs, fp, wr, cvl, perm(pix), level

    def body(c):
        if len(sizes) == 1:
            return vertex(c, n_px)
        # the smallest static size that holds every live lane (sizes decrease; the level never goes back)
        level = jnp.sum(jnp.asarray(sizes[1:]) >= jnp.sum(c[3].hit, dtype=jnp.int32)).astype(jnp.int32)
        c = jax.lax.cond(level > c[-1], lambda c: partition(c, level), lambda c: c, c)
        return jax.lax.switch(c[-1], [functools.partial(vertex, n=m) for m in sizes], c)

    wr0 = (pv.next_pool, pv.next_keys) if pv is not None and pv.next_pool is not None else None
    pix0 = jnp.arange(n_px, dtype=jnp.int32)
    cvl0 = None
    if cvv is not None:  # (L_all, record bucket (-1: none), checksum, L_rec, beta_rec, path spread)
        a2 = spread_step(jnp.zeros((n_px,), jnp.float32), g, t1, g2) if biased else jnp.zeros((n_px,), jnp.float32)
        # L holds only pt.only_bounce's terms; L_all every bounce (x_1: vanilla's L_e + D_1 + E_2, or the ReSTIR one)
        L_all0 = primary[0] if primary is not None else \
            g.Le + jnp.where(g.hit[:, None], t1.L_light + t1.L_bsdf * t1.gate[0][:, None], zero3)
        cvl0 = (L_all0, jnp.full((n_px,), -1, jnp.int32), jnp.zeros((n_px,), jnp.uint32), zero3, zero3, a2)
    _, L, _, _, counters, per_vertex, recs, _, wr, cvl, pix, _ = jax.lax.while_loop(
        cond, body, (jnp.int32(2), L, beta2, g2, counters, per_vertex, recs, fp2, wr0, cvl0, pix0, jnp.int32(0)))
    if len(sizes) > 1:  # back to pixel order (pix is a permutation)
        L = jnp.zeros_like(L).at[pix].set(L)
    if recs is not None:
        recs = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), recs)
    if cvv is None:
        return L, counters, t1.ans, per_vertex, recs, wr
    L_all, rb, rc, rL, rbeta, _a = cvl
    R = safe_div(L_all - rL, rbeta)  # R̂ = (L_final - L_rec) / beta_rec, per channel (0 where beta_rec is)
    return L, counters, t1.ans, per_vertex, recs, wr, (rb, rc, rb >= 0, R, pix)


def pool_view(cfg, fin, v) -> PoolView | None:
    """The previous frames' restir_3d pool as ``pt.di_secondary = pool`` reads it (None for the other estimators)."""
    if cfg.pt.di_secondary != "pool":
        return None
    st = cfg.restir
    return PoolView(pool=fin.state.pool, keys=fin.state.keys, slots=st.slots_per_cell, convention=st.read_convention,
                    footprint_px=fin.params.restir.footprint_px, cam=v.cam, height=cfg.height,
                    writers=pool_mod.bayer_writers(cfg.width, cfg.height, st.bayer_n, fin.frame),
                    next_pool=v.next.pool, next_keys=v.next.keys, addr=rtxdi.pool_addressing(cfg, fin))


def cv_view(cfg, fin, v) -> cv_mod.CVView | None:
    """The previous frames' radiance cells as ``pt.cv.mode != off`` reads them (None with the CV off)."""
    if cfg.pt.cv_mode == "off":
        return None
    return cv_mod.CVView(cells=fin.state.cv, cam=v.cam, height=cfg.height,
                         writers=pool_mod.bayer_writers(cfg.width, cfg.height, cfg.pt.cv_bayer_n, fin.frame))


def pt_pass(cfg, fin, v):
    """Stage: the path tracer from the G-buffer (the radiance and its ray counts).  With ``pt.di_primary`` a
    ReSTIR variant, its passes ran before this one: their radiance ``v.L`` is x_1's L_e + D_1 and their counters
    are in ``v.counters`` (the per-bounce table's x_1 column counts their shadow rays)."""
    primary = None if cfg.pt.di_primary == "vanilla" else (v.L, v.counters.shadow_rays)
    cvv = cv_view(cfg, fin, v)
    out = trace_paths(fin.scene, fin.accel, v.g, cfg.sampler, cfg.pt, fin.params.pt, fin.params.seed, fin.frame,
                      vc_stage.querier(cfg, fin, v), pool_view(cfg, fin, v), primary, cvv)
    L, c, ans, per_vertex, recs, written = out[:6]
    if cvv is not None:  # this frame's R̂ records: the next frame's cells (readers saw only the previous ones)
        cells = cvv.cells
        if out[6] is not None:
            rb, rc, ok, R, pix = out[6]
            cells, dropped = cv_mod.update(cells, jnp.maximum(rb, 0), rc, ok, R, pix, fin.params.pt.cv_m_cap)
            c = c.add(cv_records=jnp.sum(ok), cv_drops=dropped)
        v = v.replace(next=v.next.replace(cv=cells))
    if ans is not None:
        v = vc_stage.take(cfg, v, ans, aov=True)  # x_1's records and the diagnostics AOVs
    if recs is not None:  # x_2 ... x_{max_bounces+1}: into the same update (one scatter with x_1's)
        v = v.replace(vc=v.vc + (recs,))
    if written is not None:  # the secondary writers' inserts: the next frame's pool
        v = v.replace(next=v.next.replace(pool=written[0], keys=written[1]))
    return v.replace(L=L, counters=v.counters + c, pt_vertex=per_vertex)


__all__ = ["cv_view", "DI_MIS", "DI_PRIMARY", "DI_SECONDARY", "PoolView", "bsdf_continuation", "cell_lookup", "fresh_ris",
           "pool_vertex", "pool_view", "MAX_BOUNCES", "PTConfigError", "PTParams", "PTStatic", "VERTEX_FIELDS", "check_params", "make_params",
           "pt_pass", "ris_vertex", "roulette", "trace_paths", "vertex_zeros"]
