"""Path footprints and per-vertex hash-grid levels (pathtracing.md §2).

The grid is ``hashgrid``'s (base = scale 2^-18, 24 levels).  Vertex x_j gets a cell size s_j and the level

    L_j = clip(Round(log2(s_j / base) + bias_j), 0, 23),   bias_j = ``pt.level_bias`` [j >= 2],

Round = ``round`` (restir_3d's ``hashgrid.level_of``) or, with ``pt.level_dither``, floor(l) + [u < frac(l)]
(Binder et al.'s stochastic level choice: the expected level is continuous in the footprint).  Every rule
shares s_1 = footprint_px w_1, w_1 = pixel_size(t_1) = 2 t_1 tan(fov_y / 2) / H, so at x_1 each rule gives
restir_3d's level exactly (``start`` calls the same expression).  For j >= 2 (``LEVEL_RULES``):

| rule | s_j | lane state |
|---|---|---|
| ``camera`` | footprint_px pixel_size(abs(x_j - eye)) (SHaRC, Capsaicin GI-1) | -- |
| ``primary`` | s_1 (the pixel's own cell size: a control) | -- |
| ``cone`` | max(s_{j-1}, c_cone w_j); w_j = w_{j-1} + gamma_{j-1} t_j, gamma_0 = 2 tan(fov_y / 2) / H, gamma_j = gamma_{j-1} + gamma_lobe(x_j) | w, gamma |
| ``pdf`` | max(s_{j-1}, c_pdf a_j); a_j = sum_{i=2}^{j} t_i / sqrt(p_b(omega_{i-1} given x_{i-1}) abs(cos theta_i)) | a |
| ``fixed`` | base 2^L_fixed (ReGIR-like single level) | -- |

gamma_lobe = sqrt(2) alpha / sqrt(1 - alpha^2) (alpha clipped at 0.99: a GGX lobe's full spread, as SHaRC and
Falcor's ray footprint estimate it) when the GGX lobe was sampled, ``pt.cone_lambert`` when the Lambert lobe
was.  ``cone`` and ``pdf`` are monotone along a path (L_j >= L_{j-1} before dithering); ``camera`` is not.

Lookup jitter (``jittered``): x~ = x_j + ``pt.jitter`` s_j (u_1 t + u_2 b), u in [-1/2, 1/2)^2, (t, b) a frame
of n_j.  The cell a point looks up never depends on a sample's value, so neither rule, dither nor jitter
can bias a pool read (they change only which earlier writers it sees).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..sampling import dot
from ..types import pytree_dataclass
from . import hashgrid

LEVEL_RULES = ("camera", "primary", "cone", "pdf", "fixed")
GGX_ALPHA_MAX = 0.99  # gamma_lobe's alpha clip (the spread of alpha -> 1 is unbounded)


base_size = hashgrid.base_size  # the finest cell size (restir_3d's)


@pytree_dataclass
class Footprint:
    """Per-lane footprint state along a path, at the current vertex x_j."""

    s: jax.Array  # (N,) cell size s_j
    s1: jax.Array  # (N,) s_1 (rule primary)
    w: jax.Array  # (N,) cone width w_j (rule cone)
    gamma: jax.Array  # (N,) cone spread gamma_{j-1}: before x_j's lobe (rule cone)
    a: jax.Array  # (N,) path spread a_j (rule pdf)


def start(cam, depth, height: int, footprint_px) -> Footprint:
    """The footprint at x_1 (``depth`` = t_1): s_1 = footprint_px pixel_size(t_1), restir_3d's."""
    w1 = hashgrid.pixel_size(cam, depth, height)
    s1 = footprint_px * w1
    g0 = jnp.full_like(w1, 2.0 * cam.tan_half_fov / height)
    return Footprint(s=s1, s1=s1, w=w1, gamma=g0, a=jnp.zeros_like(w1))


