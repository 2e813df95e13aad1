"""``rtxdi``: RTXDI-style ReSTIR DI at the primary hit.

Per frame: G-buffer -> initial RIS (local / infinite / environment / BRDF candidates, optional
presampled tiles and candidate visibility) -> temporal reuse (reprojection, 9 tries, normal/depth
tests, M cap) -> boiling filter -> spatial reuse (ping-pong iterations) -> final shading with one
visibility ray.  The frame state keeps the last reservoirs and surfaces for the next frame's temporal
pass.  Presets ``rtxdi_falcor`` and ``rtxdi_library``: ``restirjax/restir/config.py``.

Counters: every shadow ray is counted (candidate visibility, ray-traced bias correction, final
shading); the visibility queries "with no cache and no early-out" are one per candidate evaluated
(the rays an estimator that tested every candidate would trace), as the notebook's counter.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

import dataclasses

from .. import rng
from ..restir import pool
from ..restir import reservoir as rs
from ..restir.bridge import Surface, evaluate, surface_of, visible
from ..restir.initial import initial_sampling
from ..restir.reuse import boiling_filter, spatial, temporal
from .gbuffer import camera_at, primary, project


def init_state(st, scene, height: int, width: int) -> dict:
    n = height * width
    z3 = jnp.zeros((n, 3), jnp.float32)
    prev_s = Surface(hit=jnp.zeros((n,), bool), x=z3, n=z3, wo=z3, mat=jnp.zeros((n,), jnp.int32),
                     depth=jnp.full((n,), jnp.inf, jnp.float32))
    state = {"res": rs.empty(n), "surf": prev_s, "has_prev": jnp.asarray(False)}
    if st.pool:
        _, n_cells = pool.screen_cells(width, height, st.pool_tile)
        state["pool"] = pool.empty_pool(n_cells, st.slots_per_cell)
    return state


def pool_pass(st, scene, accel, state, rp, fresh: rs.Reservoir, s: Surface, frame, height, width, seed):
    """restir_2d: merge k_pool slots of the pixel's screen-tile pool into its fresh K-RIS reservoir
    (Basic MIS against the writers' surfaces), then insert the fresh winners of this Bayer phase."""
    cell, _ = pool.screen_cells(width, height, st.pool_tile)
    key = rng.stage_key(seed, frame, rng.RESTIR_POOL)
    n = s.hit.shape[0]
    k = jnp.minimum(rp.k_pool, st.slots_per_cell)
    state0 = rs.combine(rs.empty(n), fresh, fresh.p_hat, jnp.full((n,), 0.5))
    merged, q, ok, src = pool.read(scene, state["pool"], st.slots_per_cell, cell, st.max_k_pool, k, state0, s, key)
    pi_w, pi_sum_w = pool.mis_terms(scene, state["pool"], q, ok, src, merged)
    pi = jnp.where(src >= 0, pi_w, merged.p_hat)
    r = rs.finalize(merged, pi, merged.p_hat * fresh.M + pi_sum_w).replace(M=jnp.where(s.hit, 1.0, 0.0))
    # Insert: the pixels of this Bayer phase write their fresh winner (slot by rank, never by value).
    idx = jnp.arange(n, dtype=jnp.int32)
    px, py = idx % width, idx // width
    b = pool.bayer_matrix(st.bayer_n)
    write = b[py % st.bayer_n, px % st.bayer_n] == (frame % (st.bayer_n * st.bayer_n)).astype(jnp.int32)
    per = st.pool_tile // st.bayer_n if st.pool_tile >= st.bayer_n else 1
    rank = ((py % st.pool_tile) // st.bayer_n) * max(per, 1) + (px % st.pool_tile) // st.bayer_n
    writers = max(per, 1) ** 2
    new_pool = pool.insert(state["pool"], st.slots_per_cell, cell, write, rank, writers, frame, fresh, s, st.bayer_n)
    return r, new_pool, {"reads": jnp.sum(ok)}


def frame_rtxdi(st, scene, accel, state, params, rp, frame, height: int, width: int):
    """One frame. Returns (state, radiance (N, 3), counters)."""
    seed = params.seed
    cam = camera_at(scene, frame, params.camera_orbit)
    g = primary(scene, accel, height, width, seed, frame, cam)
    s = surface_of(g)
    new_state = {}
    if st.pool:
        # Fresh K-RIS first (no visibility), the pool merge, then candidate visibility on the result.
        st0 = dataclasses.replace(st, candidate_visibility=False)
        fresh, c = initial_sampling(scene, accel, st0, rp, s, height, width, seed, frame)
        r, new_state["pool"], cp = pool_pass(st, scene, accel, state, rp, fresh, s, frame, height, width, seed)
        c["candidates"] = c["candidates"] + cp["reads"]
        shadow = jnp.int32(0)
        if st.candidate_visibility:
            F, ph, ls, live = evaluate(scene, s, r.light, r.uv)
            r = rs.discard(r, live & ~visible(scene, accel, s, ls, live))
            shadow = jnp.sum(live)
    else:
        r, c = initial_sampling(scene, accel, st, rp, s, height, width, seed, frame)
        shadow = c["shadow_rays"]

    if st.temporal:
        prev_cam = camera_at(scene, frame - 1, params.camera_orbit)
        col, row, dist = project(prev_cam, s.x, height, width)
        inside = (col >= 0) & (col < width) & (row >= 0) & (row < height) & state["has_prev"] & s.hit
        xy = jnp.stack([jnp.floor(col), jnp.floor(row)], -1).astype(jnp.int32)
        xy = jnp.where(inside[:, None], xy, -1)
        r, ct = temporal(scene, accel, st, rp, r, s, state["res"], state["surf"], xy, dist, width, height,
                         seed, frame)
        shadow = shadow + ct["shadow_rays"]
        r = boiling_filter(r, rp.boiling_strength, width, height, st.boiling_group)

    if st.spatial:
        r, cs = spatial(scene, accel, st, rp, r, s, width, height, seed, frame)
        shadow = shadow + cs["shadow_rays"]

    # ---- Final shading: W * F * V with one visibility ray ----
    F, ph, ls, live = evaluate(scene, s, r.light, r.uv)
    live = live & (r.W > 0)
    vis = visible(scene, accel, s, ls, live)
    L = g.Le + jnp.where((live & vis)[:, None], r.W[:, None] * F, 0.0)
    shadow = shadow + jnp.sum(live)

    new_state.update({"res": r, "surf": s, "has_prev": jnp.asarray(True)})
    counters = {"shaded": jnp.sum(g.hit), "shadow_rays": shadow, "vis_queries": c["candidates"],
                "bsdf_rays": c["bsdf_rays"]}
    return new_state, L, counters
