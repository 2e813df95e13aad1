"""``restir_pt``: ReSTIR PT, GRIS path reuse at the primary hit (pathtracing.md §4), first version.

Estimator (§4.1).  pixel = L_e + DI(x_1) + F(Y) W.  DI(x_1) is x_1's NEE (vanilla's light stream) plus the
emission the BSDF ray from x_1 finds, power-heuristic MIS, as ``pt``'s x_1.  Y is a path reservoir's sample: an
indirect path x_0 x_1 x_2 ... x_len (len >= 3) whose last edge is NEE from x_{len-1} or the BSDF ray from x_{len-1}
hitting an emitter (or escaping to the sky).  Candidates (canonical technique): the pixel's own b-bounce path,
every NEE term and every BSDF-hit emission from x_j, j = 2 ... b + 1 (at most 2b candidates, disjoint domains:
length x technique), streamed with weight lum(F) (PSS source density 1), target p̂ = lum(F) (Rec.709).  So
E[F(Y) W] is pt's indirect sum (pt with ``pt.rr = false``: no Russian roulette, which would make a reconnected
contribution not the offset's integrand, gris.py's doc).  The light pmf is the context-free ``sampler`` (``uniform``
or ``power``): a shift keeps the last edge's light density p_l, which a vertex-conditioned pmf would change.

Random numbers (§4.3 random replay).  A path's numbers are a function of (seed, src_frame, src_pix, vertex j, kind)
(stream ``rng.RPT_PATH``: one key per lane folded from the stream's key, kind 0 the BSDF sample at x_j, 1 the NEE
sample at x_j), so any lane can regenerate the numbers of a path sampled at another pixel or in an earlier frame.
This is a deviation from §4.3's "pt's streams": those are per-frame (N, 3) tables, and a temporal sample may come
from any earlier frame.  x_1's NEE (not part of Y) draws vanilla's ``rng.NEE_SAMPLE``.

Shifts (§4.3, static ``restir_pt.shift``), base path x̄ of pixel i -> offset ȳ of pixel c (primary hit y_1):

* ``reconnection``: k = 2 for every path, y_2 = x_2, suffix kept (``gris.reconnect``: the three PSS Jacobian
  factors, the last-edge MIS recomputed from p_l where that edge starts at x_2, V(y_1, x_2) traced);
* ``replay``: k = none, every vertex re-traced from y_1 with x̄'s numbers, |J| = 1, F' = the replayed path's
  contribution at the same length and technique;
* ``hybrid`` (default): k = the first j >= 2 with rough(x_{j-1}), rough(x_j), |x_j - x_{j-1}| >= d_rc (``gris``'s
  rule; rough(x): mat_specular <= ``restir_pt.rc_spec_max`` or mat_roughness >= ``restir_pt.rc_roughness``;
  d_rc = ``restir_pt.rc_distance`` x scene scale); y_2 ... y_{k-1} replayed, then y_{k-1} -> x_k reconnected;
  no qualifying vertex: pure replay.  Invertibility is checked on the offset while it is replayed: no replayed
  index i in [2, k - 1] (pure replay: [2, len - 1]) may satisfy the rule, y_{k-1} must be rough and
  |y_{k-1} - x_k| >= d_rc; else the shift fails.

A shift fails (m = 0, F' = 0) where the replayed prefix misses, J is 0 / NaN / inf, or the new edge is occluded;
every replayed ray, reconnection ray and replayed NEE ray is traced and counted (``bsdf_rays``, ``shadow_rays``),
and ``rpt_shifts`` / ``rpt_shift_fails`` count the shifts attempted on a valid base sample and those that gave
F' = 0; ``rpt_rc_shifts`` those whose base path has a reconnection vertex (k_rc >= 2; the rest are pure replays): the
k_rc histogram folded to reconnect / replay.

Reuse (§4.4).  Temporal (static ``restir_pt.temporal``): the same pixel's reservoir of the previous frame, whose
domain is the previous frame's primary hit (kept in the state with the reservoirs; no reprojection: a shift between
the two primary hits is valid for any camera, reprojection would only make it likelier to succeed), M clamped to
``restir_pt.m_cap`` M_c, MIS ``restir_pt.temporal_mis`` (talbot: generalised balance over {current, previous},
the inverse shift of the canonical sample into the previous domain evaluated; pairwise; constant 1/M: biased).
Spatial (static ``restir_pt.spatial``): ``restir_pt.neighbours`` pixels uniform in a disc of ``restir_pt.radius`` px
(stream ``rng.RPT_NEIGHBOURS``), kept where their primary hit passes the normal (cos >= 0.5) and depth (10 %)
tests (a function of the G-buffer only, so value-independent), or (``restir_pt.neighbour_source = cell``)
``restir_pt.k_world`` pixels whose primary hit lies in the pixel's jittered world-space grid cell (``cell_neighbours``:
this frame's pixels are the pool; cells of ~``restir_pt.cell_px`` pixels), one round over the temporal outputs, MIS
``restir_pt.spatial_mis``: pairwise (2K shifts), talbot (K^2 + K shifts: every candidate shifted into every
neighbour's domain) or constant (biased).  The spatial output is the next frame's previous reservoir.

Suffix reuse (§4.4, static ``restir_pt.suffix_reuse``, off by default; step 47).  With it on, the domain splits at
x_2: the path reservoir (and so temporal and spatial reuse) keeps the length-3 candidates (last edge from x_2), and
every candidate of length >= 4 streams instead into the pixel's *suffix reservoir*, whose rc vertex is x_3 (k_rc = 3)
whatever the shift's rule.  ``suffix_gather`` then resamples, conditional on the pixel's own prefix x_0 x_1 x_2, its
own suffix reservoir (the canonical technique) and ``restir_pt.k_suffix`` suffix reservoirs of other pixels whose
x_2 lies in its jittered world-space cell (``cell_neighbours`` on the secondary vertices, cells of
``restir_pt.suffix_cell_px`` pixels at the path length to x_2), each reconnected y_2 -> x_3 (``suffix_shift``:
``gris.reconnect``'s three PSS Jacobian factors, V(y_2, x_3) traced) with pairwise MIS.  pixel = L_e + DI(x_1) +
F(Y) W + F(Y_s) W_s.  The gather is deferred by one bounce from the primary hit (at x_2) to decorrelate, as
Conditional ReSTIR's final gather; its pool is this frame's secondary vertices (nothing kept across frames).  Its
shifts count in ``rpt_shifts`` / ``rpt_shift_fails`` / ``rpt_rc_shifts`` (all reconnections).

Not implemented: a persistent world-space path-reservoir pool (§4.4's 32 slots a cell with Bayer-phase writers; ``cell`` neighbours are this
frame's pixels), DI at x_1 by a ReSTIR variant (x_1's DI is vanilla's), RIS or pool NEE inside paths, vertex-conditioned light samplers, the per-bounce
counter table.

Knobs: ``pt.bounces`` (traced) and ``pt.max_bounces`` (static) are shared with ``pt`` (rows are scored against pt's
reference at their b); the rest are ``restir_pt.*``.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..knobs import checked_values, knob
from ..lights.lights import emitted, env_pdf, env_radiance, sample_li, triangle_light_pdf
from ..lights.samplers import light_pmf, sample_light
from ..pipeline import Counters
from ..restir import gris, hashgrid
from ..sampling import dot, luminance, safe_div
from ..types import pytree_dataclass
from .gbuffer import GBuffer
from .pt import PTConfigError, PTParams, PTStatic, _next_vertex

RPT = ("restir_pt",)
SHIFTS = ("reconnection", "replay", "hybrid")
SPATIAL_MIS = ("pairwise", "talbot", "constant")
TEMPORAL_MIS = ("talbot", "pairwise", "constant")
NEIGHBOUR_SOURCES = ("screen", "cell")
SAMPLERS = ("uniform", "power")  # context-free light pmfs (a shift keeps the last edge's light density)
MAX_NEIGHBOURS = 16
NORMAL_COS = 0.5  # spatial neighbours: cos between primary normals (rtxdi's reprojection test)
DEPTH_REL = 0.1  # and relative depth difference
BSDF_U, NEE_U = 0, 1  # kinds of a path vertex's numbers (rng.RPT_PATH)


class RestirPTConfigError(PTConfigError):
    """A bad restir_pt setting; names the key, the value and what is allowed."""


@dataclasses.dataclass(frozen=True)
class RestirPTStatic:
    """Static restir_pt structure (changing a field recompiles ``frame``)."""

    shift: str = knob("hybrid", "restir_pt.shift", "choice", choices=SHIFTS, used_by=RPT,
                      doc="the shift mapping (pathtracing.md §4.3): reconnection (y_2 = x_2) | replay (every vertex "
                          "re-traced with the base's numbers) | hybrid (replay up to the first rough pair, then "
                          "reconnect)")
    temporal: bool = knob(True, "restir_pt.temporal", "bool", used_by=RPT,
                          doc="temporal reuse of the same pixel's previous reservoir")
    spatial: bool = knob(True, "restir_pt.spatial", "bool", used_by=RPT,
                         doc="one spatial round over restir_pt.neighbours screen-space neighbours")
    temporal_mis: str = knob("talbot", "restir_pt.temporal_mis", "choice", choices=TEMPORAL_MIS, used_by=RPT,
                             when=lambda st: st.temporal, when_doc="restir_pt.temporal=true",
                             doc="resampling MIS of the temporal pass: talbot (generalised balance) | pairwise | "
                                 "constant (1/M: biased, a labelled switch)")
    spatial_mis: str = knob("pairwise", "restir_pt.spatial_mis", "choice", choices=SPATIAL_MIS, used_by=RPT,
                            when=lambda st: st.spatial, when_doc="restir_pt.spatial=true",
                            doc="resampling MIS of the spatial pass: pairwise (2K shifts) | talbot (K^2 + K shifts) | "
                                "constant (1/M: biased)")
    max_neighbours: int = knob(6, "restir_pt.max_neighbours", "int", 1, MAX_NEIGHBOURS, used_by=RPT,
                               when=lambda st: st.spatial, when_doc="restir_pt.spatial=true",
                               doc="static capacity of restir_pt.neighbours (the spatial loop's bound)")
    neighbour_source: str = knob("screen", "restir_pt.neighbour_source", "choice", choices=NEIGHBOUR_SOURCES,
                                 used_by=RPT, when=lambda st: st.spatial, when_doc="restir_pt.spatial=true",
                                 doc="where spatial neighbours come from: screen (restir_pt.neighbours in a disc "
                                     "around the pixel) | cell (restir_pt.k_world pixels whose primary hit lies in "
                                     "the pixel's jittered world-space grid cell)")
    suffix_reuse: bool = knob(False, "restir_pt.suffix_reuse", "bool", used_by=RPT,
                              doc="conditional suffix reuse at the secondary vertex: paths longer than x_2's edges "
                                  "come from a per-frame pairwise GRIS over restir_pt.k_suffix suffixes of x_2's "
                                  "world-space cell, reconnected y_2 -> x_3 (the path reservoir keeps length 3)")

    def __post_init__(self):
        E = RestirPTConfigError
        for key, v, allowed in (("shift", self.shift, SHIFTS), ("temporal_mis", self.temporal_mis, TEMPORAL_MIS),
                                ("spatial_mis", self.spatial_mis, SPATIAL_MIS),
                                ("neighbour_source", self.neighbour_source, NEIGHBOUR_SOURCES)):
            if v not in allowed:
                raise E(f"restir_pt.{key}", v, f"one of {list(allowed)}")
        for key in ("temporal", "spatial", "suffix_reuse"):
            if not isinstance(getattr(self, key), bool):
                raise E(f"restir_pt.{key}", getattr(self, key), "true or false")
        m = self.max_neighbours
        if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= MAX_NEIGHBOURS:
            raise E("restir_pt.max_neighbours", m, f"an integer in [1, {MAX_NEIGHBOURS}]")


def _source(src: str) -> dict:
    """``knob`` arguments of a traced knob that only ``restir_pt.neighbour_source = src`` consumes."""
    return dict(when=lambda st: st.spatial and st.neighbour_source == src,
                when_doc=f"restir_pt.spatial=true and restir_pt.neighbour_source={src}")


_SOURCE = {src: _source(src) for src in NEIGHBOUR_SOURCES}


@pytree_dataclass
class RestirPTParams:
    """Traced restir_pt knobs (a sweep never recompiles)."""

    neighbours: jax.Array = knob(3, "restir_pt.neighbours", "int", 1, MAX_NEIGHBOURS, used_by=RPT,
                                 **_SOURCE["screen"],
                                 doc="spatial neighbours K (at most restir_pt.max_neighbours)")
    radius: jax.Array = knob(20.0, "restir_pt.radius", "float", 1.0, 4096.0, used_by=RPT,
                             **_SOURCE["screen"],
                             doc="spatial neighbour disc radius in pixels")
    k_world: jax.Array = knob(4, "restir_pt.k_world", "int", 1, MAX_NEIGHBOURS, used_by=RPT,
                              **_SOURCE["cell"],
                              doc="world-space neighbours per pixel (at most restir_pt.max_neighbours)")
    cell_px: jax.Array = knob(8.0, "restir_pt.cell_px", "float", 0.5, 4096.0, used_by=RPT,
                              **_SOURCE["cell"],
                              doc="world-space neighbour cell size in pixels at the pixel's depth (the grid level "
                                  "nearest to it)")
    m_cap: jax.Array = knob(20.0, "restir_pt.m_cap", "float", 1.0, 1e6, used_by=RPT,
                            when=lambda st: st.temporal, when_doc="restir_pt.temporal=true",
                            doc="temporal history cap: M_prev <- min(M_prev, m_cap M_c)")
    rc_roughness: jax.Array = knob(0.2, "restir_pt.rc_roughness", "float", 0.0, 1e3, used_by=RPT,
                                   when=lambda st: st.shift == "hybrid", when_doc="restir_pt.shift=hybrid",
                                   doc="rough(x) if mat_roughness >= this (> 1 with rc_spec_max < 0: nothing is "
                                       "rough, hybrid = replay)")
    rc_spec_max: jax.Array = knob(0.5, "restir_pt.rc_spec_max", "float", -1.0, 1.0, used_by=RPT,
                                  when=lambda st: st.shift == "hybrid", when_doc="restir_pt.shift=hybrid",
                                  doc="rough(x) if mat_specular <= this (a diffuse surface is rough)")
    rc_distance: jax.Array = knob(0.0025, "restir_pt.rc_distance", "float", 0.0, 1.0, used_by=RPT,
                                  when=lambda st: st.shift == "hybrid", when_doc="restir_pt.shift=hybrid",
                                  doc="d_rc = rc_distance x scene scale: the shortest reconnectable edge")
    k_suffix: jax.Array = knob(4, "restir_pt.k_suffix", "int", 1, rng.RPT_SUFFIX_MAX, used_by=RPT,
                               when=lambda st: st.suffix_reuse, when_doc="restir_pt.suffix_reuse=true",
                               doc="suffix reservoirs a secondary vertex gathers from its world-space cell")
    suffix_cell_px: jax.Array = knob(8.0, "restir_pt.suffix_cell_px", "float", 0.5, 4096.0, used_by=RPT,
                                     when=lambda st: st.suffix_reuse, when_doc="restir_pt.suffix_reuse=true",
                                     doc="suffix cells: ~this many pixels' footprint at the path length |x_1 - x_0| + "
                                         "|x_2 - x_1| (the grid level nearest to it)")


PARAM_DTYPES = {"neighbours": jnp.int32, "k_world": jnp.int32, "cell_px": jnp.float32, "radius": jnp.float32,
                "m_cap": jnp.float32, "rc_roughness": jnp.float32, "rc_spec_max": jnp.float32, "rc_distance": jnp.float32,
                "k_suffix": jnp.int32, "suffix_cell_px": jnp.float32}


def check_params(st: RestirPTStatic, values: dict) -> dict:
    """Plain, range-checked values of ``RestirPTParams`` (defaults for fields not given; neighbours capped at
    ``st.max_neighbours`` when not given); the error names the key."""
    out = checked_values(RestirPTParams, values, RestirPTConfigError, "restir_pt")
    used = "k_world" if st.neighbour_source == "cell" else "neighbours"
    for name in ("neighbours", "k_world"):
        if name not in values or name != used:  # the other source's count is inert (configure reports it unused)
            out[name] = min(out[name], st.max_neighbours)
        if out[name] > st.max_neighbours:
            raise RestirPTConfigError(f"restir_pt.{name}", out[name],
                                      f"an integer in [1, restir_pt.max_neighbours={st.max_neighbours}] (raise "
                                      f"restir_pt.max_neighbours, a static knob)")
    return out


def make_params(st: RestirPTStatic | None = None, **values) -> RestirPTParams:
    vals = check_params(st if st is not None else RestirPTStatic(), values)
    return RestirPTParams(**{k: jnp.asarray(v, dtype=PARAM_DTYPES[k]) for k, v in vals.items()})


# ---------------------------------------------------------------------------------------------------
# Vertex terms (one function for the canonical path and every replay: the same path gives the same F)


def path_u(seed, src_frame, src_pix, j, kind):
    """(N, 3) uniforms of vertex x_j (``kind`` BSDF_U or NEE_U) of the paths sampled at (src_frame, src_pix)."""
    return rng.lane_uniform(rng.RPT_PATH, seed, src_frame, src_pix, jnp.asarray(j, jnp.uint32) * 2 + kind, 3)


def _light_type(f, idx):
    return jnp.where(idx < f.n_emissive, gris.LIGHT_TRI, jnp.where(
        idx < f.n_local, gris.LIGHT_POINT, jnp.where(f.has_env & (idx == f.env_index), gris.LIGHT_ENV,
                                                     gris.LIGHT_SUN))).astype(jnp.int32)


def nee_at(scene, accel, g: GBuffer, sampler, u, live):
    """NEE at ``g`` (lanes ``live``): a light from ``sampler``, a point on it (``u`` (N, 3)), one shadow ray.
    Returns (F = L f cos / p_light x MIS (0 where occluded), its unshadowed MIS-free L / p_light, the light
    direction, p_b of that direction at g, p_light, light type, shadow rays, queries)."""
    f = scene.features
    idx, pmf = sample_light(sampler, scene, g.x, g.n, u[:, 0])
    ls = sample_li(scene, idx, g.x, u[:, 1:])
    cos_x = dot(g.n, ls.wi)
    fs = bsdf_eval(scene, g.mat, g.n, g.wo, ls.wi)
    p_light = pmf * ls.pdf
    rc_L = ls.L * safe_div(1.0, p_light)[:, None]
    unsh = rc_L * fs * jnp.maximum(cos_x, 0.0)[:, None]
    on = live & g.hit
    ok = on & ls.valid & (cos_x > 0) & (p_light > 0) & (luminance(unsh) > 0)
    p_b = bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)
    mis_able = (~ls.delta) & ((idx < f.n_emissive) | (f.has_env & (idx == f.env_index)))
    mis = jnp.where(mis_able, gris.h_beta(p_light, p_b, 2.0), 1.0)
    vis, rays = rayquery.shadow(accel, scene, g.x, g.n, ls.wi, ls.dist, ok)
    F = jnp.where((ok & vis)[:, None], unsh * mis[:, None], 0.0)
    return F, rc_L, ls.wi, p_b, p_light, _light_type(f, idx), rays, jnp.sum(on).astype(jnp.int32)


def bsdf_at(scene, accel, g: GBuffer, sampler, u, live, emission=True):
    """The BSDF sample at ``g`` (lanes ``live``) and its ray.  Returns (wi, p_b, f cos / p_b, the hit, the next
    vertex (a GBuffer, ``hit`` where the ray hit geometry), emission found x MIS (RGB, not x the weight), the
    emission without MIS, its light density p_l, light type, rays)."""
    f = scene.features
    n = g.hit.shape[0]
    wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u)
    cos_b = dot(g.n, wi)
    ok = live & g.hit & (p_b > 0) & (cos_b > 0)
    weight = bsdf_eval(scene, g.mat, g.n, g.wo, wi) * safe_div(cos_b, p_b)[:, None]
    weight = jnp.where(ok[:, None], weight, 0.0)
    h, rays = rayquery.closest(accel, scene, g.x, g.n, wi, ok)
    hit = ok & (h.tri >= 0)
    g_n = _next_vertex(scene, g, wi, h, hit)
    Le = jnp.zeros((n, 3), jnp.float32)
    p_l = jnp.zeros((n,), jnp.float32)
    lt = jnp.zeros((n,), jnp.int32)
    if emission and f.n_emissive > 0:
        tri = jnp.clip(h.tri, 0, f.n_tris - 1)
        cos_l = -dot(scene.tri_normal[tri], wi)
        li = scene.tri_light[tri]
        is_l = hit & (li >= 0)
        e = emitted(scene, jnp.where(is_l, h.tri, -1), cos_l)
        q = light_pmf(sampler, scene, g.x, g.n, jnp.maximum(li, 0)) * triangle_light_pdf(scene, jnp.maximum(li, 0),
                                                                                           h.t, cos_l)
        Le = jnp.where(is_l[:, None], e, Le)
        p_l = jnp.where(is_l, q, p_l)
        lt = jnp.where(is_l, gris.LIGHT_TRI, lt)
    if emission and f.has_env:
        miss = ok & (h.tri < 0)
        q = light_pmf(sampler, scene, g.x, g.n, jnp.full((n,), f.env_index)) * env_pdf(scene, wi)
        Le = jnp.where(miss[:, None], env_radiance(scene, wi), Le)
        p_l = jnp.where(miss, q, p_l)
        lt = jnp.where(miss, gris.LIGHT_ENV, lt)
    mis = gris.h_beta(p_b, p_l, 2.0)
    return wi, p_b, weight, h, g_n, Le * mis[:, None], Le, p_l, lt, rays


def _edge(scene, x, tri, b1, b2):
    """x_{j+1} re-derived from (tri, barycentrics) as the shifts derive it, and |cos θ_{j+1}| / t^2 of the edge from x
    by positions (what ``gris.reconnect`` recomputes: the stored g_rc must be its identity value)."""
    x_n, ng, _m = gris.rc_vertex(scene, tri, jnp.stack([b1, b2], -1))
    d = x_n - x
    d2 = dot(d, d)
    return safe_div(jnp.abs(dot(ng, d)), d2 * jnp.sqrt(d2)), d * safe_div(1.0, jnp.sqrt(d2))[:, None]


def visible(scene, accel, y_x, y_n, x_k, ng_k, live):
    """V(y, x_k) for the reconnection edge: a shadow ray from y's offset origin aimed at x_k's point offset towards
    y, stopping short of it (``rayquery.shadow`` aims from the offset origin at the point it is given; offsetting
    x_k as well keeps a margin of eps along x_k's normal, pbrt's SpawnRayTo).  Returns (visible, rays)."""
    d0 = x_k - y_x
    n_k = jnp.where((dot(ng_k, -d0) >= 0)[:, None], ng_k, -ng_k)
    d = x_k + n_k * scene.eps - y_x
    dist = jnp.sqrt(dot(d, d))
    wi = d * safe_div(1.0, dist)[:, None]
    return rayquery.shadow(accel, scene, y_x, y_n, wi, dist, live & (dot(y_n, wi) * dot(y_n, d0) > 0))


def _sel(m, a, b):
    return jax.tree.map(lambda x, y: jnp.where(m.reshape(m.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def _rule(scene, rp, x_prev, rough_prev, g):
    """The hybrid's rule at x_j = ``g`` (x_{j-1} at ``x_prev``, rough or not): rough(x_{j-1}) & rough(x_j) &
    |x_j - x_{j-1}| >= d_rc."""
    rough_j = gris.rough(scene, g.mat, rp.rc_spec_max, rp.rc_roughness)
    d = g.x - x_prev
    return rough_prev & rough_j & (jnp.sqrt(dot(d, d)) >= gris.rc_distance_abs(scene, rp.rc_distance)), rough_j


def _capture_in(rc, new, tri, b1, b2, p_in, gin):
    """An rc capture (tri, bary, p_prev, g_rc, omega_k, p_rc, beta_{k+1}) taking x_j as its rc vertex on lanes
    ``new``: x_j's triangle and barycentrics, p_b into x_j and |cos|/t^2 at x_j (what the shifts recompute)."""
    r_tri, r_bary, r_pprev, r_g, r_w, r_prc, r_b1 = rc
    return (jnp.where(new, tri, r_tri), jnp.where(new[:, None], jnp.stack([b1, b2], -1), r_bary),
            jnp.where(new, p_in, r_pprev), jnp.where(new, gin, r_g), r_w, r_prc, r_b1)


