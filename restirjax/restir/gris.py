"""GRIS building blocks for ``restir_pt`` (pathtracing.md §4): path reservoir, reconnection shift, the hybrid's
reconnection-vertex rule, and the MIS weights of temporal/spatial reuse.  Pure, vectorised, jit-compatible.

What is here (and tested in tests/test_gris.py):

* ``PathReservoir`` (§4.2): SoA pytree over N lanes with ``empty``, ``stream`` (RIS with a given weight, selection
  with a given uniform, strict ``u * w_sum < w`` as ``reservoir.stream``), ``finalize`` (W = w_sum / p̂(Y), 0 where
  p̂ = 0 or the result is not finite), ``clamp_m`` / ``cap_history`` (M <- min(M, m_cap M_c)).
* ``reconnect`` / ``reconnect_reservoir`` (§4.3): the reconnection shift y_{k-1} -> x_k (y_1 -> x_2 for k = 2) with
  its PSS Jacobian as the three factors of §4.3, returned separately (``J_prev``, ``J_geom``, ``J_rc``) and as a
  product, the offset's contribution F' *from y_{k-1} on* (the caller multiplies by the offset prefix throughput
  beta'_{k-1}; beta'_1 = 1 for k = 2), the offset's rc data (p_prev', p_rc', g_rc': what the inverse shift needs),
  and the visibility ray y_{k-1} -> x_k (origin, direction, t_max; also (wi, dist) for ``rayquery.shadow``) that
  the caller traces: **visibility is not in F'**.  J = 0, NaN or inf (or F' not finite) => ``valid`` false, and
  every output of an invalid lane is 0.
* ``rough``, ``select_rc_vertex``, ``hybrid_invertible`` (§4.3 hybrid): the deterministic rc-vertex index k of a
  path (``K_NONE`` = 0 => pure replay) and the check on the offset that it reproduces k.
* ``talbot_mis``, ``pairwise_mis``, ``constant_mis`` (§4.4): MIS weights as pure functions of the M's and the
  targets p̂_{←i}(y) = p̂_i(T_i^{-1}(y)) |J_{T_i^{-1}}(y)| (the caller evaluates those through the inverse shifts);
  ``effective_sum`` is the partition-of-unity sum over the techniques that can produce y.

The integrator that uses them is ``integrators/restir_pt.py`` (candidates, random replay, the hybrid walk, temporal
and spatial passes with screen or world-space cell neighbours, suffix reuse at x_2, counters); a persistent
world-space pool is not implemented.

Conventions (pathtracing.md §0, §4.2).  Vertex j of a path is x_j (x_0 the camera, x_1 the primary hit);
``len`` is the index of the last vertex (a light sample for NEE, the emitter hit for BSDF emission), so an
indirect path has len >= 3 and its scattering vertices are x_1 ... x_{len-1}.  ω_k leaves x_k towards x_{k+1}.
``rc_L`` is the PSS contribution downstream of x_k's BSDF weight: ``F = beta_{k-1} w_{k-1} f_k |cos θ_k^out| rc_L
mis / p_rc`` (no division by p_rc when ω_k is NEE).  When the last edge starts at x_k (len = k + 1), ``rc_L``
excludes that edge's MIS weight, which the shift recomputes from the stored ``p_l`` (NEE: h_β(p_l, p_b'),
BSDF emission: h_β(p_b', p_l); 1 for point lights and the sun).  ``p_prev`` = p_b(ω_{k-1} | x_{k-1}), ``p_rc`` =
p_b(ω_k | x_k) (stored also for NEE: it enters the recomputed MIS weight, not J), ``g_rc`` = |cos θ_k| / t_k^2 with
θ_k at x_k against the incoming edge.  An rc edge that escapes to the environment (``FLAG_RC_ENV``) stores its
direction ω_{k-1} in ``rc_wi``; the shift keeps the direction, the geometric and x_k factors are 1, and ``rc_L`` is
the environment radiance (its MIS weight h_β(p_b', p_l) is recomputed from the stored p_l).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..bsdf import bsdf_eval, bsdf_pdf
from ..geometry import shadow_ray
from ..sampling import dot, luminance, safe_div
from ..types import pytree_dataclass

K_NONE = 0  # k_rc of a path without a reconnection vertex (pure replay); real k >= 2

# flags (u16)
FLAG_NEE = 1 << 0  # last edge is NEE (else BSDF-sampled emission)
LIGHT_SHIFT = 1  # bits 1-2: light type of the last edge
LIGHT_MASK = 0b11 << LIGHT_SHIFT
LIGHT_TRI, LIGHT_POINT, LIGHT_SUN, LIGHT_ENV = 0, 1, 2, 3
FLAG_RC_ENV = 1 << 3  # the rc edge escapes to the environment (rc vertex at infinity)

_F32 = jnp.float32


def make_flags(nee, light_type, rc_env=False):
    """Pack the u16 flags from (last edge NEE, light type LIGHT_*, rc edge escapes)."""
    nee = jnp.asarray(nee, bool)
    f = (jnp.where(nee, FLAG_NEE, 0) | (jnp.asarray(light_type, jnp.int32) << LIGHT_SHIFT)
         | jnp.where(jnp.asarray(rc_env, bool), FLAG_RC_ENV, 0))
    return f.astype(jnp.uint16)


def flag_nee(flags):
    return (flags.astype(jnp.int32) & FLAG_NEE) != 0


def flag_light(flags):
    return (flags.astype(jnp.int32) & LIGHT_MASK) >> LIGHT_SHIFT


def flag_rc_env(flags):
    return (flags.astype(jnp.int32) & FLAG_RC_ENV) != 0


# --------------------------------------------------------------------------------------------------------------------
# Path reservoir (§4.2)
# --------------------------------------------------------------------------------------------------------------------

@pytree_dataclass
class PathReservoir:
    """One path reservoir per lane (SoA).  88 B of state + ``age`` (u8) when stored; ``w_sum`` only while
    streaming.  ``len == 0`` marks an empty reservoir."""

    W: jax.Array  # (N,) f32 unbiased contribution weight (after ``finalize``)
    M: jax.Array  # (N,) f32 confidence
    p_hat: jax.Array  # (N,) f32 target lum(F) of the kept path at the owner
    w_sum: jax.Array  # (N,) f32 running resampling weight (streaming only)
    F: jax.Array  # (N, 3) f32 cached contribution at the owner
    len: jax.Array  # (N,) u8 index of the last vertex (0 = empty)
    k_rc: jax.Array  # (N,) u8 reconnection vertex index (K_NONE = pure replay)
    flags: jax.Array  # (N,) u16 FLAG_* / light type
    src_pix: jax.Array  # (N,) i32 pixel whose random numbers made the path (-1 = none)
    src_frame: jax.Array  # (N,) u32 frame whose random numbers made the path
    rc_tri: jax.Array  # (N,) i32 triangle of x_k (-1 = none)
    rc_bary: jax.Array  # (N, 2) f32 barycentrics (b1, b2) of x_k on rc_tri (accel convention)
    rc_wi: jax.Array  # (N, 3) f32 ω_k leaving x_k (env rc edge: ω_{k-1})
    rc_L: jax.Array  # (N, 3) f32 contribution downstream of x_k's BSDF weight (see module doc)
    p_prev: jax.Array  # (N,) f32 p_b(ω_{k-1} | x_{k-1})
    p_rc: jax.Array  # (N,) f32 p_b(ω_k | x_k)
    g_rc: jax.Array  # (N,) f32 |cos θ_k| / t_k^2
    p_l: jax.Array  # (N,) f32 light proxy density of the last edge
    age: jax.Array  # (N,) u8 frames since the path was sampled

    @property
    def valid(self):
        return self.len > 0


SAMPLE_FIELDS = ("F", "len", "k_rc", "flags", "src_pix", "src_frame", "rc_tri", "rc_bary", "rc_wi", "rc_L",
                 "p_prev", "p_rc", "g_rc", "p_l", "age")


def empty(n: int) -> PathReservoir:
    z = jnp.zeros((n,), _F32)
    z3 = jnp.zeros((n, 3), _F32)
    return PathReservoir(W=z, M=z, p_hat=z, w_sum=z, F=z3, len=jnp.zeros((n,), jnp.uint8),
                         k_rc=jnp.zeros((n,), jnp.uint8), flags=jnp.zeros((n,), jnp.uint16),
                         src_pix=jnp.full((n,), -1, jnp.int32), src_frame=jnp.zeros((n,), jnp.uint32),
                         rc_tri=jnp.full((n,), -1, jnp.int32), rc_bary=jnp.zeros((n, 2), _F32), rc_wi=z3, rc_L=z3,
                         p_prev=z, p_rc=z, g_rc=z, p_l=z, age=jnp.zeros((n,), jnp.uint8))


def _sel(take, a, b):
    return jnp.where(take.reshape(take.shape + (1,) * (a.ndim - take.ndim)), a, b)


def stream(r: PathReservoir, cand: PathReservoir, w, p_hat, u, m_add=1.0) -> PathReservoir:
    """Stream one candidate path ``cand`` (its sample fields; its W/M/w_sum are ignored) with resampling weight
    ``w`` (initial candidates: lum(F) / source density; reuse: m_i p̂_c(T X_i) W_i |J_i|) and target ``p_hat`` at
    the owner.  Kept with probability w / w_sum via the uniform ``u`` in [0, 1) (strict ``u w_sum < w``).  Weights
    that are <= 0, NaN or inf, or belong to an empty candidate, count as 0.  M grows by ``m_add``."""
    w = jnp.asarray(w, _F32)
    ok = cand.valid & (w > 0) & jnp.isfinite(w)
    w = jnp.where(ok, w, 0.0)
    w_sum = r.w_sum + w
    take = (u * w_sum < w) & ok
    new = {f: _sel(take, getattr(cand, f), getattr(r, f)) for f in SAMPLE_FIELDS}
    return r.replace(w_sum=w_sum, p_hat=jnp.where(take, p_hat, r.p_hat), M=r.M + m_add, **new)


def finalize(r: PathReservoir) -> PathReservoir:
    """W = w_sum / p̂(Y); 0 (and the reservoir emptied of its sample: len 0) where p̂ = 0 or W is not finite."""
    ok = r.valid & (r.p_hat > 0)
    W = jnp.where(ok, r.w_sum / jnp.where(ok, r.p_hat, 1.0), 0.0)
    W = jnp.where(jnp.isfinite(W), W, 0.0)
    return r.replace(W=W, len=jnp.where(W > 0, r.len, 0).astype(jnp.uint8))


def clamp_m(r: PathReservoir, m_max) -> PathReservoir:
    """M <- min(M, m_max) (changes weights of later reuse only, never W)."""
    return r.replace(M=jnp.minimum(r.M, m_max))


def cap_history(prev: PathReservoir, m_cur, m_cap) -> PathReservoir:
    """Temporal history cap of §4.4: M_prev <- min(M_prev, m_cap M_c)."""
    return clamp_m(prev, m_cap * m_cur)


# --------------------------------------------------------------------------------------------------------------------
# MIS heuristic h_β (§0)
# --------------------------------------------------------------------------------------------------------------------

def h_beta(p, q, beta=2.0):
    """p^β / (p^β + q^β); β = 1 and 2 use the literal p/(p+q), p²/(p²+q²) (selected, not pow); 0 when p = 0."""
    beta = jnp.asarray(beta, _F32)
    h1 = safe_div(p, p + q)
    h2 = safe_div(p * p, p * p + q * q)
    gen = jnp.where(p > 0, 1.0 / (1.0 + (safe_div(q, p)) ** beta), 0.0)
    return jnp.where(beta == 1.0, h1, jnp.where(beta == 2.0, h2, gen))


# --------------------------------------------------------------------------------------------------------------------
# Reconnection shift (§4.3)
# --------------------------------------------------------------------------------------------------------------------

@pytree_dataclass
class Shift:
    """The result of a reconnection shift at N lanes (every field 0 where ``valid`` is false)."""

    valid: jax.Array  # (N,) bool: J finite and > 0, F' finite (visibility still to be traced by the caller)
    J: jax.Array  # (N,) |J| = J_prev * J_geom * J_rc
    J_prev: jax.Array  # (N,) p_b(ω'_{k-1} | y_{k-1}) / p_prev
    J_geom: jax.Array  # (N,) (|cos θ'_k| / |y_{k-1} - x_k|^2) / g_rc   (1 for an env rc edge)
    J_rc: jax.Array  # (N,) p_b(ω_k | x_k, toward y_{k-1}) / p_rc     (1 for NEE at x_k or an env rc edge)
    F: jax.Array  # (N, 3) F' from y_{k-1} on (times the offset's prefix throughput = the offset's F)
    mis: jax.Array  # (N,) the recomputed last-edge MIS weight (1 where the last edge does not start at x_k)
    p_prev: jax.Array  # (N,) the offset's p_prev' = p_b(ω'_{k-1} | y_{k-1})
    p_rc: jax.Array  # (N,) the offset's p_rc' = p_b(ω_k | x_k, toward y_{k-1})
    g_rc: jax.Array  # (N,) the offset's g_rc' = |cos θ'_k| / |y_{k-1} - x_k|^2
    wi: jax.Array  # (N, 3) ω'_{k-1}: unit direction y_{k-1} -> x_k
    dist: jax.Array  # (N,) |x_k - y_{k-1}| (inf for an env rc edge)
    ray_o: jax.Array  # (N, 3) visibility ray origin (y_{k-1} offset along its normal)
    ray_d: jax.Array  # (N, 3) its direction (aimed from ray_o at x_k: geometry.shadow_ray; wi for an env rc edge)
    ray_tmax: jax.Array  # (N,) its extent (stops short of x_k's surface; inf for an env rc edge; 0 where invalid)


def rc_vertex(scene, rc_tri, rc_bary):
    """x_k re-derived from the static scene: (position, geometric normal (unflipped), material)."""
    tri = jnp.clip(rc_tri, 0, scene.features.n_tris - 1)
    v = scene.tri_verts[tri]
    b1, b2 = rc_bary[:, 0:1], rc_bary[:, 1:2]
    x = (1.0 - b1 - b2) * v[:, 0] + b1 * v[:, 1] + b2 * v[:, 2]
    return x, scene.tri_normal[tri], scene.tri_mat[tri]


def reconnect(scene, y_x, y_n, y_mat, y_wo, x_k, ng_k, mat_k, rc_wi, rc_L, p_prev, p_rc, g_rc, *, rc_nee,
              last_at_rc, mis_able, p_l, mis_beta=2.0, rc_env=None) -> Shift:
    """Reconnect the offset vertex y = y_{k-1} (position ``y_x``, normal ``y_n`` facing its predecessor, material
    ``y_mat``, unit ``y_wo`` towards its predecessor: the camera for y_1) to the base's rc vertex x_k (position
    ``x_k``, geometric normal ``ng_k`` of either orientation, material ``mat_k``), keeping ω_k = ``rc_wi`` and the
    suffix ``rc_L`` (§4.3):

        |J| = [p_b(ω' | y)/p_prev] · [(|cos θ'_k|/|y - x_k|²)/g_rc] · [p_b(ω_k | x_k, toward y)/p_rc]  (3rd: BSDF ω_k)
        F'  = w(y -> x_k) · f(x_k; toward y, ω_k) · |cos θ_k^out| · rc_L · mis  [/ p_b(ω_k | x_k, toward y)]

    with w(y -> x_k) = f(y; y_wo, ω') |cos θ_y| / p_b(ω' | y) (pt's BSDF weight).  ``rc_nee``: ω_k was NEE (light
    PSS kept: factor 1, no division).  ``last_at_rc``: the last edge starts at x_k, so its MIS weight is
    recomputed (``mis_able`` false: point light / sun, weight 1).  ``rc_env`` (optional (N,) bool): the rc edge
    escapes; ``rc_wi`` is then the escaping direction and ``rc_L`` the environment radiance.
    All lanes are computed; ``valid`` says which succeeded (visibility excepted).
    """
    n = y_x.shape[0]
    env = jnp.zeros((n,), bool) if rc_env is None else jnp.asarray(rc_env, bool)
    rc_nee = jnp.asarray(rc_nee, bool)
    last_at_rc = jnp.asarray(last_at_rc, bool)
    mis_able = jnp.asarray(mis_able, bool)

    v = x_k - y_x
    d2 = dot(v, v)
    dist_s = jnp.sqrt(d2)
    wi_s = v * safe_div(1.0, dist_s)[:, None]
    wi = jnp.where(env[:, None], rc_wi, wi_s)
    dist = jnp.where(env, jnp.inf, dist_s)

    # y's side: ω' = wi
    cos_y = dot(y_n, wi)
    p_y = bsdf_pdf(scene, y_mat, y_n, y_wo, wi)
    f_y = bsdf_eval(scene, y_mat, y_n, y_wo, wi)
    w_y = f_y * safe_div(cos_y, p_y)[:, None]

    # x_k's side (surface rc vertex): normal flipped to face y, BSDF with wo = toward y, wi = ω_k
    wo_k = -wi_s
    n_k = jnp.where((dot(ng_k, wo_k) >= 0)[:, None], ng_k, -ng_k)
    cos_in = dot(n_k, wo_k)  # |cos θ'_k|
    g_new = safe_div(cos_in, d2)
    cos_out = dot(n_k, rc_wi)
    p_k = bsdf_pdf(scene, mat_k, n_k, wo_k, rc_wi)
    f_k = bsdf_eval(scene, mat_k, n_k, wo_k, rc_wi)

    J_prev = safe_div(p_y, p_prev)
    J_geom = jnp.where(env, 1.0, safe_div(g_new, g_rc))
    J_rc = jnp.where(env | rc_nee, 1.0, safe_div(p_k, p_rc))
    J = J_prev * J_geom * J_rc

    mis_surf = jnp.where(last_at_rc & mis_able, jnp.where(rc_nee, h_beta(p_l, p_k, mis_beta),
                                                          h_beta(p_k, p_l, mis_beta)), 1.0)
    mis_env = jnp.where(mis_able, h_beta(p_y, p_l, mis_beta), 1.0)
    mis = jnp.where(env, mis_env, mis_surf)
    surf_F = f_k * (cos_out * jnp.where(rc_nee, 1.0, safe_div(1.0, p_k)))[:, None] * rc_L
    F = w_y * mis[:, None] * jnp.where(env[:, None], rc_L, surf_F)

    surf_ok = (d2 > 0) & (cos_in > 0) & (cos_out > 0) & (g_rc > 0) & (rc_nee | ((p_rc > 0) & (p_k > 0)))
    valid = ((p_prev > 0) & (p_y > 0) & (cos_y > 0) & (env | surf_ok) & jnp.isfinite(J) & (J > 0)
             & jnp.all(jnp.isfinite(F), axis=-1))
    z = lambda a: jnp.where(valid.reshape(valid.shape + (1,) * (a.ndim - 1)), a, jnp.zeros_like(a))  # noqa: E731
    ray_o, ray_d, tmax = shadow_ray(scene, y_x, y_n, wi, dist)
    tmax = jnp.where(valid, tmax, 0.0)
    return Shift(valid=valid, J=z(J), J_prev=z(J_prev), J_geom=z(J_geom), J_rc=z(J_rc), F=z(F), mis=z(mis),
                 p_prev=z(p_y), p_rc=z(jnp.where(env, 0.0, p_k)), g_rc=z(jnp.where(env, 1.0, g_new)), wi=z(wi),
                 dist=jnp.where(valid, dist, 0.0), ray_o=z(ray_o), ray_d=z(ray_d), ray_tmax=tmax)


def reconnect_reservoir(scene, y_x, y_n, y_mat, y_wo, r: PathReservoir, mis_beta=2.0) -> Shift:
    """``reconnect`` with the base path's data read from reservoir ``r`` (x_k from rc_tri / rc_bary via the scene;
    rc_nee, last_at_rc, mis_able, rc_env from len / k_rc / flags).  Lanes with an empty reservoir or k_rc = K_NONE
    are invalid."""
    x_k, ng, mat_k = rc_vertex(scene, r.rc_tri, r.rc_bary)
    k = r.k_rc.astype(jnp.int32)
    ln = r.len.astype(jnp.int32)
    last_at_rc = ln == k + 1
    light = flag_light(r.flags)
    env = flag_rc_env(r.flags)
    s = reconnect(scene, y_x, y_n, y_mat, y_wo, x_k, ng, mat_k, r.rc_wi, r.rc_L, r.p_prev, r.p_rc, r.g_rc,
                  rc_nee=flag_nee(r.flags) & last_at_rc, last_at_rc=last_at_rc,
                  mis_able=(light == LIGHT_TRI) | (light == LIGHT_ENV), p_l=r.p_l, mis_beta=mis_beta, rc_env=env)
    ok = s.valid & r.valid & (k >= 2) & (env | (r.rc_tri >= 0))
    return jax.tree.map(lambda a: jnp.where(ok.reshape(ok.shape + (1,) * (a.ndim - 1)), a, jnp.zeros_like(a)),
                        s).replace(valid=ok)


def apply_shift(r: PathReservoir, s: Shift, beta_prefix=None) -> PathReservoir:
    """The offset path's reservoir sample: F' (times the replayed prefix throughput ``beta_prefix``, (N, 3) or
    None = 1), p̂ = lum(F'), and the offset's p_prev / p_rc / g_rc (what its inverse shift reads); rc vertex,
    ω_k, rc_L, p_l, len, k_rc, flags and the replay seeds are the base's.  Failed lanes become empty."""
    F = s.F if beta_prefix is None else s.F * beta_prefix
    ok = s.valid
    return r.replace(F=F, p_hat=jnp.where(ok, luminance(F), 0.0), p_prev=s.p_prev, p_rc=s.p_rc, g_rc=s.g_rc,
                     len=jnp.where(ok, r.len, 0).astype(jnp.uint8))


# --------------------------------------------------------------------------------------------------------------------
# Hybrid shift: the reconnection-vertex rule (§4.3)
# --------------------------------------------------------------------------------------------------------------------

def rough(scene, mat, rc_spec_max, rc_roughness):
    """rough(x) <=> mat_specular <= rc_spec_max or mat_roughness >= rc_roughness."""
    return (scene.mat_specular[mat] <= rc_spec_max) | (scene.mat_roughness[mat] >= rc_roughness)


def rc_distance_abs(scene, rc_distance):
    """d_rc = rc_distance * scene.scale (scene units)."""
    return rc_distance * scene.scale


def _rule(scene, pos, mat, rc_spec_max, rc_roughness, d_rc):
    """(N, V) bool: the rule at index j (rough(x_{j-1}) & rough(x_j) & t_j >= d_rc) for j >= 1; column 0 False."""
    r = rough(scene, mat, rc_spec_max, rc_roughness)
    t = jnp.sqrt(jnp.sum((pos[:, 1:] - pos[:, :-1]) ** 2, axis=-1))
    ok = r[:, :-1] & r[:, 1:] & (t >= d_rc)
    return jnp.concatenate([jnp.zeros_like(ok[:, :1]), ok], axis=1)


def select_rc_vertex(scene, pos, mat, length, rc_spec_max, rc_roughness, d_rc):
    """The hybrid's k per path: the first j with 2 <= j <= len - 1 (a scattering vertex), rough(x_{j-1}),
    rough(x_j) and t_j = |x_j - x_{j-1}| >= d_rc; ``K_NONE`` (0) if none (=> pure replay).

    ``pos`` (N, V, 3), ``mat`` (N, V) int: vertex arrays indexed by the vertex number j (column 0 = x_0, unused);
    ``length`` (N,): the path's ``len``.  Returns int32 (N,)."""
    V = pos.shape[1]
    j = jnp.arange(V, dtype=jnp.int32)[None, :]
    cond = _rule(scene, pos, mat, rc_spec_max, rc_roughness, d_rc) & (j >= 2) & (j <= length[:, None] - 1)
    first = jnp.argmax(cond, axis=1).astype(jnp.int32)
    return jnp.where(jnp.any(cond, axis=1), first, K_NONE)


def hybrid_invertible(scene, y_pos, y_mat, y_length, k, x_k, rc_spec_max, rc_roughness, d_rc):
    """The check on the offset ȳ (replayed vertices y_1 ... in ``y_pos``/``y_mat`` (N, V, ...) indexed by j like
    ``select_rc_vertex``; ``y_length`` its len) that the inverse shift finds the same k, so the hybrid is a
    bijection (§4.3, §4.5 (5)):

    * k >= 2: no replayed index i in [2, k-1] satisfies the rule on the offset (pair (y_{i-1}, y_i)), y_{k-1} is
      rough, and |y_{k-1} - x_k| >= d_rc (rough(x_k) holds on the base already);
    * k = K_NONE (pure replay): the offset has no qualifying vertex either, i.e. ``select_rc_vertex`` on ȳ is
      K_NONE (otherwise the inverse shift from ȳ would reconnect).

    Returns (N,) bool."""
    V = y_pos.shape[1]
    j = jnp.arange(V, dtype=jnp.int32)[None, :]
    rule = _rule(scene, y_pos, y_mat, rc_spec_max, rc_roughness, d_rc)
    early = jnp.any(rule & (j >= 2) & (j <= k[:, None] - 1), axis=1)
    km1 = jnp.clip(k - 1, 0, V - 1)
    y_km1 = jnp.take_along_axis(y_pos, km1[:, None, None], axis=1)[:, 0]
    m_km1 = jnp.take_along_axis(y_mat, km1[:, None], axis=1)[:, 0]
    last = rough(scene, m_km1, rc_spec_max, rc_roughness) & (jnp.sqrt(dot(y_km1 - x_k, y_km1 - x_k)) >= d_rc)
    rc_ok = ~early & last & (k <= y_length - 1)
    none_ok = select_rc_vertex(scene, y_pos, y_mat, y_length, rc_spec_max, rc_roughness, d_rc) == K_NONE
    return jnp.where(k == K_NONE, none_ok, rc_ok)


# --------------------------------------------------------------------------------------------------------------------
# MIS weights (§4.4)
# --------------------------------------------------------------------------------------------------------------------

def _clean(a):
    a = jnp.asarray(a, _F32)
    return jnp.where(jnp.isfinite(a) & (a > 0), a, 0.0)


def _unit(a, axis=-1):
    """a / max(a) along ``axis`` (0 where the max is 0): scale-free products without overflow."""
    m = jnp.max(a, axis=axis, keepdims=True)
    return safe_div(a, m)


def talbot_mis(M, p_from):
    """Generalised balance heuristic over the techniques on the last axis (e.g. {current, previous}):
    m_i(y) = M_i p̂_{←i}(y) / Σ_k M_k p̂_{←k}(y).  ``M``, ``p_from`` (..., n); p̂_{←i}(y) = 0 where technique
    i's inverse shift fails.  Weights are 0 where every term is 0.  Scaled by the maxima of M and p̂ first (the weights
    are invariant to that), so M up to 1e6 x and any finite p̂ never overflow."""
    t = _unit(_clean(M)) * _unit(_clean(p_from))
    return safe_div(t, jnp.sum(t, axis=-1, keepdims=True))


def pairwise_mis(M_c, p_c, M_n, p_n, active=None):
    """Pairwise MIS over the canonical sample c and K spatial neighbours (§4.4), for a path y in c's domain:

        m_i(y) = 1/(K+1) · M_i p̂_{←i}(y) / (M_i p̂_{←i}(y) + (M_c/K) p̂_c(y))
        m_c(y) = 1/(K+1) · [1 + Σ_i (M_c/K) p̂_c(y) / ((M_c/K) p̂_c(y) + M_i p̂_{←i}(y))]

    ``M_c``, ``p_c`` (...,); ``M_n``, ``p_n`` (..., K_max); ``active`` (..., K_max) bool marks the neighbours of
    this round (default all), K = their count per lane (a failed shift stays active with p̂_{←i} = 0).  Returns
    (m_c (...,), m_n (..., K_max)); inactive neighbours get 0.  Each pair is scaled by its own maxima."""
    M_n, p_n = _clean(M_n), _clean(p_n)
    M_c, p_c = _clean(M_c)[..., None], _clean(p_c)[..., None]
    act = jnp.ones(M_n.shape, bool) if active is None else jnp.asarray(active, bool)
    K = jnp.sum(act, axis=-1, keepdims=True).astype(_F32)
    Mc_K = safe_div(M_c, K)
    sM = jnp.maximum(M_n, Mc_K)
    sp = jnp.maximum(p_n, p_c)
    a = safe_div(M_n, sM) * safe_div(p_n, sp)
    b = safe_div(Mc_K, sM) * safe_div(p_c, sp)
    inv = 1.0 / (K + 1.0)
    m_n = jnp.where(act, inv * safe_div(a, a + b), 0.0)
    m_c = inv[..., 0] * (1.0 + jnp.sum(jnp.where(act, safe_div(b, a + b), 0.0), axis=-1))
    return m_c, m_n


def constant_mis(M):
    """The labelled biased switch: m_i = M_i / Σ_k M_k, independent of y.  Biased because a technique whose shift
    cannot produce y still claims its share (``effective_sum`` < 1 there)."""
    M = _clean(M)
    return safe_div(M, jnp.sum(M, axis=-1, keepdims=True))


def effective_sum(m, p_from):
    """Σ_i m_i(y) over the techniques that can produce y (p̂_{←i}(y) > 0): must be 1 for every y in the canonical
    support for unbiasedness (§4.5 (2))."""
    return jnp.sum(jnp.where(_clean(p_from) > 0, m, 0.0), axis=-1)


def resampling_weight(m, p_hat_c, W, J):
    """w_i = m_i · p̂_c(T_i X_i) · W_i · |J_i| (0 where not finite)."""
    w = m * p_hat_c * W * J
    return jnp.where(jnp.isfinite(w) & (w > 0), w, 0.0)


__all__ = ["FLAG_NEE", "FLAG_RC_ENV", "K_NONE", "LIGHT_ENV", "LIGHT_POINT", "LIGHT_SUN", "LIGHT_TRI", "PathReservoir",
           "SAMPLE_FIELDS", "Shift", "apply_shift", "cap_history", "clamp_m", "constant_mis", "effective_sum", "empty",
           "finalize", "flag_light", "flag_nee", "flag_rc_env", "h_beta", "hybrid_invertible", "make_flags",
           "pairwise_mis", "rc_distance_abs", "rc_vertex", "reconnect", "reconnect_reservoir", "resampling_weight",
           "rough", "select_rc_vertex", "stream", "talbot_mis"]
