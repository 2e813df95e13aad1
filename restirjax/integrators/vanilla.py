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

from .. import rayquery, rng
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..lights.lights import emitted, env_pdf, env_radiance, sample_li, triangle_light_pdf
from ..lights.samplers import light_pmf, sample_light
from ..pipeline import Counters
from ..sampling import dot, luminance, power_heuristic, safe_div
from ..viscache import stage as vc_stage
from .gbuffer import GBuffer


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


def shade_vanilla(scene, accel, g: GBuffer, sampler: str, seed, frame, qr=None, vertex: int = 0):
    """Direct lighting at the G-buffer surfaces. Returns (radiance (N, 3), ``Counters`` of its rays and
    visibility queries, the shadow query's ``rayquery.VisAnswer`` or None).

    ``qr``: the frame's visibility cache (``viscache.query.Querier``; None: none).  It may answer the
    light sample's shadow ray (stage ``nee`` at path vertex ``vertex``): the light term is then
    unshadowed * MIS * V̂; the BSDF-sampled term is untouched."""
    f = scene.features
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    counters = Counters.zeros().set(vis_queries=jnp.sum(g.hit))
    if f.n_lights == 0:
        return g.Le, counters, None

    # ---- Light sample: pick a light, a point on it, trace one shadow ray ----
    u_l = rng.uniform(rng.NEE_SAMPLE, seed, frame, (n_px, 3))
    idx, pmf = sample_light(sampler, scene, g.x, g.n, u_l[:, 0])
    ls = sample_li(scene, idx, g.x, u_l[:, 1:])
    cos_x = dot(g.n, ls.wi)
    fs = bsdf_eval(scene, g.mat, g.n, g.wo, ls.wi)
    p_light = pmf * ls.pdf
    unshadowed = ls.L * fs * safe_div(jnp.maximum(cos_x, 0.0), p_light)[:, None]
    live = g.hit & ls.valid & (cos_x > 0) & (p_light > 0) & (luminance(unshadowed) > 0)
    ans = rayquery.shadow_cached(qr, "nee", vertex, accel, scene, g.x, g.n, idx, ls.wi, ls.dist, live)
    counters = counters + ans.counters
    mis_l = jnp.ones(n_px)
    if f.n_emissive > 0 or f.has_env:
        mis_able = (~ls.delta) & ((idx < f.n_emissive) | (f.has_env & (idx == f.env_index)))
        p_b = bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)
        mis_l = jnp.where(mis_able, power_heuristic(p_light, p_b), 1.0)
    L_light = rayquery.shadowed(ans, unshadowed * mis_l[:, None], live)

    # ---- BSDF sample: only emitters that a ray can hit (area lights, sky) ----
    L_bsdf = zero3
    if f.n_emissive > 0 or f.has_env:
        u_b = rng.uniform(rng.BSDF_SAMPLE, seed, frame, (n_px, 3))
        wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u_b)
        cos_b = dot(g.n, wi)
        ok = g.hit & (p_b > 0) & (cos_b > 0)
        fb = bsdf_eval(scene, g.mat, g.n, g.wo, wi)
        weight = fb * safe_div(cos_b, p_b)[:, None]
        h, n_bsdf = rayquery.closest(accel, scene, g.x, g.n, wi, ok)
        counters = counters.set(bsdf_rays=n_bsdf)
        hit_tri = jnp.where(ok, h.tri, -1)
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
    return L, counters, ans


def nee_pass(cfg, fin, v):
    """Stage: vanilla NEE + BSDF sampling at the G-buffer (the radiance and its ray counts)."""
    L, c, ans = shade_vanilla(fin.scene, fin.accel, v.g, cfg.sampler, fin.params.seed, fin.frame,
                              vc_stage.querier(cfg, fin, v))
    v = vc_stage.take(cfg, v, ans, aov=True)
    return v.replace(L=L, counters=v.counters + c)


__all__ = ["masked_eval", "nee_pass", "shade_vanilla"]