def _capture_out(rc, at, wb, p_rc, beta_n):
    """The capture's outgoing part on lanes ``at`` (at the rc vertex x_k): omega_k = x_k's BSDF direction, its
    p_rc, and beta_{k+1} for the candidates after x_{k+1}."""
    r_tri, r_bary, r_pprev, r_g, r_w, r_prc, r_b1 = rc
    return (r_tri, r_bary, r_pprev, r_g, jnp.where(at[:, None], wb, r_w), jnp.where(at, p_rc, r_prc),
            jnp.where(at[:, None], beta_n, r_b1))


# ---------------------------------------------------------------------------------------------------
# The canonical path: DI at x_1 and the candidates of x_2 ... x_{b+1}


def canonical(scene, accel, g: GBuffer, sampler, st: RestirPTStatic, rp: RestirPTParams, b, max_bounces, seed,
              frame):
    """(DI(x_1) with L_e (N, 3), the canonical path reservoir (M = 1 on shaded lanes), Counters, suffix).

    ``suffix`` is None unless ``restir_pt.suffix_reuse``; then the path reservoir holds the length-3 candidates only
    (last edge from x_2) and ``suffix`` = (the suffix reservoir over the candidates of length >= 4, its rc vertex
    x_3 for every sample (k_rc = 3), M = 1 where x_2 was hit; x_2 as a GBuffer; beta_2, the throughput into x_2)."""
    f = scene.features
    n = g.hit.shape[0]
    pix = jnp.arange(n, dtype=jnp.int32)
    fr = jnp.full((n,), frame, jnp.uint32)
    zero3 = jnp.zeros((n, 3), jnp.float32)
    emitters = f.n_emissive > 0 or f.has_env
    u_l1 = rng.uniform(rng.NEE_SAMPLE, seed, frame, (n, 3))
    F1, _rl, _w, _pb, _pl, _lt, sh1, q1 = nee_at(scene, accel, g, sampler, u_l1, g.hit)
    wi, p_b, weight, h, g2, Le_m, _Le, _pl, _lt, r1 = bsdf_at(scene, accel, g, sampler,
                                                              path_u(seed, fr, pix, 1, BSDF_U),
                                                              g.hit & ((b >= 1) | emitters))
    DI = g.Le + jnp.where(g.hit[:, None], F1 + weight * Le_m, 0.0)
    cnt = Counters.zeros().set(vis_queries=q1, shadow_rays=sh1, bsdf_rays=r1)
    g2 = g2.replace(hit=g2.hit & (b >= 1))
    g_in, w_pos = _edge(scene, g.x, h.tri, h.b1, h.b2)
    p_b = bsdf_pdf(scene, g.mat, g.n, g.wo, w_pos)  # p_prev as the shifts evaluate it (direction by positions)
    rough1 = gris.rough(scene, g.mat, rp.rc_spec_max, rp.rc_roughness)
    bound = max_bounces + 2
    hybrid, recon = st.shift == "hybrid", st.shift == "reconnection"
    suffix = st.suffix_reuse

    # carry: j, x_j, beta_j, p_b into x_j, |cos|/t^2 at x_j, (tri, b1, b2) of x_j, x_{j-1} pos, rough(x_{j-1}),
    # k, rc capture (tri, bary, p_prev, g_rc, omega_k, p_rc, beta_{k+1}), reservoir, counters
    def body(c):
        (j, gj, beta, p_in, gin, tri, b1, b2, xp, rp_prev, k, rc, r, cnt, rcs, r_s) = c
        live = gj.hit
        rough_j = jnp.zeros((n,), bool)
        if hybrid:
            rule, rough_j = _rule(scene, rp, xp, rp_prev, gj)
        elif recon:
            rule = live & (j == 2)
        else:
            rule = jnp.zeros((n,), bool)
        new_k = live & (k == 0) & rule
        k = jnp.where(new_k, j, k)
        rc_tri, rc_bary, rc_pprev, rc_g, rc_w, rc_prc, rc_b1 = _capture_in(rc, new_k, tri, b1, b2, p_in, gin)
        at_k = live & (k == j)
        before = live & (k >= 2) & (k < j)
        # x_j's BSDF pdfs as the shifts evaluate them at an rc vertex: wo from positions (x_j by barycentrics)
        x_jb, _ng, _m = gris.rc_vertex(scene, tri, jnp.stack([b1, b2], -1))
        wo_pos = xp - x_jb
        wo_pos = wo_pos * safe_div(1.0, jnp.sqrt(dot(wo_pos, wo_pos)))[:, None]

        def cand(F, is_nee, lt, rcL_last, wi_last, p_rc_last, p_l, kk=None, rcx=None, at=None, bef=None):
            """A candidate of length j + 1 (last edge from x_j) as a PathReservoir sample (rc vertex x_k with the
            capture ``rcx``; default: the shift's k)."""
            kk, at, bef = (k, at_k, before) if kk is None else (kk, at, bef)
            x_tri, x_bary, x_pprev, x_g, x_w, x_prc, x_b1 = (rc_tri, rc_bary, rc_pprev, rc_g, rc_w, rc_prc,
                                                               rc_b1) if rcx is None else rcx
            rcL = jnp.where(at[:, None], rcL_last, safe_div(F, x_b1))
            return gris.empty(n).replace(
                F=F, len=jnp.where(live, j + 1, 0).astype(jnp.uint8),
                k_rc=jnp.where(at | bef, kk, 0).astype(jnp.uint8),
                flags=gris.make_flags(is_nee, lt).astype(jnp.uint16) * jnp.ones((n,), jnp.uint16),
                src_pix=pix, src_frame=fr, rc_tri=jnp.where(kk >= 2, x_tri, -1), rc_bary=x_bary,
                rc_wi=jnp.where(at[:, None], wi_last, x_w), rc_L=jnp.where((at | bef)[:, None], rcL, 0.0),
                p_prev=x_pprev, p_rc=jnp.where(at, p_rc_last, x_prc), g_rc=x_g, p_l=p_l)

        if suffix:  # the suffix reservoir's rc vertex is x_3, whatever the shift's rule says
            at_s, bef_s = live & (j == 3), live & (j > 3)
            rcs = _capture_in(rcs, at_s, tri, b1, b2, p_in, gin)
            k3 = jnp.full((n,), 3, jnp.int32)

        u_l = path_u(seed, fr, pix, j, NEE_U)
        Fn, rcLn, wn, pbn, pln, ltn, shn, qn = nee_at(scene, accel, gj, sampler, u_l, live)
        Fn = beta * Fn
        u_b = path_u(seed, fr, pix, j, BSDF_U)
        wb, pbb, wgt, hb, gn, Lem, Le, plb, ltb, rb = bsdf_at(scene, accel, gj, sampler, u_b,
                                                              live & ((j <= b) | emitters))
        Fb = beta * wgt * Lem
        us = rng.uniform(rng.RPT_SELECT, seed, frame, (n, 2), j, bound=bound)
        pbn_k = bsdf_pdf(scene, gj.mat, gj.n, wo_pos, wn)
        pbb_k = bsdf_pdf(scene, gj.mat, gj.n, wo_pos, wb)
        cn = cand(Fn, True, ltn, rcLn, wn, pbn_k, pln)
        cb = cand(Fb, False, ltb, Le, wb, pbb_k, plb)
        wt_n, wt_b = luminance(Fn), luminance(Fb)
        if suffix:  # length >= 4 goes to the suffix reservoir (the same selection numbers: one of the two gets it)
            to_s = j >= 3
            sn = cand(Fn, True, ltn, rcLn, wn, pbn_k, pln, k3, rcs, at_s, bef_s)
            sb = cand(Fb, False, ltb, Le, wb, pbb_k, plb, k3, rcs, at_s, bef_s)
            r_s = gris.stream(r_s, sn, jnp.where(to_s, wt_n, 0.0), wt_n, us[:, 0], 0.0)
            r_s = gris.stream(r_s, sb, jnp.where(to_s, wt_b, 0.0), wt_b, us[:, 1], 0.0)
            wt_n, wt_b = jnp.where(to_s, 0.0, wt_n), jnp.where(to_s, 0.0, wt_b)
        r = gris.stream(r, cn, wt_n, wt_n, us[:, 0], 0.0)
        r = gris.stream(r, cb, wt_b, wt_b, us[:, 1], 0.0)
        beta_n = beta * wgt
        rc_tri, rc_bary, rc_pprev, rc_g, rc_w, rc_prc, rc_b1 = _capture_out(
            (rc_tri, rc_bary, rc_pprev, rc_g, rc_w, rc_prc, rc_b1), at_k, wb, pbb_k, beta_n)
        if suffix:
            rcs = _capture_out(rcs, at_s, wb, pbb_k, beta_n)
        alive = gn.hit & (j <= b) & jnp.any(beta_n > 0, axis=-1)
        gin_n, w_pos = _edge(scene, gj.x, hb.tri, hb.b1, hb.b2)
        p_in_n = bsdf_pdf(scene, gj.mat, gj.n, gj.wo, w_pos)
        cnt = cnt.add(vis_queries=qn, shadow_rays=shn, bsdf_rays=rb)
        return (j + 1, gn.replace(hit=alive), jnp.where(alive[:, None], beta_n, 0.0), p_in_n, gin_n, hb.tri, hb.b1,
                hb.b2, gj.x, rough_j, k, (rc_tri, rc_bary, rc_pprev, rc_g, rc_w, rc_prc, rc_b1), r, cnt, rcs, r_s)

    zf = jnp.zeros((n,), jnp.float32)
    rc0 = (jnp.full((n,), -1, jnp.int32), jnp.zeros((n, 2), jnp.float32), zf, zf, zero3, zf, zero3)
    beta2 = jnp.where(g2.hit[:, None], weight, 0.0)
    c0 = (jnp.int32(2), g2, beta2, p_b, g_in, h.tri, h.b1, h.b2, g.x, rough1,
          jnp.zeros((n,), jnp.int32), rc0, gris.empty(n), cnt, rc0 if suffix else None,
          gris.empty(n) if suffix else None)
    if max_bounces == 0:
        r, cnt, r_s = gris.empty(n), cnt, (gris.empty(n) if suffix else None)
    else:
        out = jax.lax.while_loop(lambda c: (c[0] <= b + 1) & jnp.any(c[1].hit), body, c0)
        r, cnt, r_s = out[12], out[13], out[15]
    r = gris.finalize(r)
    sfx = None
    if suffix:
        sfx = (gris.finalize(r_s).replace(M=jnp.where(g2.hit, 1.0, 0.0)), g2, beta2)
    return DI, r.replace(M=jnp.where(g.hit, 1.0, 0.0)), cnt, sfx


