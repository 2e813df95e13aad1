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

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..bsdf import bsdf_eval, bsdf_pdf, bsdf_sample
from ..lights.lights import emitted, env_pdf, env_radiance, sample_li, triangle_light_pdf
from ..lights.samplers import light_pmf, sample_light
from ..pipeline import Counters
from ..sampling import dot, luminance, power_heuristic, safe_div
from ..viscache import stage as vc_stage
from .gbuffer import GBuffer, materialise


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


class VertexTerms(NamedTuple):
    """What ``shade_vertex`` returns: the vertex's two DI terms, its rays and the BSDF ray it traced."""

    L_light: jax.Array  # (N, 3) light-sample term (shadowed, MIS-weighted); 0 on dead lanes
    L_bsdf: jax.Array  # (N, 3) emission the BSDF ray found x MIS x f cos / p_b; 0 where no ray was traced
    counters: Counters  # vis_queries, shadow_rays, bsdf_rays of this vertex
    ans: Any  # the shadow query's ``rayquery.VisAnswer``
    wi: Any = None  # (N, 3) the BSDF direction (None: no BSDF sample was drawn)
    weight: Any = None  # (N, 3) f cos / p_b of wi
    traced: Any = None  # (N,) bool: the BSDF ray was traced
    hit: Any = None  # accel Hit of the BSDF ray (misses where not traced)
    gate: Any = None  # what ``gate`` returned besides its mask
    g: Any = None  # the surfaces as shaded (``g`` through the routine's fusion barrier: use these downstream)


def shade_vertex(scene, accel, g: GBuffer, sampler: str, u_l, u_b, qr=None, vertex: int = 0, gate=None) -> VertexTerms:
    """The one vertex routine (DI at a surface: a light sample with NEE, a BSDF sample collecting emission,
    power-heuristic MIS between them) shared by ``shade_vanilla`` (at the G-buffer) and the path tracer
    ``pt`` (at every path vertex).

    ``g``: the surfaces (``g.hit``: the live lanes; ``g.Le`` is not used here); ``u_l`` (N, 3) and ``u_b``
    (N, 3) (or None when ``gate`` is None and the scene has no area light nor sky) the uniforms of the
    light and the BSDF sample.  ``gate``: None (vanilla's rule: the BSDF ray is traced on every live lane
    with p_b > 0 and cos > 0, only in scenes where it can hit an emitter), or a function ``(weight (N, 3),
    ok (N,)) -> (mask (N,), extra)``: the BSDF sample is always drawn and its ray traced where ``ok & mask``
    (a path tracer's continuation and Russian roulette); ``extra`` comes back as ``VertexTerms.gate``.

    The light pmf is conditioned on (g.x, g.n) on both sides of the MIS (pbrt's ``prevIntrCtx``).
    ``qr``: the frame's visibility cache or None; it may answer the light sample's shadow ray (stage
    ``nee``, path vertex ``vertex``).

    Bit-exactness: the routine's outputs, and the surfaces ``g``, pass one ``lax.optimization_barrier``, so
    XLA compiles the routine the same way whatever its caller does with them afterwards (XLA contracts
    a*b + c into FMAs inside a fusion, so a fusion that crossed the routine's end could change its last
    bits); callers read the surfaces back from ``VertexTerms.g``.  That is what makes ``pt`` at b = 0
    equal to vanilla.  (A barrier on the inputs too would keep the G-buffer out of the shading's fusions
    and change vanilla's last bits.)  The light sample (``idx``, ``pmf``, ``ls``) is materialised on the
    CPU (``gbuffer.materialise``): XLA:CPU recomputed it in each of its consumers' fusions."""
    f = scene.features
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    counters = Counters.zeros().set(vis_queries=jnp.sum(g.hit))

    # ---- Light sample: pick a light, a point on it, trace one shadow ray ----
    idx, pmf = sample_light(sampler, scene, g.x, g.n, u_l[:, 0])
    ls = sample_li(scene, idx, g.x, u_l[:, 1:])
    idx, pmf, ls = materialise((idx, pmf, ls))  # once, not in each consumer's fusion (CPU)
    cos_x = dot(g.n, ls.wi)
    fs = bsdf_eval(scene, g.mat, g.n, g.wo, ls.wi)
    p_light = pmf * ls.pdf
    unshadowed = ls.L * fs * safe_div(jnp.maximum(cos_x, 0.0), p_light)[:, None]
    live = g.hit & ls.valid & (cos_x > 0) & (p_light > 0) & (luminance(unshadowed) > 0)
    ans = rayquery.shadow_cached(qr, "nee", vertex, accel, scene, g.x, g.n, idx, ls.wi, ls.dist, live)
    counters = counters + ans.counters
    mis_l = jnp.ones(n_px)
    emitters = f.n_emissive > 0 or f.has_env  # what a BSDF ray can hit
    if emitters:
        mis_able = (~ls.delta) & ((idx < f.n_emissive) | (f.has_env & (idx == f.env_index)))
        p_b = bsdf_pdf(scene, g.mat, g.n, g.wo, ls.wi)
        mis_l = jnp.where(mis_able, power_heuristic(p_light, p_b), 1.0)
    L_light = rayquery.shadowed(ans, unshadowed * mis_l[:, None], live)

    # ---- BSDF sample: only emitters that a ray can hit (area lights, sky) ----
    L_bsdf = zero3
    if not (emitters or gate is not None):
        L_light, g = jax.lax.optimization_barrier((L_light, g))
        return VertexTerms(L_light, L_bsdf, counters, ans, g=g)
    wi, p_b = bsdf_sample(scene, g.mat, g.n, g.wo, u_b)
    cos_b = dot(g.n, wi)
    ok = g.hit & (p_b > 0) & (cos_b > 0)
    fb = bsdf_eval(scene, g.mat, g.n, g.wo, wi)
    weight = fb * safe_div(cos_b, p_b)[:, None]
    traced, extra = ok, None
    if gate is not None:
        mask, extra = gate(weight, ok)
        traced = ok & mask
    h, n_bsdf = rayquery.closest(accel, scene, g.x, g.n, wi, traced)
    counters = counters.set(bsdf_rays=n_bsdf)
    if emitters:
        hit_tri = jnp.where(traced, h.tri, -1)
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
            miss = traced & (h.tri < 0)
            p_l = light_pmf(sampler, scene, g.x, g.n, jnp.full(n_px, f.env_index)) * env_pdf(scene, wi)
            w = power_heuristic(p_b, p_l)
            contrib = contrib + jnp.where(miss[:, None], env_radiance(scene, wi) * w[:, None], 0.0)
        L_bsdf = jnp.where(traced[:, None], contrib * weight, zero3)
    L_light, L_bsdf, wi, weight, traced, h, extra, g = jax.lax.optimization_barrier(
        (L_light, L_bsdf, wi, weight, traced, h, extra, g))
    return VertexTerms(L_light, L_bsdf, counters, ans, wi, weight, traced, h, extra, g)


