"""``vanilla``: next-event estimation at the primary hit, one light sample + one BSDF sample per spp.

Estimates direct illumination L = Le(camera hit) + integral of Le(wi) f(wo, wi) cos(theta_i) V dwi
at the primary hit.  The light sample and the BSDF sample are combined with Veach's power heuristic
for area lights and the environment (the techniques that BSDF rays can hit).  Point lights are delta
lights (light sample only); the sun is estimated by the light sample only (BSDF rays do not see it),
so its weight is 1.

Counters: a shadow ray is traced only where the unshadowed contribution is non-zero (early-out); the
visibility queries "without early-out" are one per shaded pixel.  BSDF rays are traced for every
shaded pixel of a scene that has area lights or an environment (nothing else can be hit).
"""
from __future__ import annotations


import jax
import jax.numpy as jnp

from .. import rng
from ..accel import closest_hit, occluded
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..lights.lights import emitted, env_pdf, env_radiance, sample_li, triangle_light_pdf
from ..lights.samplers import light_pmf, sample_light
from ..sampling import dot, luminance, power_heuristic, safe_div
from .gbuffer import GBuffer


def offset_origin(scene, x, n, w):
    """Ray origin pushed off the surface along the side of n that w leaves from."""
    s = jnp.where(dot(n, w) >= 0, 1.0, -1.0)[:, None]
    return x + s * n * scene.eps


def shadow_t_max(scene, dist):
    """End of a shadow ray from an offset origin to a light point at ``dist`` (inf stays inf).

    The origin sits ``eps`` off the surface, so the light is ``dist - eps*cos`` away; stopping at
    ``(dist - eps)(1 - 1e-4)`` never reaches the light's own surface.
    """
    return jnp.where(jnp.isfinite(dist), jnp.maximum(dist - scene.eps, 0.0) * (1.0 - 1e-4), jnp.inf)


def masked_eval(fn, mask, cap: int, *args):
    """``fn(*args)`` (per-lane, first axis N) where ``mask``; 0 elsewhere.  When at most ``cap`` lanes are
    set, only those lanes are gathered and evaluated (the usual case for rare events such as a BSDF ray
    hitting an emitter); otherwise every lane is.  Exact either way."""
    n = mask.shape[0]
    if cap >= n:
        return jnp.where(mask, fn(*args), 0.0)

    def compact(_):
        idx = jnp.nonzero(mask, size=cap, fill_value=0)[0]
        vals = fn(*(a[idx] for a in args))
        return jnp.zeros((n,), vals.dtype).at[idx].set(jnp.where(mask[idx], vals, 0.0))

    def full(_):
        return jnp.where(mask, fn(*args), 0.0)

    return jax.lax.cond(jnp.sum(mask) <= cap, compact, full, None)


def shade_vanilla(scene, accel, g: GBuffer, sampler: str, seed, frame):
    """Direct lighting at the G-buffer surfaces. Returns (radiance (N, 3), counters dict)."""
    f = scene.features
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    counters = {"shaded": jnp.sum(g.hit), "shadow_rays": jnp.int32(0), "vis_queries": jnp.sum(g.hit),
                "bsdf_rays": jnp.int32(0)}
    if f.n_lights == 0:
        return g.Le, counters

    # ---- Light sample: pick a light, a point on it, trace one shadow ray ----
    u_l = rng.uniforms(seed, frame, rng.NEE, (n_px, 3))
    idx, pmf = sample_light(sampler, scene, g.x, g.n, u_l[:, 0])
    ls = sample_li(scene, idx, g.x, u_l[:, 1:])
    cos_x = dot(g.n, ls.wi)
    fs = bsdf_eval(scene, g.mat, g.n, g.wo, ls.wi)
    p_light = pmf * ls.pdf
    unshadowed = ls.L * fs * safe_div(jnp.maximum(cos_x, 0.0), p_light)[:, None]
    live = g.hit & ls.valid & (cos_x > 0) & (p_light > 0) & (luminance(unshadowed) > 0)
    o = offset_origin(scene, g.x, g.n, ls.wi)
    t_max = jnp.where(live, shadow_t_max(scene, ls.dist), 0.0)
    blocked = occluded(accel, o, ls.wi, jnp.zeros(n_px), t_max)
    mis_l = jnp.ones(n_px)
    if f.n_emissive > 0 or f.has_env:
        mis_able = (~ls.delta) & ((idx < f.n_emissive) | (f.has_env & (idx == f.env_index)))
        p_b = bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)
        mis_l = jnp.where(mis_able, power_heuristic(p_light, p_b), 1.0)
    L_light = jnp.where((live & ~blocked)[:, None], unshadowed * mis_l[:, None], zero3)
    counters["shadow_rays"] = jnp.sum(live)

    # ---- BSDF sample: only emitters that a ray can hit (area lights, sky) ----
    L_bsdf = zero3
    if f.n_emissive > 0 or f.has_env:
        u_b = rng.uniforms(seed, frame, rng.BSDF, (n_px, 3))
        wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u_b)
        cos_b = dot(g.n, wi)
        ok = g.hit & (p_b > 0) & (cos_b > 0)
        fb = bsdf_eval(scene, g.mat, g.n, g.wo, wi)
        weight = fb * safe_div(cos_b, p_b)[:, None]
        ob = offset_origin(scene, g.x, g.n, wi)
        h = closest_hit(accel, ob, wi, jnp.zeros(n_px), jnp.where(ok, jnp.inf, 0.0))
        hit_tri = jnp.where(ok, h.tri, -1)
        counters["bsdf_rays"] = jnp.sum(ok)
        contrib = zero3
        if f.n_emissive > 0:
            tri = jnp.clip(hit_tri, 0, f.n_tris - 1)
            cos_l = -dot(scene.tri_normal[tri], wi)
            Le = emitted(scene, hit_tri, cos_l)
            li = scene.tri_light[tri]
            hit_l = (hit_tri >= 0) & (li >= 0)
            # The light pmf is needed only where the BSDF ray hit an emitter (for the shading-point
            # conditional light BVH that is a full tree replay, so only those lanes are evaluated).
            pmf_l = (masked_eval(lambda x, nn, i: light_pmf(sampler, scene, x, nn, i), hit_l, max(n_px // 8, 1),
                                 g.x, g.n, li) if sampler == "light_bvh"
                     else light_pmf(sampler, scene, g.x, g.n, li))
            p_l = pmf_l * triangle_light_pdf(scene, li, h.t, cos_l)
            w = power_heuristic(p_b, p_l)
            contrib = contrib + jnp.where(hit_l[:, None], Le * w[:, None], 0.0)
        if f.has_env:
            miss = ok & (h.tri < 0)
            p_l = light_pmf(sampler, scene, g.x, g.n, jnp.full(n_px, f.env_index)) * env_pdf(scene, wi)
            w = power_heuristic(p_b, p_l)
            contrib = contrib + jnp.where(miss[:, None], env_radiance(scene, wi) * w[:, None], 0.0)
        L_bsdf = jnp.where(ok[:, None], contrib * weight, zero3)

    L = g.Le + jnp.where(g.hit[:, None], L_light + L_bsdf, zero3)
    return L, counters


__all__ = ["shade_vanilla", "offset_origin"]