# ---------------------------------------------------------------------------------------------------
# Shifts


def shift(scene, accel, y1: GBuffer, r: gris.PathReservoir, sampler, st: RestirPTStatic, rp: RestirPTParams,
          max_bounces, seed):
    """Shift each lane's base sample ``r`` (a path of another domain) onto the offset primary hit ``y1``.
    Returns (the offset sample as a PathReservoir sample (empty where the shift failed), F' (N, 3, 0 on failure),
    |J| (0 on failure), Counters (rays, rpt_shifts, rpt_shift_fails, rpt_rc_shifts))."""
    n = y1.hit.shape[0]
    base_ok = r.valid & y1.hit
    k = r.k_rc.astype(jnp.int32)
    ln = r.len.astype(jnp.int32)
    s = jnp.where(k >= 2, k - 1, ln - 1)  # the vertex the replay stops at (y_{k-1}, or y_{len-1})
    s = jnp.where(base_ok, s, 0)
    hybrid = st.shift == "hybrid"
    rough1 = gris.rough(scene, y1.mat, rp.rc_spec_max, rp.rc_roughness)

    def body(c):
        j, g, beta, ok, xp, rp_prev, rays = c
        act = ok & (j < s)
        u = path_u(seed, r.src_frame, r.src_pix, j, BSDF_U)
        _wi, _pb, wgt, _h, gn, _a, _b, _c, _d, nr = bsdf_at(scene, accel, g, sampler, u, act, emission=False)
        ok = ok & (~act | (gn.hit & jnp.any(wgt > 0, axis=-1)))
        if hybrid:  # invertibility: no replayed y_i, 2 <= i <= s, may qualify
            rule, rough_n = _rule(scene, rp, g.x, rp_prev, gn)
            ok = ok & ~(act & rule)
            rp_prev = jnp.where(act, rough_n, rp_prev)
        xp = jnp.where(act[:, None], g.x, xp)
        g = _sel(act, gn, g)
        beta = jnp.where(act[:, None], beta * wgt, beta)
        return j + 1, g, beta, ok, xp, rp_prev, rays + nr

    one = jnp.ones((n, 3), jnp.float32)
    c0 = (jnp.int32(1), y1, one, base_ok, y1.x, rough1, jnp.int32(0))
    if max_bounces >= 1 and st.shift != "reconnection":
        j, g, beta, ok, _xp, _rpv, rays = jax.lax.while_loop(lambda c: c[0] < jnp.max(s), body, c0)
    else:
        j, g, beta, ok, _xp, _rpv, rays = c0
    g = g.replace(hit=g.hit & ok)
    # reconnection y_{k-1} -> x_k
    is_rc = ok & (k >= 2)
    sh = gris.reconnect_reservoir(scene, g.x, g.n, g.mat, g.wo, r, mis_beta=2.0)
    rc_ok = is_rc & sh.valid
    if hybrid:
        x_k, _ng, _m = gris.rc_vertex(scene, r.rc_tri, r.rc_bary)
        d = x_k - g.x
        rc_ok = rc_ok & gris.rough(scene, g.mat, rp.rc_spec_max, rp.rc_roughness) & \
            (jnp.sqrt(dot(d, d)) >= gris.rc_distance_abs(scene, rp.rc_distance))
    x_k, ng_k, _m = gris.rc_vertex(scene, r.rc_tri, r.rc_bary)
    vis, sr = visible(scene, accel, g.x, g.n, x_k, ng_k, rc_ok)
    F_rc = jnp.where((rc_ok & vis)[:, None], beta * sh.F, 0.0)
    # pure replay: the last edge at y_{len-1} with the base's numbers and technique
    rep = ok & (k < 2)
    nee = gris.flag_nee(r.flags)
    u_l = path_u(seed, r.src_frame, r.src_pix, s, NEE_U)
    Fn, *_rest, shn, qn = nee_at(scene, accel, g, sampler, u_l, rep & nee)
    u_b = path_u(seed, r.src_frame, r.src_pix, s, BSDF_U)
    _wi, _pb, wgt, _h, _gn, Lem, _Le, _pl, _lt, rb = bsdf_at(scene, accel, g, sampler, u_b, rep & ~nee)
    F_rep = beta * jnp.where(nee[:, None], Fn, wgt * Lem)
    F = jnp.where(is_rc[:, None], F_rc, jnp.where(rep[:, None], F_rep, 0.0))
    J = jnp.where(is_rc, sh.J, jnp.where(rep, 1.0, 0.0))
    good = (is_rc | rep) & (luminance(F) > 0) & jnp.isfinite(J) & (J > 0) & jnp.all(jnp.isfinite(F), axis=-1)
    F = jnp.where(good[:, None], F, 0.0)
    J = jnp.where(good, J, 0.0)
    out = r.replace(F=F, p_hat=jnp.where(good, luminance(F), 0.0), len=jnp.where(good, r.len, 0).astype(jnp.uint8),
                    p_prev=jnp.where(is_rc, sh.p_prev, r.p_prev), p_rc=jnp.where(is_rc, sh.p_rc, r.p_rc),
                    g_rc=jnp.where(is_rc, sh.g_rc, r.g_rc))
    cnt = Counters.zeros().set(bsdf_rays=rays + rb, shadow_rays=sr + shn,
                               vis_queries=jnp.sum(rc_ok).astype(jnp.int32) + qn,
                               rpt_shifts=jnp.sum(base_ok).astype(jnp.int32),
                               rpt_shift_fails=jnp.sum(base_ok & ~good).astype(jnp.int32),
                               rpt_rc_shifts=jnp.sum(base_ok & (k >= 2)).astype(jnp.int32))
    return out, F, J, cnt


