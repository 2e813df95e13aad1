"""``bdpt``: bidirectional path tracing (pathtracing.md §5).

Estimator.  Per pixel one camera subpath x_0 x_1 ... (x_0 the pinhole, x_1 the G-buffer hit, x_{j+1} from
the BSDF sample at x_j: ``pt``'s camera path, its streams ``rng.NEE_SAMPLE`` / ``rng.BSDF_SAMPLE`` at x_1 and
``rng.PT_NEE_SAMPLE`` / ``rng.PT_BSDF_SAMPLE`` at x_{j >= 2}) and M = round(f N) light subpaths y_0 y_1 ... (f =
``bdpt.light_paths``, traced, default 1; static capacity N = the pixel count, lanes 0 ... M - 1 start one; pixel p
connects to light path p mod M: each camera path still meets exactly one light path, so the connection strategies'
weights are unchanged, while light tracing splats M paths over N pixels, weighs each splat N / M and enters the MIS
with the sample count M / N, Veach's n_i), light chosen by the context-free ``power`` sampler, stream
``rng.BDPT_LIGHT_SAMPLE``.  y_0 per the §5 table: a triangle light gives a uniform point (area density
pmf / A) and a cosine direction about its normal (two-sided: the side chosen with probability 1/2), a point
light its position (delta) and a uniform-sphere direction; y_{i+1} comes from the BSDF sample at y_i with
wo = the direction back to y_{i-1} (the BRDF is reciprocal and the normals are geometric: no adjoint
correction).  Strategies (s light vertices, t camera vertices, s + t <= b + 3, i.e. at most b + 2 edges, the
same path set as ``pt`` at b = ``pt.bounces``, so E[bdpt] = E[pt] at equal b):

* s = 0: the BSDF ray from x_{t-2} hits an emitter (s + t = 2, directly seen emission, has weight 1);
* s = 1: next-event estimation at x_{t-1} with the power sampler (``sample_li``: a fresh light point);
* s >= 2: y_{s-1} connected to x_{t-1} by one shadow ray (G term, the BSDF at both ends);
* t = 1 (light tracing, static ``bdpt.light_tracing``, off by default): y_{s-1} (s = 2 ... b + 2) connected to
  the pinhole by one shadow ray and splatted to the pixel it projects to (``light_trace``; the light walk then
  runs one vertex further, to y_{b+1}).  Its contribution to that pixel is beta_L f |cos_y| p_cam(w) / d^2, with
  p_cam = 1 / (A cos^3 theta) the camera's solid-angle density over the image plane of area A at distance 1
  (pbrt-v4's We / pdf and the film's 1 / spp), times N / M (M light paths for N pixels); splats are summed
  deterministically (``splat_sum``: a stable sort by pixel and a segmented scan; no float scatter-add).  s = t = 1
  is no strategy (pbrt's rule).

Each contribution is weighted by w_{s,t} = 1 / (1 + sum_{i != s} (p_i / p_s)^beta) from pbrt-v4's ratio walk
(``mis_weight``) over the vertices' pdf_fwd / pdf_rev in area measure (solid angle at an infinite light's y_0 and
at the direction an escaped ray leaves along: see below); the four pdfs a strategy changes (at
x_{t-1}, x_{t-2}, y_{s-1}, y_{s-2}) are replaced for its walk.  A point light's y_0 is a delta vertex: the
ratio that would turn it into a camera-hit (s = 0) is dropped (pbrt's ``IsDeltaLight``).  beta =
``bdpt.mis_beta`` (traced; 1 = balance, pbrt-v4's default; 2 = Veach's power heuristic; selected, not
``pow``).  Without light tracing the t = 1 strategy is left out of every MIS denominator (the camera walk's
ratios stop at x_2); with it they run down to x_1, whose pdf_fwd is the camera's density p_cam |cos_1| / d_1^2,
and a t = 1 strategy's walk replaces the pdf_rev of y_{s-1} (the camera generating it) and y_{s-2}.

Infinite lights (sun, environment): light subpaths start on a disk (§5, pbrt-v4's infinite lights).  The
direction w towards the light comes from NEE's density (the sun: uniform in its cone; the environment:
``env_sample``), a point on the disk of radius R (the scene's bounding sphere: half the bounding box's diagonal,
about its centre) perpendicular to w at distance R from the centre, density 1 / (pi R^2) (``_disk_pdf``), and the
ray travels along -w: beta_L = L(w) pi R^2 / (pmf p(w)).  y_0 is a direction: its pdf_fwd is pmf p(w) and its
pdf_rev the BSDF's at y_1, both in solid angle (no area conversion on either side of y_0); y_1's pdf_fwd is the disk's
density projected along parallel rays, |cos_1| / (pi R^2), and so is the reverse density that NEE (s = 1) and the
escaped BSDF ray (s = 0) substitute at the camera vertex next to the light.  The camera strategies of infinite lights
are then weighted by the same ratio walk as the local lights' (before, by NEE against the escaped ray alone).  The
sun has no s = 0 strategy (BSDF rays never find it, as in ``pt``): its y_0 ratio is dropped like a point light's.

The light-vertex cache (static ``bdpt.lvc`` = cell | scene, off by default; step 50).  Every live light vertex
y_1 ... y_b of the frame's M light paths is an entry, keyed (``lvc_key``) by its grid cell (scope cell: the level
whose cell spans ``bdpt.lvc_footprint`` pixels at its distance from the camera, so the key is a function of the
position alone) or by one key for all (scope scene: Davidovic et al. 2014's light vertex cache); ``lvc_build`` sorts
the entries by key.  At each camera vertex x_j (j <= b) ``lvc_connect`` draws ``bdpt.k_lvc`` entries uniformly from
the run of x_j's key, resamples one by its unshadowed connection and traces one shadow ray; the estimate is
unbiased because every light path is independent of the pixel's camera path and the run's size n is known (the
(n / M) factor, M the frame's light paths).  MIS: a connection strategy (s, t)'s weight w_{s,t} is shared between
the pixel's own connection
(1 - ``bdpt.lvc_share``) and the cache connection (``bdpt.lvc_share``) wherever the cache can produce the path (its
y_{s-1} under x_{t-1}'s key: a deterministic function of the path), so the weights still sum to one; the share is a
fixed proxy (the cache connection's density, a resampled one, has no closed form).  Counters: the cache
connections are visibility queries (camera vertices whose key has entries) and shadow rays.

The visibility cache on the connections (``features: [viscache]``; step 50).  Every connection's shadow ray (s >=
2, own and cache connections) is a cache query of stage ``nee`` at path vertex k = j - 1 of x_j, keyed by x_j's cell
and the light vertex's bucket (``viscache.query.address`` with the local-light tag: the (camera cell, light cell)
pair); ``viscache.mode`` = cv_rr keeps the expectation (V^ = mu + [traced] (V - mu) / q), skip is biased and its
rows say so.  The table learns from each camera vertex's s = 2 connection (one record row per x_j, into the frame's
one update); NEE (s = 1) and light tracing always trace.

Not implemented: more light paths than pixels (``bdpt.light_paths`` > 1), light-subpath roulette from the cache's
cell statistics, lane compaction and the per-bounce counter table (``FrameStats.pt_vertex`` is None for bdpt).

Russian roulette (``bdpt.rr``, traced, off by default as in the references): the camera path's BSDF ray from x_j,
j >= ``bdpt.rr_start``, survives with P = min(``bdpt.rr_pmax``, max_c beta_j w_j) (pt's rule and its stream
``rng.PT_RR_DRAW``; a killed ray finds no emission either), the light path's continuation from y_i, i >=
rr_start, with P = min(rr_pmax, max_c T_i w_i), T_i the light path's BSDF throughput without the emitted-power
scale of y_0 (stream ``rng.BDPT_LIGHT_RR``: a flux-scaled beta would never roulette a bright light); survivors carry
1 / P.  The MIS densities ignore P (pbrt does the same: only the partition of the path space matters).  Off, the
camera walk lives to x_{b+2} and the light walk to y_b (y_{b+1} with light tracing): the same paths and rays as
before roulette existed, the images bit for bit on the diffuse boxes and within 7.5e-9 on cornell_glossy (XLA
fuses the GGX arithmetic differently).

Knobs: ``pt.bounces`` (b, traced) and ``pt.max_bounces`` (its static capacity) are shared with ``pt``, so a
ladder step sweeps b over both integrators and every bdpt row is scored against ``pt``'s reference at its b;
``bdpt.mis_beta``, ``bdpt.light_paths`` (traced) and ``bdpt.light_tracing`` (static) are bdpt's own.
``pt.only_bounce`` = k (traced)
keeps only the contributions of paths with k indirect bounces (s + t = k + 3), as ``pt``'s; ``bdpt.only_s`` = s
(traced) keeps only strategy s, at weight 1 instead of its MIS weight: with both set, the (s, t = k + 3 - s)
strategy alone, which T12 checks against ``pt``'s only_bounce image (an unbiased estimator of that bounce
wherever the strategy can sample the path: s = 0 never samples a point light or the sun; t = 1, s = k + 2 needs
light tracing on).  Both are
selects on the same paths, so the counters do not change.  The light pmf is always the
power sampler's (the ``sampler`` knob is not consumed).

Counters: ``vis_queries`` = NEE queries (live camera vertices x_1 ... x_{b+1}) + connection attempts (both
ends alive) + light-tracing attempts (a live light vertex that projects into the image) + cache connections;
``shadow_rays`` = the NEE, connection, cache and light-tracing shadow rays traced (early-out where the unshadowed
contribution is 0); ``bsdf_rays`` = the camera path's BSDF rays + the light subpaths' rays; so ``rays`` =
N (camera) + shadow + bsdf (``render.frame_stats``).  Everything runs in one jit: the light walk is a
``fori_loop`` over y_1 ... y_b (y_{b+1} with light tracing), the camera walk a ``while_loop`` over x_1 ... x_{b+1} with an inner
``fori_loop`` over the connections, all on fixed (N, ·) arrays with masks; b traced up to ``pt.max_bounces``.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..restir import hashgrid
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..knobs import checked_values, knob
from ..lights.lights import emitted, env_pdf, env_radiance, sample_li
from ..lights.samplers import light_pmf, sample_light
from ..pipeline import Counters
from ..sampling import (INV_4PI, INV_PI, dot, luminance, safe_div, sample_cosine_hemisphere, sample_disk,
                        sample_triangle, sample_uniform_sphere, to_world)
from ..types import pytree_dataclass
from ..viscache import query as vc_query
from ..viscache import stage as vc_stage
from .gbuffer import GBuffer, project
from .pt import MAX_BOUNCES, PTConfigError, PTParams, PTStatic, _next_vertex, roulette
from .vanilla import vanilla_uniforms

BDPT = ("bdpt",)
LIGHT_SAMPLER = "power"  # §5: the light subpaths' and NEE's light pmf (context-free, as pbrt-v4's BDPT)
MIS_BETAS = (1, 2)
LVC_SCOPES = ("off", "cell", "scene")  # bdpt.lvc: no light-vertex cache, the camera vertex's cell, the whole cache
LVC_K_MAX = rng.BDPT_LVC_K_MAX  # most resampled cache entries per camera vertex (bdpt.k_lvc <= this)
_NO_KEY = 0xFFFFFFFF  # the sort key of an empty cache entry (real keys are clipped below it)


def _lvc_on(st) -> bool:
    return st.lvc != "off"


class BDPTConfigError(PTConfigError):
    """A bad bdpt setting; names the key, the value and what is allowed (``PTConfigError``'s message)."""


@dataclasses.dataclass(frozen=True)
class BDPTStatic:
    """Static bdpt structure (changing a field recompiles ``frame``)."""

    light_tracing: bool = knob(False, "bdpt.light_tracing", "bool", used_by=BDPT,
                               doc="the t = 1 strategies: every light vertex y_1 ... y_{b+1} connected to the "
                                   "camera and splatted to the pixel it projects to (deterministically); off: t = 1 "
                                   "is left out of every MIS denominator and the light walk stops at y_b")

    lvc: str = knob("off", "bdpt.lvc", "choice", choices=LVC_SCOPES, used_by=BDPT,
                    doc="the light-vertex cache (step 50): every light vertex y_1 ... y_b is a cache entry; each camera "
                        "vertex resamples bdpt.k_lvc entries (target: the unshadowed connection) and traces one "
                        "connection, sharing each connection strategy's MIS weight with the pixel's own connection.  "
                        "cell: entries keyed by the grid cell of their position (level from bdpt.lvc_footprint), read "
                        "by the camera vertex's own cell; scene: one key, the whole cache (Davidovic et al. 2014's "
                        "light vertex cache); off: none")

    def __post_init__(self):
        if not isinstance(self.light_tracing, bool):
            raise BDPTConfigError("bdpt.light_tracing", self.light_tracing, "true or false")
        if self.lvc not in LVC_SCOPES:
            raise BDPTConfigError("bdpt.lvc", self.lvc, f"one of {list(LVC_SCOPES)}")


@pytree_dataclass
class BDPTParams:
    """Traced bdpt knobs (a sweep never recompiles)."""

    mis_beta: jax.Array = knob(1, "bdpt.mis_beta", "int", 1, 2, used_by=BDPT,
                               doc="MIS exponent of the strategies' weights: 1 = balance heuristic (pbrt-v4), "
                                   "2 = power heuristic (Veach); also the exponent of the NEE / escaped-ray MIS of "
                                   "infinite lights")
    rr: jax.Array = knob(False, "bdpt.rr", "bool", used_by=BDPT,
                         doc="Russian roulette on both subpaths' continuations (pt.rr's rule, off by default: the "
                             "reference convention); MIS densities ignore the survival probabilities")
    rr_start: jax.Array = knob(3, "bdpt.rr_start", "int", 1, MAX_BOUNCES + 1, used_by=BDPT,
                               when_params=lambda p: bool(p.rr), when_doc="bdpt.rr=true",
                               doc="first vertex whose continuation is rouletted: x_j with j >= rr_start on the camera "
                                   "path, y_i with i >= rr_start on the light path (y_1 is its first surface vertex)")
    rr_pmax: jax.Array = knob(0.95, "bdpt.rr_pmax", "float", 1e-6, 1.0, used_by=BDPT,
                              when_params=lambda p: bool(p.rr), when_doc="bdpt.rr=true",
                              doc="survival cap: P = min(rr_pmax, max_c T) with T the subpath's throughput after the "
                                  "continuation's BSDF weight (the light path's without its emitted-power scale)")
    only_s: jax.Array = knob(-1, "bdpt.only_s", "int", -1, MAX_BOUNCES + 2, used_by=BDPT,
                             doc="s >= 0: keep only the strategy with s light vertices, at MIS weight 1 (T12's "
                                 "per-strategy check; with pt.only_bounce = k that is the (s, t = k + 3 - s) "
                                 "strategy alone, unbiased for bounce k where t >= 2, or t = 1 with light tracing); -1: every strategy, "
                                 "MIS-weighted.  The paths and counters do not change")
    light_paths: jax.Array = knob(1.0, "bdpt.light_paths", "float", 1e-4, 1.0, used_by=BDPT,
                                  doc="light subpaths per frame as a fraction f of the pixel count N (M = max(1, "
                                      "round(f N)) of the static capacity N): pixel p connects to light path p mod M, "
                                      "light tracing splats each of the M paths with the weight N / M, and the t = 1 "
                                      "strategy's MIS count is M / N (the other strategies' is 1)")
    k_lvc: jax.Array = knob(4, "bdpt.k_lvc", "int", 1, LVC_K_MAX, used_by=BDPT, when=_lvc_on,
                            when_doc="bdpt.lvc=cell|scene",
                            doc="cache entries drawn uniformly (with replacement) from the camera vertex's key per "
                                "camera vertex and resampled to one connection (RIS, target: its unshadowed "
                                "contribution)")
    lvc_share: jax.Array = knob(0.5, "bdpt.lvc_share", "float", 0.0, 1.0, used_by=BDPT, when=_lvc_on,
                                when_doc="bdpt.lvc=cell|scene",
                                doc="the share of a connection strategy's MIS weight given to the cache connection "
                                    "where the cache can produce the path (its light vertex under the camera "
                                    "vertex's key); the pixel's own connection keeps the rest (0.5: the balance "
                                    "heuristic of two connections of equal proxy density)")
    lvc_footprint: jax.Array = knob(16.0, "bdpt.lvc_footprint", "float", 0.25, 4096.0, used_by=BDPT,
                                    when=lambda st: st.lvc == "cell", when_doc="bdpt.lvc=cell",
                                    doc="cell size in pixels at the point's distance from the camera (the grid "
                                        "level of a cache entry and of a camera vertex, both from their position)")


PARAM_DTYPES = {"mis_beta": jnp.int32, "only_s": jnp.int32, "light_paths": jnp.float32, "rr": jnp.bool_, "rr_start": jnp.int32,
                "rr_pmax": jnp.float32, "k_lvc": jnp.int32, "lvc_share": jnp.float32, "lvc_footprint": jnp.float32}


def check_params(values: dict) -> dict:
    """Plain, range-checked values of ``BDPTParams`` (defaults for fields not given); the error names the key."""
    return checked_values(BDPTParams, values, BDPTConfigError, "bdpt")


def make_params(**values) -> BDPTParams:
    return BDPTParams(**{k: jnp.asarray(v, dtype=PARAM_DTYPES[k]) for k, v in check_params(values).items()})


# ---------------------------------------------------------------------------------------------------
# MIS: pbrt-v4's ratio walk


def _remap0(x):
    return jnp.where(x != 0, x, 1.0)


def _ratio_sum(fwd, rev, lo, hi, beta2):
    """sum_{i=lo}^{hi} prod_{k=i}^{hi} (rev_k / fwd_k)^beta per lane (fwd, rev (N, M); lo, hi per lane or
    scalar; empty where hi < lo).  Zeros remapped to 1 (pbrt's remap0)."""
    m = fwd.shape[1]
    k = jnp.arange(m)[None, :]
    hi = jnp.asarray(hi)[..., None] if jnp.ndim(hi) else hi
    lo = jnp.asarray(lo)[..., None] if jnp.ndim(lo) else lo
    q = _remap0(rev) / _remap0(fwd)
    q = jnp.where(beta2, q * q, q)
    q = jnp.where(k <= hi, jnp.minimum(q, 1e30), 1.0)
    P = jnp.flip(jnp.cumprod(jnp.flip(q, axis=1), axis=1), axis=1)  # P[i] = prod_{k=i}^{hi} q_k
    return jnp.sum(jnp.where((k >= lo) & (k <= hi), P, 0.0), axis=1)


def mis_weight(cf, cr, t, lf, lr, s, delta_light, beta2, cam_lo=2, lt_count=1.0):
    """w_{s,t} of pbrt-v4's ``MISWeight``.  ``cf``/``cr`` (N, T): pdf_fwd / pdf_rev (area
    measure; solid angle for a direction: an infinite light's y_0, an escaped ray's last column) of camera vertex x_k
    in column k, with the strategy's x_{t-1}, x_{t-2} entries replaced;
    ``lf``/``lr`` (N, S): the same for light vertex y_i (column i), with y_{s-1}, y_{s-2} replaced.  The camera
    ratios run over x_{t-1} ... x_{cam_lo}: ``cam_lo`` = 2 without light tracing (x_1's ratio would be the t = 1
    strategy: excluded), 1 with it (x_1's pdf_fwd is then the camera's density of x_1); the light ratios over
    y_{s-1} ... y_0 (y_0's, the s = 0 strategy, dropped for a delta light).  ``beta2``: power heuristic
    (else balance).  ``lt_count`` = M / N: the t = 1 strategy's sample count per pixel (``bdpt.light_paths``; the
    other strategies' is 1), the balance / power heuristic's n_i: its density in every walk is scaled by it (x_1's
    ratio, the t = 1 term of a camera walk, times lt_count; for a t = 1 strategy, y_{s-1}'s ratio, a factor of every
    term, over it).  s + t = 2 has weight 1 (no ratio applies)."""
    if cam_lo == 1:  # light tracing: the camera walk's last ratio (x_1's) is the t = 1 strategy's
        cr = jnp.where(jnp.arange(cr.shape[1])[None, :] == 1, _remap0(cr) * lt_count, cr)  # remapped first
        col = jnp.atleast_1d(jnp.asarray(s) - 1)[:, None]
        lr = jnp.where((jnp.arange(lr.shape[1])[None, :] == col) & jnp.atleast_1d(jnp.asarray(t) == 1)[:, None],
                       _remap0(lr) / lt_count, lr)
    sum_c = _ratio_sum(cf, cr, cam_lo, t - 1, beta2)
    sum_l = _ratio_sum(lf, lr, jnp.where(delta_light, 1, 0), s - 1, beta2)
    return jnp.where(s + t == 2, 1.0, 1.0 / (1.0 + sum_c + sum_l))


def _disk_pdf(scene):
    """1 / (pi R^2): the area density of the point on the disk of radius R (the scene's bounding sphere: half the
    bounding box's diagonal) where a sun / environment light subpath starts, the parallel rays' density per unit
    area perpendicular to them (pbrt-v4's infinite lights)."""
    return 1.0 / (jnp.pi * (0.5 * scene.scale) ** 2)


def _put(arr, k, val):
    """arr (N, M) with column k set to val (N,): k a scalar (traced), or (N,) per row."""
    k = jnp.asarray(k)
    return jnp.where(jnp.arange(arr.shape[1])[None, :] == (k[:, None] if k.ndim else k), val[:, None], arr)


def _emit_dir_pdf(scene, li, w):
    """Solid-angle density of the light subpath's first direction ``w`` leaving emissive triangle ``li``
    (cosine about its normal; two-sided: either side with 1/2)."""
    f = scene.features
    lic = jnp.clip(li, 0, max(f.n_emissive - 1, 0))
    c = dot(scene.tri_normal[scene.light_tri[lic]], w)
    two = scene.light_two_sided[lic] > 0
    return jnp.where(two, 0.5 * jnp.abs(c) * INV_PI, jnp.maximum(c, 0.0) * INV_PI)


def _prev_geo(lrec, i, lane=None):
    """|cos| / r^2 at light vertex y_{i-1} toward y_i: a solid-angle pdf at y_i turned into area measure at y_{i-1}
    (the reverse density a connection or a light-tracing strategy substitutes there).  ``lane`` (N,): y_i of
    light path lane[n] for row n, i then per row too (the cache's entries); None: every lane's own."""
    at = (lambda a, r: a[r]) if lane is None else (lambda a, r: a[r, lane])
    d = at(lrec["x"], i) - at(lrec["x"], i - 1)
    geo = safe_div(jnp.abs(dot(at(lrec["n"], i - 1), at(lrec["wo"], i))), dot(d, d))
    inf = lrec["inf"] if lane is None else lrec["inf"][lane]
    return jnp.where((i == 1) & inf, 1.0, geo)  # y_0 of the sun / environment is a direction: pdfs stay solid-angle


def _connection(scene, g, beta, yx, yn, ywo, ymat, ybeta):
    """The unshadowed connection x -> y of camera vertex ``g`` (throughput ``beta``) and light vertex y (throughput
    ``ybeta``): C = beta f_x G f_y beta_L, and its geometry (unit w from x to y, r^2, cos at x, cos at y toward x)."""
    d = yx - g.x
    r2 = dot(d, d)
    w = d * safe_div(1.0, jnp.sqrt(r2))[:, None]
    cos_x, cos_y = dot(g.n, w), dot(yn, -w)
    G = safe_div(jnp.abs(cos_x) * jnp.abs(cos_y), r2)
    C = beta * bsdf_eval(scene, g.mat, g.n, g.wo, w) * bsdf_eval(scene, ymat, yn, ywo, -w) * ybeta * G[:, None]
    return C, w, r2, cos_x, cos_y


def _connection_pdfs(scene, j, g, cr, cgeo, i, lr, yn, ywo, ymat, ygeo, w, r2, cos_x, cos_y):
    """The four densities a connection x_j -> y_i changes for its MIS walk: pdf_rev of x_j (y's BSDF toward x) and
    x_{j-1} (x_j's BSDF from y), in the camera row ``cr``; pdf_rev of y_i (x_j's BSDF toward y) and y_{i-1} (y_i's
    BSDF from x_j, ``ygeo`` its area factor), in the light row ``lr`` (i scalar or per lane)."""
    cr_s = _put(_put(cr, j, bsdf_pdf(scene, ymat, yn, ywo, -w) * safe_div(jnp.abs(cos_x), r2)), j - 1,
                bsdf_pdf(scene, g.mat, g.n, w, g.wo) * cgeo)
    lr_s = _put(_put(lr, i, bsdf_pdf(scene, g.mat, g.n, g.wo, w) * safe_div(jnp.abs(cos_y), r2)), i - 1,
                bsdf_pdf(scene, ymat, yn, -w, ywo) * ygeo)
    return cr_s, lr_s


def _tri_light_area(scene, li):
    f = scene.features
    return scene.tri_area[scene.light_tri[jnp.clip(li, 0, max(f.n_emissive - 1, 0))]]


# ---------------------------------------------------------------------------------------------------
# The light subpath


def _is_sun(scene, idx):
    """Light index ``idx`` is the sun: BSDF rays never find it (a cone of zero solid angle to them, as pt's
    escaped rays see no sun), so it has no s = 0 strategy and its y_0 ratio is dropped from the walk, as a delta
    light's."""
    return (idx == scene.features.sun_index) if scene.features.has_sun else jnp.zeros(idx.shape, bool)


def light_subpaths(scene, accel, n_px: int, b, max_bounces: int, seed, frame, extra: int = 0, rr=None, n_paths=None):
    """Light subpaths y_0 ... y_{b+extra} on the first ``n_paths`` of N lanes (stacked (S, N, ...) records,
    S = max_bounces + 1 + extra, vertex i in
    row i; ``extra`` = 1 with light tracing, whose t = 1 strategy at s = b + 2 needs y_{b+1}):
    x, n (geometric, facing the previous vertex; y_0: the emitting side's normal, a point light: the first
    direction, the sun / environment: the point on its disk and the direction of travel -w), wo (unit, back to
    y_{i-1}), mat, beta (the throughput arriving at y_i; y_0: L_e or I over its densities), fwd / rev (pdf_fwd,
    pdf_rev in area measure; rev of y_i set once y_{i+2} is sampled; on ``inf`` lanes y_0's are solid-angle densities
    of the direction w, pbrt-v4's convention for infinite lights), alive, and ``inf`` (N,) (the sun or the
    environment started the lane).  ``n_paths`` (traced, <= N; None: N): only lanes 0 ... n_paths - 1 start a light
    path (``bdpt.light_paths``).  Returns (records dict, delta_light (N,) bool (a point light or the sun: no s = 0
    strategy), rays traced)."""
    f = scene.features
    S = max_bounces + 1 + extra
    u0 = rng.uniform(rng.BDPT_LIGHT_SAMPLE, seed, frame, (n_px, 6), 0)
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    idx, pmf = sample_light(LIGHT_SAMPLER, scene, zero3, zero3, u0[:, 0])
    x0, n0, w0, beta1, pdf_dir = zero3, zero3.at[:, 2].set(1.0), zero3.at[:, 2].set(1.0), zero3, jnp.zeros(n_px)
    fwd0 = jnp.zeros(n_px)
    alive0 = jnp.zeros(n_px, bool)
    is_point = jnp.zeros(n_px, bool)
    if f.n_emissive > 0:
        is_tri = (idx < f.n_emissive) & (pmf > 0)
        li = jnp.clip(idx, 0, f.n_emissive - 1)
        tri = scene.light_tri[li]
        v = scene.tri_verts[tri]
        b1, b2 = sample_triangle(u0[:, 1:3])
        p = v[:, 0] + b1[:, None] * (v[:, 1] - v[:, 0]) + b2[:, None] * (v[:, 2] - v[:, 0])
        nl = scene.tri_normal[tri]
        two = scene.light_two_sided[li] > 0
        n_emit = jnp.where((two & (u0[:, 5] < 0.5))[:, None], -nl, nl)
        w = to_world(sample_cosine_hemisphere(u0[:, 3:5]), n_emit)
        pd = _emit_dir_pdf(scene, li, w)
        A = scene.tri_area[tri]
        bt = scene.light_radiance[li] * (A * safe_div(jnp.abs(dot(nl, w)), pmf * pd))[:, None]
        x0, n0, w0 = (jnp.where(is_tri[:, None], a, c) for a, c in ((p, x0), (n_emit, n0), (w, w0)))
        beta1 = jnp.where(is_tri[:, None], bt, beta1)
        pdf_dir = jnp.where(is_tri, pd, pdf_dir)
        fwd0 = jnp.where(is_tri, safe_div(pmf, A), fwd0)
        alive0 = alive0 | (is_tri & (pd > 0))
    if f.n_points > 0:
        is_point = (idx >= f.n_emissive) & (idx < f.n_local) & (pmf > 0)
        pi_ = jnp.clip(idx - f.n_emissive, 0, f.n_points - 1)
        w = sample_uniform_sphere(u0[:, 3:5])
        bt = scene.point_intensity[pi_] * safe_div(1.0, pmf * INV_4PI)[:, None]
        x0 = jnp.where(is_point[:, None], scene.point_pos[pi_], x0)
        n0 = jnp.where(is_point[:, None], w, n0)
        w0 = jnp.where(is_point[:, None], w, w0)
        beta1 = jnp.where(is_point[:, None], bt, beta1)
        pdf_dir = jnp.where(is_point, INV_4PI, pdf_dir)
        fwd0 = jnp.where(is_point, pmf, fwd0)
        alive0 = alive0 | is_point
    no_s0 = jnp.zeros(n_px, bool)
    inf = jnp.zeros(n_px, bool)  # lanes whose y_0 is the sun or the environment (a direction, "at infinity")
    pdf_pos = jnp.zeros(n_px)  # the disk's area density 1 / (pi R^2) on those lanes
    if f.has_sun or f.has_env:
        # §5: direction w towards the light (its NEE density), a point on the disk of radius R (the scene's bounding
        # sphere) perpendicular to w, outside the scene, area density 1 / (pi R^2); the ray travels along -w
        ls = sample_li(scene, idx, zero3, u0[:, 3:5], types=("sun", "env"))  # NEE's direction and density
        no_s0 = _is_sun(scene, idx) & (pmf > 0)
        inf = no_s0 | ((idx == f.env_index) & (pmf > 0) if f.has_env else False)
        w_i, pd_i, L_i = ls.wi, jnp.where(inf, ls.pdf, 0.0), ls.L
        R = 0.5 * scene.scale
        disk = 0.5 * (scene.bounds_lo + scene.bounds_hi) + R * w_i + R * to_world(sample_disk(u0[:, 1:3]), w_i)
        bt = L_i * safe_div(1.0, _disk_pdf(scene) * pmf * pd_i)[:, None]
        x0 = jnp.where(inf[:, None], disk, x0)
        n0 = jnp.where(inf[:, None], -w_i, n0)
        w0 = jnp.where(inf[:, None], -w_i, w0)
        beta1 = jnp.where(inf[:, None], bt, beta1)
        pdf_pos = jnp.where(inf, _disk_pdf(scene), 0.0)
        fwd0 = jnp.where(inf, pmf * pd_i, fwd0)  # a solid-angle density: y_0 is a direction (pbrt's infinite light)
        alive0 = alive0 | (inf & (pd_i > 0))

    if n_paths is not None:
        alive0 = alive0 & (jnp.arange(n_px) < n_paths)

    def row(a):
        return jnp.zeros((S,) + a.shape, a.dtype).at[0].set(a)
    rec = {"x": row(x0), "n": row(n0), "wo": row(zero3), "mat": row(jnp.zeros(n_px, jnp.int32)),
           "beta": row(zero3), "fwd": row(fwd0), "rev": jnp.zeros((S, n_px)), "alive": row(alive0), "inf": inf}
    g0 = GBuffer(hit=alive0, x=x0, n=n0, tri=jnp.full(n_px, -1), mat=jnp.zeros(n_px, jnp.int32), wo=zero3,
                 depth=jnp.zeros(n_px), Le=zero3)
    if max_bounces + extra == 0:
        return rec, is_point | no_s0, jnp.int32(0)
    traced = alive0 & (b + extra >= 1)
    h, rays = rayquery.closest(accel, scene, x0, n0, w0, traced)
    alive1 = traced & (h.tri >= 0) & jnp.any(beta1 > 0, axis=-1)
    g1 = _next_vertex(scene, g0, w0, h, alive1)
    d = g1.x - x0
    r2 = dot(d, d)
    # y_1's area density: the emitted direction's, or (sun / environment) the disk's projected along parallel rays
    fwd1 = jnp.where(inf, pdf_pos, pdf_dir * safe_div(1.0, r2)) * jnp.abs(dot(g1.n, w0))

    def put(rec, i, g, beta, fwd, alive):
        return {**rec, "x": rec["x"].at[i].set(g.x), "n": rec["n"].at[i].set(g.n), "wo": rec["wo"].at[i].set(g.wo),
                "mat": rec["mat"].at[i].set(g.mat), "beta": rec["beta"].at[i].set(jnp.where(alive[:, None], beta, 0.0)),
                "fwd": rec["fwd"].at[i].set(jnp.where(alive, fwd, 0.0)), "alive": rec["alive"].at[i].set(alive)}
    rec = put(rec, 1, g1, beta1, fwd1, alive1)

    def body(i, c):
        rec, rays, T = c
        g = GBuffer(hit=rec["alive"][i], x=rec["x"][i], n=rec["n"][i], tri=jnp.full(n_px, -1), mat=rec["mat"][i],
                    wo=rec["wo"][i], depth=jnp.zeros(n_px), Le=zero3)
        u = rng.uniform(rng.BDPT_LIGHT_SAMPLE, seed, frame, (n_px, 3), i, bound=S)
        wi, p_w = bsdf_sample(scene, g.mat, g.n, g.wo, u)
        cos = dot(g.n, wi)
        ok = g.hit & (p_w > 0) & (cos > 0)
        weight = bsdf_eval(scene, g.mat, g.n, g.wo, wi) * safe_div(cos, p_w)[:, None]
        inv_p = jnp.ones(n_px)
        if rr is not None:  # (on, start, pmax): roulette on T, the throughput without the emitted-power scale
            on, start, pmax = rr
            survive, inv_p = roulette(on, i, start, pmax, T * weight,
                                      rng.uniform(rng.BDPT_LIGHT_RR, seed, frame, (n_px,), i, bound=S))
            ok = ok & survive
        hh, n_r = rayquery.closest(accel, scene, g.x, g.n, wi, ok)
        beta_n = rec["beta"][i] * weight * inv_p[:, None]
        alive = ok & (hh.tri >= 0) & jnp.any(beta_n > 0, axis=-1)
        gn = _next_vertex(scene, g, wi, hh, alive)
        dd = gn.x - g.x
        fwd = p_w * safe_div(jnp.abs(dot(gn.n, wi)), dot(dd, dd))
        # pdf_rev of y_{i-1}: the camera side's BSDF sample at y_i (coming from y_{i+1}) landing on y_{i-1}
        prev_x, prev_n = rec["x"][i - 1], rec["n"][i - 1]
        dp = g.x - prev_x
        geo = jnp.where((i == 1) & inf, 1.0, safe_div(jnp.abs(dot(prev_n, g.wo)), dot(dp, dp)))  # y_0 a direction
        rev = bsdf_pdf(scene, g.mat, g.n, wi, g.wo) * geo
        rec = put(rec, i + 1, gn, beta_n, fwd, alive)
        rec = {**rec, "rev": rec["rev"].at[i - 1].set(jnp.where(ok & alive, rev, 0.0))}
        return rec, rays + n_r, T * weight * inv_p[:, None]

    T0 = jnp.ones((n_px, 3), jnp.float32)
    rec, rays, _T = jax.lax.fori_loop(1, jnp.minimum(b, max_bounces) + extra, body, (rec, rays, T0))
    return rec, is_point | no_s0, rays


# ---------------------------------------------------------------------------------------------------
# The light-vertex cache (bdpt.lvc, step 50)


def lvc_key(scene, x, cam, height: int, footprint_px, scope: str):
    """(N,) uint32 cache key of points ``x``: ``scope`` = scene: 0 for every point (one key, the whole cache); cell:
    the hash (``hashgrid.hash_key``) of the grid cell holding x at the level whose cell spans ``footprint_px``
    pixels at x's distance from the camera.  The level is a function of the position alone, so a cache entry and a
    camera vertex at one point share the key, and the key is a deterministic function of the path (what the MIS
    share needs).  Real keys stay below ``_NO_KEY``."""
    if scope == "scene":
        return jnp.zeros(x.shape[0], jnp.uint32)
    base = hashgrid.base_size(scene)
    depth = jnp.sqrt(dot(x - cam.origin, x - cam.origin))
    lvl = hashgrid.level_of(footprint_px * hashgrid.pixel_size(cam, depth, height), base)
    h1, _ = hashgrid.hash_key(hashgrid.cell_coords(x, lvl, base), lvl)
    return jnp.minimum(h1, jnp.uint32(_NO_KEY - 1))


def lvc_build(scene, lrec, b, B: int, cam, height: int, footprint_px, scope: str):
    """The cache of this frame's light vertices y_1 ... y_b (rows 1 ... B of the light paths, the live ones with
    i <= b): per entry e = (i - 1) N + lane its key (``lvc_key``; ``_NO_KEY`` where empty), and the entries sorted
    by key (a stable argsort: every key's entries are one contiguous run, found by binary search).  Returns
    (keys (B, N) by row, sorted keys (B N,), order (B N,) entry of each sorted position)."""
    n_px = lrec["x"].shape[1]
    rows = jnp.arange(1, B + 1)
    X = lrec["x"][1:B + 1].reshape(-1, 3)
    valid = (lrec["alive"][1:B + 1] & (rows[:, None] <= b)).reshape(-1)
    key = jnp.where(valid, lvc_key(scene, X, cam, height, footprint_px, scope), jnp.uint32(_NO_KEY))
    order = jnp.argsort(key, stable=True).astype(jnp.int32)
    return key.reshape(B, n_px), key[order], order


# ---------------------------------------------------------------------------------------------------
# The camera subpath and the strategies


def splat_sum(pix, val, n: int):
    """(n, 3) image of the contributions ``val`` (M, 3) summed per pixel ``pix`` (M,) (entries with pix outside [0,
    n) are dropped), deterministically: a stable sort by pixel, a segmented sum by a fixed-order associative scan,
    and one write per pixel (a float scatter-add would sum in the device's order)."""
    key = jnp.where((pix >= 0) & (pix < n), pix, n).astype(jnp.int32)
    order = jnp.argsort(key, stable=True)
    k, v = key[order], val[order]
    start = jnp.concatenate([jnp.ones(1, bool), k[1:] != k[:-1]])

    def comb(a, b):
        fa, va = a
        fb, vb = b
        return fa | fb, jnp.where(fb[..., None], vb, va + vb)
    _, acc = jax.lax.associative_scan(comb, (start, v))
    last = jnp.concatenate([k[1:] != k[:-1], jnp.ones(1, bool)])
    rows = jnp.where(last & (k < n), k, n)  # each real pixel once; the rest to a spare row that is dropped
    return jnp.zeros((n + 1, val.shape[-1]), val.dtype).at[rows].set(acc)[:n]


def camera_pdf_w(cam, screen, w):
    """Solid-angle density of the pinhole camera's ray direction ``w`` (unit, from the camera), uniform over the
    image plane at distance 1 of area A = 4 tan^2(fov / 2) aspect: 1 / (A cos^3 theta) inside the frustum."""
    aspect = screen.width / screen.height
    area = 4.0 * cam.tan_half_fov * cam.tan_half_fov * aspect
    c = dot(w, jnp.broadcast_to(cam.forward, w.shape))
    return jnp.where(c > 0, safe_div(1.0, area * c * c * c), 0.0)


def trace_bdpt(scene, accel, g: GBuffer, st: PTStatic, p: PTParams, bp: BDPTParams, seed, frame,
               light_tracing: bool = False, cam=None, screen=None, lvc: str = "off", qr=None):
    """Radiance (N, 3) of the bdpt estimator from the G-buffer ``g``, the frame's ``Counters`` and the visibility
    cache's lane records (None without ``qr``).  ``light_tracing`` (static) adds the t = 1 strategies, splatted
    through ``cam`` (this frame's camera) onto ``screen``; ``lvc`` (static, ``bdpt.lvc``) the light-vertex cache's
    connections (``lvc_connect``); ``qr`` (a ``viscache.query.Querier``, or None) answers the connections' shadow
    rays (``con_vis``)."""
    f = scene.features
    lt = bool(light_tracing)
    cam_lo = 1 if lt else 2
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    only_b = jnp.asarray(p.only_bounce, jnp.int32)
    only_s = jnp.asarray(bp.only_s, jnp.int32)

    def sel(w, s, t):
        """The weight of strategy (s, t) in the image: its MIS weight ``w``, or 1 under ``bdpt.only_s`` = s, and 0
        where ``pt.only_bounce`` / ``bdpt.only_s`` leave it out (a select: paths and counters are unchanged)."""
        keep = ((only_b < 0) | (s + t - 3 == only_b)) & ((only_s < 0) | (s == only_s))
        return jnp.where(keep, jnp.where(only_s >= 0, 1.0, w), 0.0)

    Le = jnp.where(sel(1.0, 0, 2) > 0, g.Le, zero3)  # s + t = 2: the emission x_1 shows the camera
    if f.n_lights == 0:
        return Le, Counters.zeros().set(vis_queries=jnp.sum(g.hit)), None
    B = st.max_bounces
    b = jnp.clip(jnp.asarray(p.bounces, jnp.int32), 0, B)
    beta2 = jnp.asarray(bp.mis_beta, jnp.int32) == 2
    T = B + 3  # camera vertices x_0 ... x_{B+2}
    emitters = f.n_emissive > 0 or f.has_env  # what a BSDF ray can hit
    bound = B + 2  # pt's vertex streams: indices j in [1, B + 1]

    rr_on = jnp.asarray(bp.rr, jnp.bool_)
    rr_start = jnp.asarray(bp.rr_start, jnp.int32)
    rr_pmax = jnp.asarray(bp.rr_pmax, jnp.float32)
    # bdpt.light_paths: M = round(f N) light paths (lanes 0 ... M - 1); pixel p connects to light path p mod M
    n_paths = jnp.clip(jnp.round(jnp.asarray(bp.light_paths, jnp.float32) * n_px).astype(jnp.int32), 1, n_px)
    lt_count = n_paths.astype(jnp.float32) / n_px  # light tracing's samples per pixel (its MIS count)
    lrec, delta_light, light_rays = light_subpaths(scene, accel, n_px, b, B, seed, frame, extra=int(lt),
                                                   rr=(rr_on, rr_start, rr_pmax), n_paths=n_paths)
    lf_all, lr_all = lrec["fwd"].T, lrec["rev"].T  # (N, S) by light path
    own = jnp.arange(n_px) % n_paths  # the light path each pixel connects to (the identity at f = 1)
    prec = {k: (a[own] if k == "inf" else a[:, own]) for k, a in lrec.items()}  # ... its records, by pixel
    plf, plr, pdelta = lf_all[own], lr_all[own], delta_light[own]

    def mis(cf, cr, t, lf, lr, s, delta):
        return mis_weight(cf, cr, t, lf, lr, s, delta, beta2, cam_lo, lt_count)
    pdf_disk = _disk_pdf(scene)  # the sun's / environment's light-path start (area)
    vc_on = qr is not None and qr.vc.answers("nee")

    def con_vis(j, x, n, w, dist, live, C):
        """The connection x_j -> y (unit ``w``, length ``dist``): C on ``live`` lanes times its visibility, traced or
        (``qr``) the visibility cache's answer at path vertex k = j - 1 (stage nee: the cell-pair key of x's cell
        and y's bucket, y a surface point: the local-light tag; cv_rr keeps the expectation).  Returns (C V,
        counters (the shadow rays and the cache's), records)."""
        if not vc_on:
            vis, n_r = rayquery.shadow(accel, scene, x, n, w, dist, live)
            return jnp.where((live & vis)[:, None], C, 0.0), Counters.zeros().set(shadow_rays=n_r), None
        ans = rayquery.shadow_cached(qr, "nee", j - 1, accel, scene, x, n, jnp.full(n_px, -1, jnp.int32), w, dist,
                                     live)
        return rayquery.shadowed(ans, C, live), ans.counters, ans.rec
    use_lvc = lvc != "off" and B >= 1
    if use_lvc:
        lvc_keys, lvc_sorted, lvc_order = lvc_build(scene, lrec, b, B, cam, screen.height, bp.lvc_footprint, lvc)
        n_live = jnp.sum(lvc_keys != jnp.uint32(_NO_KEY), dtype=jnp.int32)  # entries (the scene scope's one run)
        pkeys = lvc_keys[:, own]  # the keys of each pixel's own light vertices
        share = jnp.clip(jnp.asarray(bp.lvc_share, jnp.float32), 0.0, 1.0)
        k_lvc = jnp.clip(jnp.asarray(bp.k_lvc, jnp.int32), 1, LVC_K_MAX)

        def key_of(x):
            return lvc_key(scene, x, cam, screen.height, bp.lvc_footprint, lvc)

    def nee(j, g, beta, cf, cr, cgeo, u_l):
        """s = 1 at x_j (t = j + 1): a light from the power sampler, a point on it, one shadow ray."""
        idx, pmf = sample_light(LIGHT_SAMPLER, scene, g.x, g.n, u_l[:, 0])
        ls = sample_li(scene, idx, g.x, u_l[:, 1:])
        cos_x = dot(g.n, ls.wi)
        fs = bsdf_eval(scene, g.mat, g.n, g.wo, ls.wi)
        p_light = pmf * ls.pdf
        unshadowed = ls.L * fs * safe_div(jnp.maximum(cos_x, 0.0), p_light)[:, None]
        live = g.hit & ls.valid & (cos_x > 0) & (p_light > 0) & (luminance(unshadowed) > 0)
        vis, rays = rayquery.shadow(accel, scene, g.x, g.n, ls.wi, ls.dist, live)
        w = jnp.ones(n_px)
        r2 = ls.dist * ls.dist
        local = idx < f.n_local
        if f.n_local > 0:
            is_tri = idx < f.n_emissive
            cos_l = jnp.abs(dot(scene.tri_normal[scene.light_tri[jnp.clip(idx, 0, max(f.n_emissive - 1, 0))]],
                                ls.wi)) if f.n_emissive > 0 else jnp.ones(n_px)
            e_pdf = jnp.where(is_tri, _emit_dir_pdf(scene, idx, -ls.wi), INV_4PI) if f.n_emissive > 0 \
                else jnp.full(n_px, INV_4PI)
            cr1 = _put(_put(cr, j, e_pdf * safe_div(jnp.abs(cos_x), r2)), j - 1,
                       bsdf_pdf(scene, g.mat, g.n, ls.wi, g.wo) * cgeo)
            A = _tri_light_area(scene, idx) if f.n_emissive > 0 else jnp.ones(n_px)
            lf1 = jnp.where(is_tri, safe_div(pmf, A), pmf)[:, None]
            lr1 = (bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi) * safe_div(cos_l, r2))[:, None]
            w_loc = mis(cf, cr1, j + 1, lf1, lr1, 1, ls.delta | ~is_tri)
            w = jnp.where(local, w_loc, w)
        if f.has_sun or f.has_env:  # y_0 a direction: its densities solid-angle, x_j's reverse one the disk's
            cr1 = _put(_put(cr, j, pdf_disk * jnp.abs(cos_x)), j - 1, bsdf_pdf(scene, g.mat, g.n, ls.wi, g.wo) * cgeo)
            lr1 = bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)[:, None]
            no_s0 = _is_sun(scene, idx)
            w = jnp.where(idx >= f.n_local, mis(cf, cr1, j + 1, p_light[:, None], lr1, 1, no_s0), w)
        w = sel(w, 1, j + 1)
        c = jnp.where((live & vis)[:, None], beta * unshadowed * w[:, None], 0.0)
        return c, jnp.sum(g.hit).astype(jnp.int32), rays

    def connect(j, g, beta, cf, cr, cgeo, key_x):
        """s >= 2 at x_j (t = j + 1): y_{s-1} of the lane's light path, s = 2 ... b + 2 - j, one shadow ray each.
        With the cache, a path whose y_{s-1} shares x_j's key keeps 1 - bdpt.lvc_share of its weight here (the cache
        connection can produce it and takes the rest)."""
        def body(s, c):
            acc, q, cnt, rec = c
            i = s - 1
            yn, ywo, ymat = prec["n"][i], prec["wo"][i], prec["mat"][i]
            C, w, r2, cos_x, cos_y = _connection(scene, g, beta, prec["x"][i], yn, ywo, ymat, prec["beta"][i])
            attempt = g.hit & prec["alive"][i] & (r2 > 0)
            live = attempt & (luminance(C) > 0)
            cr_s, lr_s = _connection_pdfs(scene, j, g, cr, cgeo, i, plr, yn, ywo, ymat, _prev_geo(prec, i), w, r2,
                                          cos_x, cos_y)
            wgt = sel(mis(cf, cr_s, j + 1, plf, lr_s, s, pdelta), s, j + 1)
            if use_lvc:
                wgt = wgt * (1.0 - share * (pkeys[i - 1] == key_x))
            CV, cc, rec_s = con_vis(j, g.x, g.n, w, jnp.sqrt(r2), live, C * wgt[:, None])
            if rec is not None:  # the cache learns from each vertex's s = 2 connection (one record row per x_j)
                rec = jax.tree.map(lambda a, r_: jnp.where(s == 2, r_, a), rec, rec_s)
            return acc + CV, q + jnp.sum(attempt).astype(jnp.int32), cnt + cc, rec
        rec0 = vc_query.empty_records(qr, 1, n_px) if vc_on else None
        rec0 = None if rec0 is None else jax.tree.map(lambda a: a[0], rec0)
        acc, q, cnt, rec = jax.lax.fori_loop(2, b + 3 - j, body, (zero3, jnp.int32(0), Counters.zeros(), rec0))
        return acc, q, cnt, rec

    def lvc_connect(j, g, beta, cf, cr, cgeo, key_x):
        """The cache connection at x_j (t = j + 1, j <= b): ``bdpt.k_lvc`` entries drawn uniformly from the run of
        x_j's key (n entries, of this frame's M light paths), resampled by weighted reservoir sampling with the
        target p^ = luminance of the unshadowed connection C (beta f_x G f_y beta_L), one shadow ray to the winner
        Y = y_{s-1} of light path ``lane``.  One uniform draw estimates sum_paths sum_{y of the key} C(y) / M without
        bias by (n / M) C (every light path independent of this pixel's camera path); RIS over k draws makes it
        C(Y) (n / M) sum_q p^(y_q) / (k p^(Y)).  Entries with s + t > b + 3 have p^ = 0.  The winner's MIS weight:
        its strategy's w_{s,t} from the ratio walk over light path ``lane``'s densities, times bdpt.lvc_share (the
        own connection keeps the rest: the two share w_{s,t}, so the weights still sum to one)."""
        M = lvc_sorted.shape[0]
        if lvc == "scene":  # one key: the run is every live entry, sorted first
            lo, n_e = jnp.zeros(n_px, jnp.int32), jnp.broadcast_to(n_live, (n_px,))
        else:  # the binary search unrolled: one kernel, not a loop of ~log2(M) launches
            lo = jnp.searchsorted(lvc_sorted, key_x, side="left", method="scan_unrolled").astype(jnp.int32)
            n_e = jnp.searchsorted(lvc_sorted, key_x, side="right", method="scan_unrolled").astype(jnp.int32) - lo
        can = g.hit & (n_e > 0) & (j <= b)

        def entry(e):
            i, lane = e // n_px + 1, e % n_px
            yn, ywo, ymat = lrec["n"][i, lane], lrec["wo"][i, lane], lrec["mat"][i, lane]
            C, w, r2, cos_x, cos_y = _connection(scene, g, beta, lrec["x"][i, lane], yn, ywo, ymat,
                                                 lrec["beta"][i, lane])
            ok = can & lrec["alive"][i, lane] & (r2 > 0) & (i <= b + 1 - j)
            return jnp.where(ok[:, None], C, 0.0), (i, lane, yn, ywo, ymat, w, r2, cos_x, cos_y)

        def draw(q, c):
            wsum, e_sel, lum_sel = c
            u = rng.uniform(rng.BDPT_LVC, seed, frame, (n_px, 2), j * LVC_K_MAX + q, bound=rng.BDPT_LVC.capacity)
            pos = lo + jnp.minimum((u[:, 0] * n_e).astype(jnp.int32), jnp.maximum(n_e - 1, 0))
            e = lvc_order[jnp.clip(pos, 0, M - 1)]
            lum = luminance(entry(e)[0])
            wsum = wsum + lum
            take = (lum > 0) & (u[:, 1] * wsum < lum)
            return wsum, jnp.where(take, e, e_sel), jnp.where(take, lum, lum_sel)

        wsum, e, lum_y = jax.lax.fori_loop(0, k_lvc, draw, (jnp.zeros(n_px), jnp.zeros(n_px, jnp.int32),
                                                            jnp.zeros(n_px)))
        C, (i, lane, yn, ywo, ymat, w, r2, cos_x, cos_y) = entry(e)
        live = can & (wsum > 0) & (lum_y > 0)
        # MIS: the path x_0 ... x_j y_{s-1} ... y_0 of light path ``lane`` (s = i + 1 per lane)
        cr_s, lr_s = _connection_pdfs(scene, j, g, cr, cgeo, i, lr_all[lane], yn, ywo, ymat, _prev_geo(lrec, i, lane),
                                      w, r2, cos_x, cos_y)
        s = i + 1
        wgt = sel(mis(cf, cr_s, j + 1, lf_all[lane], lr_s, s, delta_light[lane]), s, j + 1)
        scale = n_e.astype(jnp.float32) / n_paths * safe_div(wsum, k_lvc * lum_y)
        L, cc, _rec = con_vis(j, g.x, g.n, w, jnp.sqrt(r2), live, C * (wgt * share * scale)[:, None])
        return L, jnp.sum(can).astype(jnp.int32), cc

    def vertex(c):
        j, g, beta, cf, cr, cgeo, L, cnt, recs = c
        if_j1 = j == 1
        u_l1, u_b1 = vanilla_uniforms(scene, seed, frame, n_px, need_bsdf=True)
        u_lj = rng.uniform(rng.PT_NEE_SAMPLE, seed, frame, (n_px, 3), j, bound=bound)
        u_bj = rng.uniform(rng.PT_BSDF_SAMPLE, seed, frame, (n_px, 3), j, bound=bound)
        u_l = jnp.where(if_j1, u_l1, u_lj)
        u_b = jnp.where(if_j1, u_b1, u_bj)
        L_nee, q_nee, sh_nee = nee(j, g, beta, cf, cr, cgeo, u_l)
        key_x = key_of(g.x) if use_lvc else None
        L_con, q_con, c_con, rec_j = connect(j, g, beta, cf, cr, cgeo, key_x)
        if use_lvc:
            L_lvc, q_lvc, c_lvc = lvc_connect(j, g, beta, cf, cr, cgeo, key_x)
            L_con, q_con, c_con = L_con + L_lvc, q_con + q_lvc, c_con + c_lvc
        if recs is not None:  # row j - 1: x_j's records (the loop visits each j once)
            recs = jax.tree.map(lambda buf, r_: buf.at[j - 1].set(r_), recs, rec_j)
        # the BSDF ray x_j -> x_{j+1} (pt's continuation; traced also at j = b + 1 for the emission it finds)
        wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u_b)
        cos_b = dot(g.n, wi)
        ok = g.hit & (p_b > 0) & (cos_b > 0) & ((j <= b) | emitters)  # at x_{b+1}: only for emission (pt's rule)
        weight = bsdf_eval(scene, g.mat, g.n, g.wo, wi) * safe_div(cos_b, p_b)[:, None]
        # Russian roulette on the BSDF ray (pt's rule and stream): P = min(rr_pmax, max_c beta weight)
        survive, inv_p = roulette(rr_on, j, rr_start, rr_pmax, beta * weight,
                                  rng.uniform(rng.PT_RR_DRAW, seed, frame, (n_px,), j, bound=bound))
        ok = ok & survive
        h, n_bsdf = rayquery.closest(accel, scene, g.x, g.n, wi, ok)
        beta_n = beta * weight * inv_p[:, None]
        hit = ok & (h.tri >= 0)
        gn = _next_vertex(scene, g, wi, h, hit)
        dd = gn.x - g.x
        t2 = dot(dd, dd)
        cf = _put(cf, j + 1, jnp.where(hit, p_b * safe_div(jnp.abs(dot(gn.n, wi)), t2), 0.0))
        cr = _put(cr, j - 1, bsdf_pdf(scene, g.mat, g.n, wi, g.wo) * cgeo)
        cgeo_n = safe_div(jnp.abs(cos_b), t2)  # |cos_j| / t^2: a solid-angle pdf at x_{j+1} toward x_j -> area at x_j
        # s = 0: the emission x_{j+1} sends back to x_j (t = j + 2)
        L_emit = zero3
        if f.n_emissive > 0:
            tri = jnp.clip(gn.tri, 0, f.n_tris - 1)
            cos_l = -dot(scene.tri_normal[tri], wi)
            Le = emitted(scene, jnp.where(hit, h.tri, -1), cos_l)
            li = scene.tri_light[tri]
            is_l = hit & (li >= 0)
            pmf = light_pmf(LIGHT_SAMPLER, scene, g.x, g.n, li)
            cr0 = _put(_put(cr, j + 1, safe_div(pmf, _tri_light_area(scene, li))), j,
                       _emit_dir_pdf(scene, li, -wi) * cgeo_n)
            w0 = sel(mis(cf, cr0, j + 2, plf[:, :1], plr[:, :1], 0, pdelta), 0, j + 2)
            L_emit = jnp.where(is_l[:, None], beta_n * Le * w0[:, None], 0.0)
        if f.has_env:  # the escaped ray: x_{j+1} is the direction wi (pdf_fwd p_b, pdf_rev the light's, solid angle)
            miss = ok & (h.tri < 0)
            p_l = light_pmf(LIGHT_SAMPLER, scene, g.x, g.n, jnp.full(n_px, f.env_index)) * env_pdf(scene, wi)
            cre = _put(_put(cr, j + 1, p_l), j, pdf_disk * jnp.abs(cos_b))
            w0 = sel(mis(_put(cf, j + 1, p_b), cre, j + 2, plf[:, :1], plr[:, :1], 0, pdelta), 0, j + 2)
            L_emit = L_emit + jnp.where(miss[:, None], beta_n * env_radiance(scene, wi) * w0[:, None], 0.0)
        alive = hit & (j <= b) & jnp.any(beta_n > 0, axis=-1)
        gn = gn.replace(hit=alive)
        cnt = (cnt + c_con).add(vis_queries=q_nee + q_con, shadow_rays=sh_nee, bsdf_rays=n_bsdf)
        L = L + jax.lax.optimization_barrier(L_nee + L_con + L_emit)
        return j + 1, gn, jnp.where(alive[:, None], beta_n, 0.0), cf, cr, cgeo_n, L, cnt, recs

    def cond(c):
        return (c[0] <= b + 1) & jnp.any(c[1].hit)

    cf0 = jnp.zeros((n_px, T), jnp.float32)
    cnt0 = Counters.zeros().set(bsdf_rays=light_rays)
    cf1 = cf0
    if lt:  # x_1's pdf_fwd: the camera's density of the direction to it, in area measure at x_1
        cf1 = _put(cf0, 1, jnp.where(g.hit, camera_pdf_w(cam, screen, -g.wo) *
                                     safe_div(jnp.abs(dot(g.n, g.wo)), g.depth * g.depth), 0.0))
    recs0 = vc_query.empty_records(qr, B + 1, n_px) if vc_on else None  # row j - 1: x_j's s = 2 connection
    c0 = (jnp.int32(1), g, jnp.ones((n_px, 3), jnp.float32), cf1, cf0, jnp.zeros(n_px), Le, cnt0, recs0)
    _, _, _, _, _, _, L, cnt, recs = jax.lax.while_loop(cond, vertex, c0)
    if lt:
        L_lt, q_lt, sh_lt = light_trace(scene, accel, lrec, lf_all, lr_all, delta_light, b, B, cam, screen, cf0,
                                        beta2, sel, lt_count)
        L = L + L_lt
        cnt = cnt.add(vis_queries=q_lt, shadow_rays=sh_lt)
    if recs is not None:
        recs = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:]), recs)
    return L, cnt, recs