def shade_vanilla(scene, accel, g: GBuffer, sampler: str, seed, frame, qr=None, vertex: int = 0):
    """Direct lighting at the G-buffer surfaces. Returns (radiance (N, 3), ``Counters`` of its rays and
    visibility queries, the shadow query's ``rayquery.VisAnswer`` or None).

    ``qr``: the frame's visibility cache (``viscache.query.Querier``; None: none).  It may answer the
    light sample's shadow ray (stage ``nee`` at path vertex ``vertex``): the light term is then
    unshadowed * MIS * V̂; the BSDF-sampled term is untouched."""
    f = scene.features
    n_px = g.hit.shape[0]
    zero3 = jnp.zeros((n_px, 3), jnp.float32)
    if f.n_lights == 0:
        return g.Le, Counters.zeros().set(vis_queries=jnp.sum(g.hit)), None
    u_l, u_b = vanilla_uniforms(scene, seed, frame, n_px)
    t = shade_vertex(scene, accel, g, sampler, u_l, u_b, qr, vertex)
    L = t.g.Le + jnp.where(t.g.hit[:, None], t.L_light + t.L_bsdf, zero3)
    return L, t.counters, t.ans


def vanilla_uniforms(scene, seed, frame, n_px: int, need_bsdf: bool = False):
    """The uniforms of vanilla's light sample and BSDF sample (the BSDF one only in scenes where a BSDF
    ray can hit an emitter, or when ``need_bsdf``; else None)."""
    f = scene.features
    u_l = rng.uniform(rng.NEE_SAMPLE, seed, frame, (n_px, 3))
    u_b = (rng.uniform(rng.BSDF_SAMPLE, seed, frame, (n_px, 3))
           if (need_bsdf or f.n_emissive > 0 or f.has_env) else None)
    return materialise((u_l, u_b))  # once, not in each consumer's fusion (CPU)


def nee_pass(cfg, fin, v):
    """Stage: vanilla NEE + BSDF sampling at the G-buffer (the radiance and its ray counts)."""
    L, c, ans = shade_vanilla(fin.scene, fin.accel, v.g, cfg.sampler, fin.params.seed, fin.frame,
                              vc_stage.querier(cfg, fin, v))
    v = vc_stage.take(cfg, v, ans, aov=True)
    return v.replace(L=L, counters=v.counters + c)


__all__ = ["VertexTerms", "masked_eval", "nee_pass", "shade_vanilla", "shade_vertex", "vanilla_uniforms"]