def _gather(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


def shift_pair(scene, accel, y1a, ra, y1b, rb, sampler, st, rp, max_bounces, seed):
    """Two shifts of N lanes each (``ra`` onto ``y1a``, ``rb`` onto ``y1b``) as one of 2N lanes: one traced copy of
    the shift (half the compile time of two call sites) and twice the lanes per ray query.  Returns the two
    ``shift`` results' (sample, F', |J|) and the summed Counters."""
    n = y1a.hit.shape[0]
    cat = lambda a, b: jax.tree.map(lambda x, y: jnp.concatenate([x, y]), a, b)  # noqa: E731
    y, F, J, c = shift(scene, accel, cat(y1a, y1b), cat(ra, rb), sampler, st, rp, max_bounces, seed)
    half = lambda t, i: jax.tree.map(lambda x: x[i * n:(i + 1) * n], t)  # noqa: E731
    return (half(y, 0), F[:n], J[:n]), (half(y, 1), F[n:], J[n:]), c


# ---------------------------------------------------------------------------------------------------
# Reuse passes


def temporal(scene, accel, g, g_prev, cur, prev, has_prev, sampler, st, rp, max_bounces, seed, frame):
    """The temporal pass (§4.4): {current canonical, previous reservoir of this pixel}; returns (reservoir, Counters)."""
    n = g.hit.shape[0]
    keep = has_prev & g_prev.hit & g.hit
    prev = prev.replace(M=jnp.where(keep, prev.M, 0.0), len=jnp.where(keep, prev.len, 0).astype(jnp.uint8))
    prev = gris.cap_history(prev, cur.M, rp.m_cap)
    M_c, M_p = cur.M, prev.M
    if st.temporal_mis == "constant":
        y_p, F_p, J_p, cnt = shift(scene, accel, g, prev, sampler, st, rp, max_bounces, seed)
    else:  # the previous sample onto this frame's primary hit, and the canonical one onto the previous frame's
        cur_b = cur.replace(len=jnp.where(M_p > 0, cur.len, 0).astype(jnp.uint8))
        (y_p, F_p, J_p), (_y, F_c, J_c), cnt = shift_pair(scene, accel, g, prev, g_prev, cur_b, sampler, st, rp,
                                                          max_bounces, seed)
        pp_yc = luminance(F_c) * J_c
    pc_yp = y_p.p_hat
    pp_yp = safe_div(prev.p_hat, J_p)
    pc_yc = cur.p_hat
    if st.temporal_mis == "constant":
        m_c = safe_div(M_c, M_c + M_p)
        m_p = safe_div(M_p, M_c + M_p)
    else:
        if st.temporal_mis == "talbot":
            m_c = gris.talbot_mis(jnp.stack([M_c, M_p], -1), jnp.stack([pc_yc, pp_yc], -1))[:, 0]
            m_p = gris.talbot_mis(jnp.stack([M_c, M_p], -1), jnp.stack([pc_yp, pp_yp], -1))[:, 1]
        else:
            m_c = gris.pairwise_mis(M_c, pc_yc, M_p[:, None], pp_yc[:, None])[0]
            m_p = gris.pairwise_mis(M_c, pc_yp, M_p[:, None], pp_yp[:, None])[1][:, 0]
    u = rng.uniform(rng.RPT_TEMPORAL, seed, frame, (n, 2))
    out = gris.stream(gris.empty(n), cur, gris.resampling_weight(m_c, pc_yc, cur.W, 1.0), pc_yc, u[:, 0], M_c)
    out = gris.stream(out, y_p, gris.resampling_weight(m_p, pc_yp, prev.W, J_p), pc_yp, u[:, 1], M_p)
    return gris.finalize(out), cnt


def _pairwise_terms(a_i, M_i, pi_yi, pc_yi, pi_yc, pc_yc, Mc_K, inv):
    """Pairwise MIS (§4.4) for active neighbour i: its sample's weight m_i(y_i) = 1/(K+1) M_i p_<-i / (M_i p_<-i +
    (M_c/K) p_c), and its term of the canonical weight, (M_c/K) p_c(y_c) / ((M_c/K) p_c(y_c) + M_i p_<-i(y_c))
    (m_c = 1/(K+1) (1 + the sum of the terms)); both 0 where ``a_i`` is off."""
    a, bb = M_i * pi_yi, Mc_K * pc_yi
    m_i = jnp.where(a_i, inv * safe_div(a, a + bb), 0.0)
    a2, b2 = M_i * pi_yc, Mc_K * pc_yc
    return m_i, jnp.where(a_i, safe_div(b2, a2 + b2), 0.0)


def neighbours(cfg, g, rp, seed, frame, max_k):
    """(max_k, N) neighbour pixels and their mask (i < restir_pt.neighbours, primary hit similar to the pixel's)."""
    W, H = cfg.width, cfg.height
    n = W * H
    pix = jnp.arange(n, dtype=jnp.int32)
    px, py = (pix % W).astype(jnp.float32), (pix // W).astype(jnp.float32)
    u = rng.uniform(rng.RPT_NEIGHBOURS, seed, frame, (max_k, n, 2))
    rad = jnp.asarray(rp.radius, jnp.float32) * jnp.sqrt(u[..., 0])
    ang = 2.0 * jnp.pi * u[..., 1]
    qx = jnp.clip(jnp.round(px + rad * jnp.cos(ang)), 0, W - 1).astype(jnp.int32)
    qy = jnp.clip(jnp.round(py + rad * jnp.sin(ang)), 0, H - 1).astype(jnp.int32)
    q = qy * W + qx
    on = jnp.arange(max_k)[:, None] < jnp.asarray(rp.neighbours, jnp.int32)
    return q, on & _similar(g, q)


def _similar(g, q):
    """(K, N) neighbours q whose primary hit passes the normal and depth tests against the pixel's."""
    return g.hit[q] & g.hit[None] & (jnp.sum(g.n[q] * g.n[None], -1) >= NORMAL_COS) & \
        (jnp.abs(g.depth[q] - g.depth[None]) <= DEPTH_REL * g.depth[None])


def cell_neighbours(cfg, scene, cam, g, rp, seed, frame, max_k, cell_px=None, k=None, stream=rng.RPT_CELL):
    """(max_k, N) world-space neighbours and their mask (§4.4 ``neighbour_source = cell``): every pixel's primary hit
    is filed under its grid cell (hashgrid key at the level whose cell is nearest ``restir_pt.cell_px`` pixels at
    its depth, normal-octant tagged); a pixel jitters its own point by up to half a cell, and takes
    ``restir_pt.k_world`` pixels uniformly (with replacement) among those filed under the jittered point's cell,
    itself excluded, kept where they pass the screen neighbours' normal / depth tests.  This frame's pixels are the
    pool (every pixel a writer, no slot cap, not kept across frames): a function of the G-buffer and
    ``rng.RPT_CELL`` only, so value-independent (§4.5 (7)), and a neighbour's domain is its own primary hit.
    ``cell_px`` / ``k`` / ``stream`` (default ``rp.cell_px``, ``rp.k_world``, ``rng.RPT_CELL``): suffix reuse files
    the secondary vertices (``g`` = x_2, ``depth`` = the path length to it) with its own knobs and numbers."""
    cell_px = rp.cell_px if cell_px is None else cell_px
    k = rp.k_world if k is None else k
    n = g.hit.shape[0]
    pix = jnp.arange(n, dtype=jnp.int32)
    base = hashgrid.base_size(scene)
    depth = jnp.where(g.hit, g.depth, 1.0)
    lv = hashgrid.level_of(hashgrid.pixel_size(cam, depth, cfg.height) * jnp.asarray(cell_px, jnp.float32), base)
    tag = hashgrid.normal_tag(g.n)
    miss = jnp.uint32(0x80000000)  # no hit's key has the top bit

    def key_at(x):
        h1, _h2 = hashgrid.hash_key(hashgrid.cell_coords(x, lv, base), lv, tag)
        return jnp.where(g.hit, h1 & jnp.uint32(0x7FFFFFFF), miss)

    u = rng.uniform(stream, seed, frame, (max_k + 1, n, 3))
    size = hashgrid.cell_size(lv, base)
    own = key_at(g.x)
    want = key_at(g.x + (u[max_k] - 0.5) * size[:, None])
    order = jnp.argsort(own)
    sk = own[order]
    lo = jnp.searchsorted(sk, want, side="left").astype(jnp.int32)
    cnt = jnp.searchsorted(sk, want, side="right").astype(jnp.int32) - lo
    j = lo[None] + jnp.minimum(jnp.floor(u[:max_k, :, 0] * cnt[None]).astype(jnp.int32), jnp.maximum(cnt - 1, 0)[None])
    q = order[jnp.clip(j, 0, n - 1)]
    on = jnp.arange(max_k)[:, None] < jnp.asarray(k, jnp.int32)
    return q, on & (cnt[None] > 0) & (want != miss)[None] & (q != pix[None]) & _similar(g, q)


def spatial(cfg, scene, accel, g, cur, sampler, st, rp, max_bounces, seed, frame, cam=None):
    """One spatial round (§4.4) over the temporal outputs ``cur`` (every pixel's), its neighbours from the screen or
    the grid (``restir_pt.neighbour_source``; ``cam``: the frame's camera, for the grid's level); returns
    (reservoir, Counters)."""
    n = g.hit.shape[0]
    K_max = st.max_neighbours
    if st.neighbour_source == "cell":
        q, act = cell_neighbours(cfg, scene, cam, g, rp, seed, frame, K_max)
        k_on = rp.k_world
    else:
        q, act = neighbours(cfg, g, rp, seed, frame, K_max)
        k_on = rp.neighbours
    # the loops run over the K in use (traced), not the static capacity: slots >= K are masked off and would
    # only cost full-width shifts
    k_on = jnp.clip(jnp.asarray(k_on, jnp.int32), 0, K_max)
    K = jnp.sum(act, axis=0).astype(jnp.float32)
    M_c, pc_yc = cur.M, cur.p_hat
    u = rng.uniform(rng.RPT_SPATIAL, seed, frame, (K_max + 1, n))
    mis = st.spatial_mis
    M_all = M_c + jnp.sum(jnp.where(act, cur.M[q], 0.0), axis=0)
    inv = safe_div(1.0, K + 1.0)
    Mc_K = safe_div(M_c, K)

    def from_c(i, sample, act_i):
        """p̂_{<-i}(y) for samples in c's domain: shift each onto neighbour i's primary hit (× |J|)."""
        gi = _gather(g, q[i])
        _y, F, J, c = shift(scene, accel, gi, sample.replace(len=jnp.where(act_i, sample.len, 0).astype(jnp.uint8)),
                            sampler, st, rp, max_bounces, seed)
        return luminance(F) * J, c

    def body(i, c):
        out, csum, tal_c, cnt = c
        a_i = act[i]
        R_i = _gather(cur, q[i])
        R_i = R_i.replace(len=jnp.where(a_i, R_i.len, 0).astype(jnp.uint8))
        if mis == "pairwise":  # the neighbour's sample onto c's primary hit, c's sample onto the neighbour's
            cur_i = cur.replace(len=jnp.where(a_i, cur.len, 0).astype(jnp.uint8))
            (y_i, F_i, J_i), (_y, F_ci, J_ci), c1 = shift_pair(scene, accel, g, R_i, _gather(g, q[i]), cur_i,
                                                               sampler, st, rp, max_bounces, seed)
            pi_yc = luminance(F_ci) * J_ci
        else:
            y_i, F_i, J_i, c1 = shift(scene, accel, g, R_i, sampler, st, rp, max_bounces, seed)
        pc_yi = y_i.p_hat
        pi_yi = safe_div(R_i.p_hat, J_i)
        M_i = jnp.where(a_i, R_i.M, 0.0)
        cnt = cnt + c1
        if mis == "constant":
            m_i = safe_div(M_i, M_all)
        elif mis == "pairwise":
            m_i, c_i = _pairwise_terms(a_i, M_i, pi_yi, pc_yi, pi_yc, pc_yc, Mc_K, inv)
            csum = csum + c_i
        else:  # talbot: m_i(y_i) = M_i p_<-i(y_i) / sum_k M_k p_<-k(y_i), the sum over c and every neighbour
            pi_yc, c2 = from_c(i, cur, a_i)
            cnt = cnt + c2
            tal_c = tal_c + M_i * pi_yc

            def other(kk, acc):
                s_acc, cc = acc
                p_k, ck = from_c(kk, y_i, act[kk] & a_i & (kk != i))
                return s_acc + jnp.where(kk != i, jnp.where(act[kk], cur.M[q[kk]], 0.0) * p_k, 0.0), cc + ck
            s_oth, c3 = jax.lax.fori_loop(0, k_on, other, (jnp.zeros((n,), jnp.float32), Counters.zeros()))
            cnt = cnt + c3
            m_i = jnp.where(a_i, safe_div(M_i * pi_yi, M_c * pc_yi + M_i * pi_yi + s_oth), 0.0)
        w = gris.resampling_weight(m_i, pc_yi, R_i.W, J_i)
        out = gris.stream(out, y_i, w, pc_yi, u[i], M_i)
        return out, csum, tal_c, cnt

    z = jnp.zeros((n,), jnp.float32)
    out, csum, tal_c, cnt = jax.lax.fori_loop(0, k_on, body, (gris.empty(n), z, z, Counters.zeros()))
    if mis == "constant":
        m_c = safe_div(M_c, M_all)
    elif mis == "pairwise":
        m_c = inv * (1.0 + csum)
    else:
        m_c = safe_div(M_c * pc_yc, M_c * pc_yc + tal_c)
    out = gris.stream(out, cur, gris.resampling_weight(m_c, pc_yc, cur.W, 1.0), pc_yc, u[K_max], M_c)
    return gris.finalize(out), cnt


# ---------------------------------------------------------------------------------------------------
# Suffix reuse at the secondary vertex (§4.4 ``suffix_reuse``)


def suffix_shift(scene, accel, y2: GBuffer, beta2, r: gris.PathReservoir):
    """Reconnect each lane's suffix sample ``r`` (rc vertex x_3 of another pixel's path, k_rc = 3) to the offset
    secondary vertex ``y2`` (throughput ``beta2`` into it): F' = beta2 x ``gris.reconnect``'s F' (from y_2 on) x
    V(y_2, x_3) (traced), |J| the reconnection's PSS Jacobian.  Returns (the offset sample, F', |J|, Counters)."""
    base_ok = r.valid & y2.hit
    sh = gris.reconnect_reservoir(scene, y2.x, y2.n, y2.mat, y2.wo, r, mis_beta=2.0)
    ok = base_ok & sh.valid
    x_k, ng_k, _m = gris.rc_vertex(scene, r.rc_tri, r.rc_bary)
    vis, sr = visible(scene, accel, y2.x, y2.n, x_k, ng_k, ok)
    F = jnp.where((ok & vis)[:, None], beta2 * sh.F, 0.0)
    good = ok & vis & (luminance(F) > 0) & jnp.all(jnp.isfinite(F), axis=-1)
    y = gris.apply_shift(r, sh.replace(valid=good, F=jnp.where(good[:, None], sh.F, 0.0)), beta2)
    F, J = y.F, jnp.where(good, sh.J, 0.0)
    n_base = jnp.sum(base_ok).astype(jnp.int32)
    cnt = Counters.zeros().set(shadow_rays=sr, vis_queries=jnp.sum(ok).astype(jnp.int32), rpt_shifts=n_base,
                               rpt_shift_fails=jnp.sum(base_ok & ~good).astype(jnp.int32), rpt_rc_shifts=n_base)
    return y, F, J, cnt


def suffix_gather(cfg, scene, accel, cam, g: GBuffer, sfx, rp, seed, frame):
    """Conditional suffix reuse (CRIS final gather deferred to x_2): the pixel's own suffix reservoir (the canonical
    technique) and ``restir_pt.k_suffix`` suffix reservoirs of other pixels whose x_2 lies in its jittered
    world-space cell (``cell_neighbours`` on the secondary vertices: value-independent) resampled by reconnection
    y_2 -> x_3 with pairwise MIS (§4.4: 2K shifts, the weights sum to one for every y; a failed shift or inverse
    gives its technique m = 0).  Conditional on the pixel's prefix x_0 x_1 x_2 the result's F W is an unbiased
    estimate of pt's paths of length >= 4 (every neighbour's W is a contribution weight in its own prefix's
    suffix space).  Returns (F W (N, 3), Counters)."""
    r_c, y2, beta2 = sfx
    n = g.hit.shape[0]
    K_max = rng.RPT_SUFFIX_MAX
    y2d = y2.replace(depth=jnp.where(y2.hit, g.depth + y2.depth, jnp.inf))  # the path length to x_2
    q, act = cell_neighbours(cfg, scene, cam, y2d, rp, seed, frame, K_max, cell_px=rp.suffix_cell_px,
                             k=rp.k_suffix, stream=rng.RPT_SUFFIX_CELL)  # active only where both x_2 were hit
    k_on = jnp.clip(jnp.asarray(rp.k_suffix, jnp.int32), 0, K_max)
    K = jnp.sum(act, axis=0).astype(jnp.float32)
    M_c, pc_yc = r_c.M, r_c.p_hat
    inv = safe_div(1.0, K + 1.0)
    Mc_K = safe_div(M_c, K)
    u = rng.uniform(rng.RPT_SUFFIX_SELECT, seed, frame, (K_max + 1, n))
    cat = lambda a, b: jax.tree.map(lambda x, y: jnp.concatenate([x, y]), a, b)  # noqa: E731

    def body(i, c):
        out, csum, cnt = c
        a_i = act[i]
        qi = q[i]
        R_i = _gather(r_c, qi)
        R_i = R_i.replace(len=jnp.where(a_i, R_i.len, 0).astype(jnp.uint8))
        cur_i = r_c.replace(len=jnp.where(a_i, r_c.len, 0).astype(jnp.uint8))
        # the neighbour's suffix onto this pixel's x_2, and this pixel's onto the neighbour's (one 2N-lane call)
        y, F, J, c1 = suffix_shift(scene, accel, cat(y2, _gather(y2, qi)), jnp.concatenate([beta2, beta2[qi]]),
                                   cat(R_i, cur_i))
        y_i, J_i = jax.tree.map(lambda a: a[:n], y), J[:n]
        pi_yc = luminance(F[n:]) * J[n:]
        pc_yi = y_i.p_hat
        pi_yi = safe_div(R_i.p_hat, J_i)
        M_i = jnp.where(a_i, R_i.M, 0.0)
        m_i, c_i = _pairwise_terms(a_i, M_i, pi_yi, pc_yi, pi_yc, pc_yc, Mc_K, inv)
        csum = csum + c_i
        out = gris.stream(out, y_i, gris.resampling_weight(m_i, pc_yi, R_i.W, J_i), pc_yi, u[i], M_i)
        return out, csum, cnt + c1

    z = jnp.zeros((n,), jnp.float32)
    out, csum, cnt = jax.lax.fori_loop(0, k_on, body, (gris.empty(n), z, Counters.zeros()))
    m_c = inv * (1.0 + csum)
    out = gris.stream(out, r_c, gris.resampling_weight(m_c, pc_yc, r_c.W, 1.0), pc_yc, u[K_max], M_c)
    out = gris.finalize(out)
    return jnp.where((g.hit & y2.hit)[:, None], out.F * out.W[:, None], 0.0), cnt


# ---------------------------------------------------------------------------------------------------
# The pass


def init_state(n: int):
    """(previous path reservoirs, previous primary hits): empty."""
    z3 = jnp.zeros((n, 3), jnp.float32)
    g = GBuffer(hit=jnp.zeros((n,), bool), x=z3, n=z3, tri=jnp.full((n,), -1, jnp.int32),
                mat=jnp.zeros((n,), jnp.int32), wo=z3, depth=jnp.full((n,), jnp.inf, jnp.float32), Le=z3)
    return gris.empty(n), g


def restir_pt_pass(cfg, fin, v):
    """Stage: the canonical paths, temporal and spatial reuse, the pixel's estimate; the spatial output and this
    frame's primary hits become the next frame's state."""
    scene, accel, st, rp = fin.scene, fin.accel, cfg.rpt, fin.params.rpt
    seed, frame = fin.params.seed, fin.frame
    B = cfg.pt.max_bounces
    b = jnp.clip(jnp.asarray(fin.params.pt.bounces, jnp.int32), 0, B)
    g = v.g
    if scene.features.n_lights == 0:
        n_hit = jnp.sum(g.hit).astype(jnp.int32)
        return v.replace(L=g.Le, counters=v.counters.add(vis_queries=n_hit))
    DI, r, cnt, sfx = canonical(scene, accel, g, cfg.sampler, st, rp, b, B, seed, frame)
    prev, g_prev = fin.state.rpt if fin.state.rpt is not None else init_state(g.hit.shape[0])
    has_prev = fin.state.has_prev if fin.state.has_prev is not None else jnp.asarray(False)
    if st.temporal and B >= 1:
        r, c = temporal(scene, accel, g, g_prev, r, prev, has_prev, cfg.sampler, st, rp, B, seed, frame)
        cnt = cnt + c
    if st.spatial and B >= 1:
        r, c = spatial(cfg, scene, accel, g, r, cfg.sampler, st, rp, B, seed, frame, cam=v.cam)
        cnt = cnt + c
    L = DI + jnp.where(g.hit[:, None], r.F * r.W[:, None], 0.0)
    if sfx is not None:
        L_s, c = suffix_gather(cfg, scene, accel, v.cam, g, sfx, rp, seed, frame)
        L = L + L_s
        cnt = cnt + c
    r = r.replace(age=jnp.minimum(r.age.astype(jnp.int32) + 1, 255).astype(jnp.uint8), w_sum=jnp.zeros_like(r.W))
    nxt = v.next.replace(rpt=(r, g), has_prev=jnp.asarray(True))
    return v.replace(L=L, counters=v.counters + cnt, next=nxt)


__all__ = ["MAX_NEIGHBOURS", "NEIGHBOUR_SOURCES", "RPT", "RestirPTConfigError", "RestirPTParams", "RestirPTStatic",
           "SAMPLERS", "SHIFTS", "SPATIAL_MIS", "TEMPORAL_MIS", "canonical", "cell_neighbours", "check_params", "init_state",
           "make_params", "path_u", "restir_pt_pass", "shift", "spatial", "suffix_gather", "suffix_shift", "temporal"]