def lobe_spread(scene, mat, u_lobe, cone_lambert) -> jax.Array:
    """gamma_lobe of the lobe ``bsdf_sample`` picked with lobe number ``u_lobe`` (its u[:, 2])."""
    lam = jnp.broadcast_to(jnp.asarray(cone_lambert, jnp.float32), u_lobe.shape)
    if not scene.features.has_glossy:
        return lam
    alpha = jnp.minimum(scene.mat_roughness[mat], GGX_ALPHA_MAX)
    ggx = jnp.sqrt(2.0) * alpha / jnp.sqrt(1.0 - alpha * alpha)
    return jnp.where(u_lobe < scene.mat_specular[mat], ggx, lam)


def advance(rule: str, fp: Footprint, p, *, t, x_next, n_next, wi, pdf_b, spread, eye, cam, height: int,
            footprint_px, base) -> Footprint:
    """The footprint at x_{j+1} from x_j's: the BSDF ray from x_j along ``wi`` (solid-angle pdf ``pdf_b``, the
    sampled lobe's spread ``spread``) travelled ``t`` to ``x_next`` (normal ``n_next``).  ``p``: the traced
    ``PTParams`` (c_cone, c_pdf, level_fixed)."""
    if rule == "camera":
        s = footprint_px * hashgrid.pixel_size(cam, jnp.linalg.norm(x_next - eye, axis=-1), height)
        return fp.replace(s=s)
    if rule == "primary":
        return fp.replace(s=fp.s1)
    if rule == "fixed":
        return fp.replace(s=jnp.broadcast_to(base * jnp.exp2(jnp.asarray(p.level_fixed, jnp.float32)), fp.s.shape))
    if rule == "cone":
        gamma = fp.gamma + spread
        w = fp.w + gamma * t
        return fp.replace(s=jnp.maximum(fp.s, p.c_cone * w), w=w, gamma=gamma)
    if rule == "pdf":
        cos_n = jnp.abs(dot(n_next, wi))
        step = t / jnp.sqrt(jnp.maximum(pdf_b * cos_n, 1e-30))
        a = fp.a + jnp.where(jnp.isfinite(step), step, 0.0)
        return fp.replace(s=jnp.maximum(fp.s, p.c_pdf * a), a=a)
    raise ValueError(f"pt.level_rule={rule!r} is not one of {list(LEVEL_RULES)}")


def level(s, base, bias, dither: bool = False, u=None) -> jax.Array:
    """L = clip(Round(log2(s / base) + bias), 0, 23); ``dither``: floor(l) + [u < frac(l)] with ``u`` (N,)."""
    ratio = jnp.maximum(s / base, 1e-30)
    ell = jnp.log2(ratio) + bias
    if dither:
        lo = jnp.floor(ell)
        ell = lo + (u < ell - lo).astype(ell.dtype)
    else:
        ell = jnp.round(ell)
    return jnp.clip(ell, 0, hashgrid.N_LEVELS - 1).astype(jnp.int32)


def jittered(x, n, s, jitter, u2) -> jax.Array:
    """x + jitter s (u_1 t + u_2 b) in the tangent plane of ``n``, u = ``u2`` - 1/2 in [-1/2, 1/2)^2."""
    a = jnp.where(jnp.abs(n[:, :1]) > 0.9, jnp.array([0.0, 1.0, 0.0]), jnp.array([1.0, 0.0, 0.0]))
    t = jnp.cross(n, a)
    t = t / jnp.maximum(jnp.linalg.norm(t, axis=-1, keepdims=True), 1e-30)
    b = jnp.cross(n, t)
    off = (u2[:, :1] - 0.5) * t + (u2[:, 1:2] - 0.5) * b
    return x + (jitter * s)[:, None] * off


__all__ = ["Footprint", "GGX_ALPHA_MAX", "LEVEL_RULES", "advance", "base_size", "jittered", "level", "lobe_spread",
           "start"]