def light_trace(scene, accel, lrec, lf_all, lr_all, delta_light, b, B, cam, screen, cf0, beta2, sel, lt_count=1.0):
    """The t = 1 strategies: light vertex y_i (i = 1 ... b + 1, s = i + 1) connected to the pinhole by one shadow ray
    and splatted to the pixel it projects to.  Its contribution to that pixel's measurement (the box-filtered mean
    radiance over the pixel, M light paths for N pixels) is beta_L(y_i) f(y_i) |cos_y| p_cam(w) / d^2, p_cam the
    camera's solid-angle density of the direction w (``camera_pdf_w``): pbrt-v4's We / pdf with the film's 1/spp,
    over lt_count.
    The ratio walk's reversed densities at y_i (the camera generating it: p_cam |cos_y| / d^2) and y_{i-1} (the BSDF
    at y_i sampled from the camera's direction) replace the light path's.  ``lt_count`` = M / N (``bdpt.light_paths``):
    M light paths splat onto N pixels, so each splat weighs 1 / lt_count and the strategy's MIS count is lt_count.
    Returns (image (N, 3), attempts, rays)."""
    n_px = screen.n
    W, H = screen.width, screen.height
    R = B + 1  # rows y_1 ... y_{B+1}

    def body(i, c):
        pix_buf, val_buf, q, rays = c
        yx, yn, ywo = lrec["x"][i], lrec["n"][i], lrec["wo"][i]
        ymat, ybeta, yalive = lrec["mat"][i], lrec["beta"][i], lrec["alive"][i]
        dv = cam.origin - yx
        d2 = dot(dv, dv)
        d = jnp.sqrt(d2)
        w = dv * safe_div(1.0, d)[:, None]  # y -> camera
        col, row, _ = project(cam, yx, screen)
        p_cam = camera_pdf_w(cam, screen, -w)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H) & (p_cam > 0)
        pix = jnp.clip(jnp.floor(row), 0, H - 1).astype(jnp.int32) * W + \
            jnp.clip(jnp.floor(col), 0, W - 1).astype(jnp.int32)
        cos_y = jnp.abs(dot(yn, w))
        C = ybeta * bsdf_eval(scene, ymat, yn, ywo, w) * safe_div(cos_y * p_cam, d2 * lt_count)[:, None]
        attempt = yalive & inside & (d2 > 0)
        live = attempt & (luminance(C) > 0)
        vis, n_r = rayquery.shadow(accel, scene, yx, yn, w, d, live)
        ygeo = _prev_geo(lrec, i)
        lr_s = _put(_put(lr_all, i, p_cam * safe_div(cos_y, d2)), i - 1, bsdf_pdf(scene, ymat, yn, w, ywo) * ygeo)
        s = i + 1
        wgt = sel(mis_weight(cf0, cf0, 1, lf_all, lr_s, s, delta_light, beta2, 1, lt_count), s, 1)
        val = jnp.where((live & vis)[:, None], C * wgt[:, None], 0.0)
        pix_buf = pix_buf.at[i - 1].set(jnp.where(live & vis, pix, n_px))
        val_buf = val_buf.at[i - 1].set(val)
        return pix_buf, val_buf, q + jnp.sum(attempt).astype(jnp.int32), rays + n_r

    c0 = (jnp.full((R, n_px), n_px, jnp.int32), jnp.zeros((R, n_px, 3), jnp.float32), jnp.int32(0), jnp.int32(0))
    pix_buf, val_buf, q, rays = jax.lax.fori_loop(1, b + 2, body, c0)
    return splat_sum(pix_buf.reshape(-1), val_buf.reshape(-1, 3), n_px), q, rays


def bdpt_pass(cfg, fin, v):
    """Stage: bdpt from the G-buffer (the radiance and its ray counts; with the visibility cache, the connections'
    lane records for the frame's one update)."""
    L, c, recs = trace_bdpt(fin.scene, fin.accel, v.g, cfg.pt, fin.params.pt, fin.params.bdpt, fin.params.seed,
                            fin.frame, light_tracing=cfg.bdpt.light_tracing, cam=v.cam, screen=cfg.screen,
                            lvc=cfg.bdpt.lvc, qr=vc_stage.querier(cfg, fin, v))
    if recs is not None:
        v = v.replace(vc=v.vc + (recs,))
    return v.replace(L=L, counters=v.counters + c)


__all__ = ["BDPT", "BDPTConfigError", "BDPTParams", "BDPTStatic", "LIGHT_SAMPLER", "LVC_SCOPES", "bdpt_pass",
           "check_params", "camera_pdf_w", "lvc_build", "lvc_key", "light_subpaths", "light_trace", "make_params", "mis_weight", "splat_sum", "trace_bdpt"]
