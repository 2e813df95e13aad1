"""Initial sampling (RTXDI ``SampleLightsForSurface``, restir_reference.md §2.3-2.5).

Four candidate streams per pixel.  Local lights (N_L), the environment (N_E) and BRDF rays (N_B) are
combined with the multi-sample balance heuristic in light-selection measure:
``q(y) = c_L P_sel(l) + c_E [l = env] + c_B p_B(w) / pdf_omega(uv | l, x)`` with ``c_t = N_t / N_mis``,
candidate weight ``p_hat / q``, and ``W = sum w / (N_mis p_hat(y))``.  Infinite (sun) candidates form
their own partition (``W_I = sum w / (N_I p_hat)``).  The two reservoirs are merged with weights
``p_hat W`` and ``M = 1``.  Optional candidate visibility (one shadow ray to the winner) discards
occluded winners and keeps M.

Local-light selection is either the configured sampler over the local lights or RTXDI's presampled
light tiles: ``tile_count x tile_size`` power-sampled entries (pdf mipmap) refreshed every frame; a
16x16-pixel screen block picks one tile, each candidate a uniform slot, with source pmf ``P(l)``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..pipeline import Counters
from ..bsdf import bsdf_pdf, bsdf_sample
from ..lights import pdf_mipmap
from ..lights.lights import env_uv_of_direction
from ..lights.samplers import light_pmf, sample_light
from ..sampling import dot, safe_div
from . import reservoir as rs
from .bridge import Surface, evaluate

SCREEN_TILE = 16  # RTXDI_TILE_SIZE_IN_PIXELS: coherent choices are shared by 16x16 pixel blocks


def effective_counts(scene, p):
    """Candidate counts forced to 0 for light types the scene lacks (decided at trace time)."""
    f = scene.features
    z = jnp.int32(0)
    n_l = p.n_local if f.n_local > 0 else z
    n_i = p.n_infinite if f.has_sun else z
    n_e = p.n_env if f.has_env else z
    n_b = p.n_brdf if (f.n_emissive > 0 or f.has_env) else z
    return n_l, n_i, n_e, n_b


def fill_tiles(scene, st, seed, frame):
    """Presampled light tiles: (tile_count * tile_size,) light indices and their source pmfs."""
    mm = scene.light_mipmap[1]  # the local-light pdf mipmap
    u = rng.uniform(rng.RESTIR_TILE_FILL, seed, frame, (st.tile_count * st.tile_size,))
    return pdf_mipmap.sample(mm, u)


def _local_pmf(scene, st, s, light):
    if st.presampled_tiles:
        return pdf_mipmap.pmf(scene.light_mipmap[1], light)
    return light_pmf(st.local_sampler, scene, s.x, s.n, light, local_only=True)


def _uv_of_triangle_point(b1, b2):
    """Inverse of ``sample_triangle``: barycentrics (b1, b2) -> uv."""
    s = b1 + b2
    return jnp.stack([jnp.clip(s * s, 0.0, 1.0 - 2.0**-24), jnp.clip(safe_div(b2, s), 0.0, 1.0 - 2.0**-24)], -1)


def initial_sampling(scene, accel, st, p, s: Surface, screen, seed, frame, stage: int = rng.RESTIR_INITIAL,
                     qr=None):
    """Returns (reservoir after initial RIS (+ visibility), ``Counters``: shadow rays, BRDF-candidate
    rays, and the visibility queries an estimator testing every candidate would issue, the candidate
    visibility's ``rayquery.VisAnswer`` (None without candidate visibility)).

    ``qr``: the frame's visibility cache, which may answer the candidate-visibility ray (stage
    ``candidate``: a skipped lane is discarded iff its key's verdict is occluded).

    Each candidate stream loops over its traced count (at most its static capacity), so a count below
    the capacity costs only what it draws.

    ``stage``: the RNG stage (the pool pre-pass draws its own streams with ``rng.RESTIR_PREPASS``):
    its declared ``rng.CandidateStreams``; each loop's static capacity must fit its stream's.
    """
    f = scene.features
    n = s.hit.shape[0]
    width, height = screen.width, screen.height
    n_l, n_i, n_e, n_b = effective_counts(scene, p)
    n_mis = (n_l + n_e + n_b).astype(jnp.float32)
    inv_mis = safe_div(1.0, n_mis)
    c_l, c_e, c_b = n_l * inv_mis, n_e * inv_mis, n_b * inv_mis
    streams = rng.CANDIDATE_STREAMS[stage]

    def brdf_density(light, ls):
        """c_B p_B(w) / pdf_omega for non-delta samples (the BRDF technique in light-selection measure)."""
        if st.max_brdf == 0:
            return 0.0
        pb = bsdf_pdf(scene, s.mat, s.n, s.wo, ls.wi)
        return jnp.where(ls.delta, 0.0, c_b * safe_div(pb, ls.pdf))

    r = rs.empty(n)
    # ---- Local-light candidates ----
    if f.n_local > 0 and st.max_local > 0:
        if st.presampled_tiles:
            t_light, t_pmf = fill_tiles(scene, st, seed, frame)
            idx = jnp.arange(n, dtype=jnp.int32)
            block = (idx // width // SCREEN_TILE) * ((width + SCREEN_TILE - 1) // SCREEN_TILE) + (idx % width) // SCREEN_TILE
            u_tile = rng.uniform(streams.tile_choice, seed, frame, (((height + SCREEN_TILE - 1) // SCREEN_TILE) *
                                                              ((width + SCREEN_TILE - 1) // SCREEN_TILE),))
            tile = jnp.minimum((u_tile[block] * st.tile_count).astype(jnp.int32), st.tile_count - 1)

        def local_body(i, r):
            u = rng.uniform(streams.local, seed, frame, (n, 4), i, bound=st.max_local)
            if st.presampled_tiles:
                slot = jnp.minimum((u[:, 0] * st.tile_size).astype(jnp.int32), st.tile_size - 1)
                e = tile * st.tile_size + slot
                light, pmf = t_light[e], t_pmf[e]
            else:
                light, pmf = sample_light(st.local_sampler, scene, s.x, s.n, u[:, 0], local_only=True)
            F, ph, ls, live = evaluate(scene, s, light, u[:, 1:3], ("triangle", "point"))
            q = c_l * pmf + brdf_density(light, ls)
            live = live & (i < n_l) & (pmf > 0)
            return rs.stream(r, jnp.where(live, light, -1), u[:, 1:3], ph, safe_div(1.0, q), u[:, 3], 0.0)

        r = jax.lax.fori_loop(0, jnp.minimum(n_l, st.max_local), local_body, r)

    # ---- Environment candidates (uniform sphere, or the map's importance sampling) ----
    if f.has_env and st.max_env > 0:
        def env_body(i, r):
            u = rng.uniform(streams.env, seed, frame, (n, 3), i, bound=st.max_env)
            light = jnp.full((n,), f.env_index, jnp.int32)
            F, ph, ls, live = evaluate(scene, s, light, u[:, :2], ("env",))
            q = c_e + brdf_density(light, ls)
            live = live & (i < n_e)
            return rs.stream(r, jnp.where(live, light, -1), u[:, :2], ph, safe_div(1.0, q), u[:, 2], 0.0)

        r = jax.lax.fori_loop(0, jnp.minimum(n_e, st.max_env), env_body, r)

    # ---- BRDF candidates: trace, and express what they hit as a light sample (l, uv) ----
    brdf_rays = jnp.int32(0)
    if (f.n_emissive > 0 or f.has_env) and st.max_brdf > 0:
        def brdf_body(i, carry):
            r, nr = carry
            u = rng.uniform(streams.brdf, seed, frame, (n, 4), i, bound=st.max_brdf)
            wi, pb = bsdf_sample(scene, s.mat, s.n, s.wo, u[:, :3])
            ok = s.hit & (pb > 0) & (dot(s.n, wi) > 0) & (i < n_b)
            h, rays = rayquery.closest(accel, scene, s.x, s.n, wi, ok)
            light = jnp.full((n,), -1, jnp.int32)
            uv = jnp.zeros((n, 2))
            if f.n_emissive > 0:
                tri = jnp.clip(h.tri, 0, f.n_tris - 1)
                li = scene.tri_light[tri]
                is_l = ok & (h.tri >= 0) & (li >= 0)
                light = jnp.where(is_l, li, light)
                uv = jnp.where(is_l[:, None], _uv_of_triangle_point(h.b1, h.b2), uv)
            if f.has_env:
                is_e = ok & (h.tri < 0)
                light = jnp.where(is_e, f.env_index, light)
                uv = jnp.where(is_e[:, None], env_uv_of_direction(scene, wi), uv)
            F, ph, ls, live = evaluate(scene, s, light, uv, ("triangle", "env"))
            is_env = light == f.env_index if f.has_env else jnp.zeros((n,), bool)
            p_tech = jnp.where(is_env, c_e, c_l * _local_pmf(scene, st, s, light) if f.n_local > 0 else 0.0)
            q = p_tech + brdf_density(light, ls)
            live = live & ok
            r = rs.stream(r, jnp.where(live, light, -1), uv, ph, safe_div(1.0, q), u[:, 3], 0.0)
            return r, nr + rays

        r, brdf_rays = jax.lax.fori_loop(0, jnp.minimum(n_b, st.max_brdf), brdf_body, (r, brdf_rays))
    r = rs.finalize(r, 1.0, n_mis)

    # ---- Infinite-light (sun) candidates: their own partition ----
    if f.has_sun and st.max_infinite > 0:
        ri = rs.empty(n)

        def inf_body(i, ri):
            u = rng.uniform(streams.infinite, seed, frame, (n, 3), i, bound=st.max_infinite)
            light = jnp.full((n,), f.sun_index, jnp.int32)
            F, ph, ls, live = evaluate(scene, s, light, u[:, :2], ("sun",))
            live = live & (i < n_i)
            return rs.stream(ri, jnp.where(live, light, -1), u[:, :2], ph, jnp.ones(n), u[:, 2], 0.0)

        ri = jax.lax.fori_loop(0, jnp.minimum(n_i, st.max_infinite), inf_body, ri)
        ri = rs.finalize(ri, 1.0, n_i.astype(jnp.float32))
        um = rng.uniform(streams.merge, seed, frame, (n,))
        m = rs.combine(rs.empty(n), r.replace(M=jnp.ones(n)), r.p_hat, jnp.full((n,), 0.5))
        m = rs.combine(m, ri.replace(M=jnp.ones(n)), ri.p_hat, um)
        r = rs.finalize(m, 1.0, 1.0)
    r = r.replace(M=jnp.where(s.hit, 1.0, 0.0), w_sum=jnp.zeros(n))

    # ---- Candidate visibility: one shadow ray to the winner ----
    c = Counters.zeros()
    ans = None
    if st.candidate_visibility:
        r, ans = candidate_visibility(scene, accel, s, r, qr)
        c = ans.counters
    n_cand = jnp.sum(s.hit) * (n_l + n_i + n_e + n_b)
    return r, c.set(bsdf_rays=brdf_rays, vis_queries=n_cand), ans


def candidate_visibility(scene, accel, s: Surface, r: rs.Reservoir, qr=None):
    """One shadow ray to the reservoir's sample (RTXDI's testCandidateVisibility); discard it if occluded.
    Returns (reservoir, ``rayquery.VisAnswer``)."""
    F, ph, ls, live = evaluate(scene, s, r.light, r.uv)
    ans = rayquery.shadow_cached(qr, "candidate", 0, accel, scene, s.x, s.n, r.light, ls.wi, ls.dist, live)
    return rs.discard(r, live & ~ans.visible), ans
