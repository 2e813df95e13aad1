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

import dataclasses

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..restir import hashgrid, pool
from ..restir import reservoir as rs
from ..restir.bridge import Surface, empty_surface, evaluate, surface_of
from ..restir.initial import candidate_visibility, initial_sampling
from ..pipeline import Counters, FrameIn, FrameState, FrameVars
from ..restir.reuse import boiling_filter, spatial, temporal
from ..viscache import stage as vc_stage
from .gbuffer import camera_at, project


def init_state(st, scene, screen) -> FrameState:
    """The state before the first frame: empty reservoirs and surfaces (and pool, hash keys)."""
    n = screen.n
    state = FrameState(res=rs.empty(n), surf=empty_surface(n), has_prev=jnp.asarray(False))
    if st.pool and st.cell_space == "screen":
        _, n_cells = pool.screen_cells(screen.width, screen.height, st.pool_tile)
        state = state.replace(pool=pool.empty_pool(n_cells, st.slots_per_cell))
    elif st.pool:
        cap = st.hash_capacity or hashgrid.auto_capacity(screen.width, screen.height)
        state = state.replace(pool=pool.empty_pool(cap, st.slots_per_cell), keys=jnp.zeros((cap,), jnp.uint32))
    return state


def pool_pass(st, scene, accel, state: FrameState, rp, fresh: rs.Reservoir, s: Surface, frame, screen, seed, cam=None,
              addr: pool.Addressing = pool.PLAIN):
    """Merge k_pool slots of the pixel's cell into its fresh K-RIS reservoir (Basic MIS against the
    writers' surfaces), then insert the fresh winners of this Bayer phase.

    Cells: screen tiles of ``pool_tile`` px (restir_2d) or world-space hash-grid cells whose entry level
    comes from the pixel footprint (restir_3d; ``footprint_px = 0`` turns the pool off).
    Optional (static switches): the pre-pass (``st.prepass``: this phase's writers also insert a K-RIS
    winner of ``k_pre`` candidates from ``st.prepass_sampler`` before the read, into a second set of
    slots), pool-only (``st.fresh = False``: the fresh winner fills the pool but is not merged) and
    Bitterli RIS at insert (``st.insert = "bitterli_ris"``).  ``addr`` (world space only): normal-keyed cells and
    pyramid writes of the fresh winners (``pool.Addressing``; pt's ``pt.key_normal``, ``pt.write_levels``).
    Returns (reservoir, the next frame's pool and hash keys, counters: pool reads and pre-pass
    candidates as visibility queries, collisions).
    """
    width, height = screen.width, screen.height
    key = rng.key(rng.RESTIR_POOL_READ, seed, frame)
    n = s.hit.shape[0]
    S = st.slots_per_cell
    idx = jnp.arange(n, dtype=jnp.int32)
    sub = (frame % (st.bayer_n * st.bayer_n)).astype(jnp.int32)
    write = pool.bayer_writers(width, height, st.bayer_n, frame) & s.hit
    P = state.pool
    n_slots = P.res.light.shape[0]
    collisions = jnp.int32(0)
    if st.cell_space == "screen":
        cell, _ = pool.screen_cells(width, height, st.pool_tile)
        can_read = None
        k = jnp.minimum(rp.k_pool, S)
        per = max(st.pool_tile // st.bayer_n, 1)

        def dest(lane, want, offset):
            lx, ly = lane % width, lane // width
            rank = ((ly % st.pool_tile) // st.bayer_n) * per + (lx % st.pool_tile) // st.bayer_n
            return jnp.where(want, cell[lane] * S + (sub * per * per + rank + offset) % S, n_slots)
        keys = None
    else:
        on = rp.footprint_px > 0
        base = hashgrid.base_size(scene)
        level = hashgrid.level_of(rp.footprint_px * hashgrid.pixel_size(cam, s.depth, height), base)
        tag = addr.tag(s.n)
        cell, check, can_read = hashgrid.lookup(state.keys, s.x, level, base, tag)
        can_read = can_read & on
        k = jnp.where(on, jnp.minimum(rp.k_pool, S), 0)
        keys = hashgrid.claim(state.keys, cell, check, write & on)
        owned = keys[cell] == check
        collisions = jnp.sum(write & on & ~owned)

        def dest(lane, want, offset):
            slot = pool.hashed_slot(lane, frame, S, offset)
            return pool.unique_slots(n_slots, cell[lane] * S + slot, want & on & owned[lane])
    n_pre = jnp.int32(0)
    if st.prepass:
        # The pre-pass runs at this phase's writers only (gathered: 1/bayer_n^2 of the pixels).
        lane, valid = pool.writer_lanes(width, height, st.bayer_n, sub)
        sw = jax.tree.map(lambda a: a[lane], s)
        sw = sw.replace(hit=sw.hit & valid)
        st_pre = dataclasses.replace(st, local_sampler=st.prepass_sampler, max_local=st.max_k_pre,
                                     presampled_tiles=False, candidate_visibility=False)
        pre, cpre, _ = initial_sampling(scene, accel, st_pre, rp.replace(n_local=rp.k_pre), sw, screen, seed,
                                        frame, stage=rng.RESTIR_PREPASS)
        P = pool.insert_at(P, dest(lane, sw.hit, S // 2 if st.cell_space == "screen" else 1), pre, sw,
                           pool.writer_pdf(scene, sw, pre, st.read_convention), frame)
        n_pre = cpre.vis_queries
    if st.fresh:
        state0 = rs.combine(rs.empty(n), fresh, fresh.p_hat, jnp.full((n,), 0.5))
    else:
        state0 = rs.empty(n)  # pool-only
    merged, q, ok, src = pool.read(scene, P, S, cell, st.max_k_pool, k, state0, s, key, can_read,
                                   st.read_convention)
    r = pool.finalize_read(scene, P, merged, q, ok, src, k, merged.p_hat * fresh.M if st.fresh else 0.0,
                           st.read_convention)
    r = r.replace(M=jnp.where(s.hit, 1.0, 0.0))
    dst = dest(idx, write, 0)
    pdf_w = pool.writer_pdf(scene, s, fresh, st.read_convention)
    if st.insert == "bitterli_ris":
        P = pool.insert_ris(scene, P, dst, fresh, s, rp.m_cap, rng.key(rng.RESTIR_POOL_RIS, seed, frame), frame)
    else:
        P = pool.insert_at(P, dst, fresh, s, pdf_w, frame)
    if addr.max_write_levels and st.cell_space != "screen":  # pyramid writes of the fresh winners
        P, keys, c_up = pool.insert_coarser(scene, P, keys, s.x, level, tag, write & on, idx, frame, S, fresh, s,
                                            pdf_w, addr.write_levels, addr.max_write_levels)
        collisions = collisions + c_up
    counters = Counters.zeros().set(vis_queries=jnp.sum(ok) + n_pre, pool_collisions=collisions)
    return r, P, keys, counters


def pool_fill(st, scene, accel, state: FrameState, rp, s: Surface, frame, screen, seed, cam,
              addr: pool.Addressing = pool.PLAIN):
    """The restir_3d pool's fill without its read (``pt`` with vanilla DI at x_1 and the pool at x_j): this
    Bayer phase's writers (gathered, 1/bayer_n^2 of the pixels) draw restir_3d's fresh K-RIS (no visibility)
    and insert it into a slot of their cell, exactly as ``pool_pass`` does (the footprint level, the bucket
    claim, one hashed slot per writer; ``addr``'s normal keys and pyramid writes).  Returns (the next frame's pool and
    keys, counters: collisions)."""
    width, height = screen.width, screen.height
    S = st.slots_per_cell
    sub = (frame % (st.bayer_n * st.bayer_n)).astype(jnp.int32)
    lane, valid = pool.writer_lanes(width, height, st.bayer_n, sub)
    sw = jax.tree.map(lambda a: a[lane], s)
    sw = sw.replace(hit=sw.hit & valid)
    fresh, _c, _ = initial_sampling(scene, accel, dataclasses.replace(st, candidate_visibility=False), rp, sw,
                                    screen, seed, frame)
    on = rp.footprint_px > 0
    base = hashgrid.base_size(scene)
    level = hashgrid.level_of(rp.footprint_px * hashgrid.pixel_size(cam, sw.depth, height), base)
    tag = addr.tag(sw.n)
    cell, check, _ = hashgrid.lookup(state.keys, sw.x, level, base, tag)
    keys, dst, collisions = pool.claim_slots(state.keys, cell, check, sw.hit & on, lane, frame, S,
                                             state.pool.res.light.shape[0])
    pdf_w = pool.writer_pdf(scene, sw, fresh, st.read_convention)
    P = pool.insert_at(state.pool, dst, fresh, sw, pdf_w, frame)
    if addr.max_write_levels:
        P, keys, c_up = pool.insert_coarser(scene, P, keys, sw.x, level, tag, sw.hit & on, lane, frame, S, fresh, sw,
                                            pdf_w, addr.write_levels, addr.max_write_levels)
        collisions = collisions + c_up
    return P, keys, Counters.zeros().set(pool_collisions=collisions)


def pool_addressing(cfg, fin: FrameIn) -> pool.Addressing:
    """The restir_3d pool's addressing in this render: pt's ``pt.key_normal`` / ``pt.write_levels`` where pt reads
    the pool at secondary vertices (every writer and reader of the pool then keys and fills it alike), else
    restir_3d's plain single-level key."""
    ptc = getattr(cfg, "pt", None)
    if ptc is None or ptc.di_secondary != "pool":
        return pool.PLAIN
    return pool.Addressing(ptc.key_normal, fin.params.pt.write_levels, ptc.max_write_levels)


def pool_fill_pass(cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Stage: the restir_3d pool's fill at this Bayer phase's writers (``pool_fill``), for ``pt``'s secondary
    vertices of later frames."""
    P, keys, c = pool_fill(cfg.restir, fin.scene, fin.accel, fin.state, fin.params.restir, surface_of(v.g), fin.frame,
                           cfg.screen, fin.params.seed, v.cam, pool_addressing(cfg, fin))
    return v.replace(next=v.next.replace(pool=P, keys=keys), counters=v.counters + c)


def initial_stage(st, scene, accel, state: FrameState, rp, s: Surface, frame, screen, seed, cam, qr=None,
                  addr: pool.Addressing = pool.PLAIN):
    """Initial RIS (+ the pool merge and insert for the cell-pool variants, + candidate visibility).

    ``qr``: the frame's visibility cache (may answer the candidate-visibility ray).  Returns (reservoir,
    the next frame's pool and hash keys (None without a pool), ``Counters``, the candidate visibility's
    ``rayquery.VisAnswer`` or None).  restir_3d inserts the fresh winners into the pool before the
    candidate test, so the pool never sees a cache decision.
    """
    if not st.pool:
        r, c, ans = initial_sampling(scene, accel, st, rp, s, screen, seed, frame, qr=qr)
        return r, None, None, c, ans
    # Fresh K-RIS first (no visibility), the pool merge, then candidate visibility on the result.
    fresh, c, _ = initial_sampling(scene, accel, dataclasses.replace(st, candidate_visibility=False), rp, s,
                                   screen, seed, frame)
    r, new_pool, keys, cp = pool_pass(st, scene, accel, state, rp, fresh, s, frame, screen, seed, cam, addr)
    c = c + cp
    ans = None
    if st.candidate_visibility:
        r, ans = candidate_visibility(scene, accel, s, r, qr)
        c = c + ans.counters
    return r, new_pool, keys, c, ans


def reprojection(scene, camera_orbit, s: Surface, frame, screen, has_prev):
    """Each pixel's integer position in the previous frame (-1 where off screen or no history) and
    its distance to the previous camera."""
    prev_cam = camera_at(scene, frame - 1, camera_orbit)
    col, row, dist = project(prev_cam, s.x, screen)
    inside = (col >= 0) & (col < screen.width) & (row >= 0) & (row < screen.height) & has_prev & s.hit
    xy = jnp.stack([jnp.floor(col), jnp.floor(row)], -1).astype(jnp.int32)
    return jnp.where(inside[:, None], xy, -1), dist


def shade(scene, accel, s: Surface, r: rs.Reservoir, Le, qr=None):
    """Final shading: Le + W * F * V with one visibility ray (the cache ``qr`` may answer it, stage
    ``final``: V̂ instead of V).  Returns (radiance, ``rayquery.VisAnswer``)."""
    F, ph, ls, live = evaluate(scene, s, r.light, r.uv)
    live = live & (r.W > 0)
    ans = rayquery.shadow_cached(qr, "final", 0, accel, scene, s.x, s.n, r.light, ls.wi, ls.dist, live)
    return Le + rayquery.shadowed(ans, r.W[:, None] * F, live), ans


# ---------------------------------------------------------------------------------------------------
# The stages (pipeline.Stage: (cfg, FrameIn, FrameVars) -> FrameVars); render.passes orders them.


def initial_pass(cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Stage: initial RIS at the primary hits (+ the cell pool's read and fill, + candidate visibility)."""
    st, p = cfg.restir, fin.params
    s = surface_of(v.g)
    r, new_pool, keys, c, ans = initial_stage(st, fin.scene, fin.accel, fin.state, p.restir, s, fin.frame,
                                              cfg.screen, p.seed, v.cam, vc_stage.querier(cfg, fin, v),
                                              pool_addressing(cfg, fin))
    nxt = v.next.replace(pool=new_pool, keys=keys) if new_pool is not None else v.next
    v = vc_stage.take(cfg, v, ans)
    return v.replace(s=s, r=r, next=nxt, counters=v.counters + c)


def temporal_pass(cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Stage: temporal reuse against last frame's reservoirs (reprojected), then the boiling filter."""
    st, p, state = cfg.restir, fin.params, fin.state
    xy, dist = reprojection(fin.scene, p.camera_orbit, v.s, fin.frame, cfg.screen, state.has_prev)
    r, c, ans = temporal(fin.scene, fin.accel, st, p.restir, v.r, v.s, state.res, state.surf, xy, dist, cfg.screen,
                         p.seed, fin.frame, vc_stage.querier(cfg, fin, v))
    r = boiling_filter(r, p.restir.boiling_strength, cfg.screen, st.boiling_group)
    v = vc_stage.take(cfg, v, ans)
    return v.replace(r=r, counters=v.counters + c)


def spatial_pass(cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Stage: spatial reuse (``spatial_iterations`` ping-pong passes)."""
    p = fin.params
    r, rays = spatial(fin.scene, fin.accel, cfg.restir, p.restir, v.r, v.s, cfg.screen, p.seed, fin.frame)
    return v.replace(r=r, counters=v.counters.add(shadow_rays=rays))


def shade_pass(cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Stage: final shading with one visibility ray; the reservoirs and surfaces become the next state."""
    L, ans = shade(fin.scene, fin.accel, v.s, v.r, v.g.Le, vc_stage.querier(cfg, fin, v))
    nxt = v.next.replace(res=v.r, surf=v.s, has_prev=jnp.asarray(True))
    v = vc_stage.take(cfg, v, ans, aov=True)
    return v.replace(L=L, next=nxt, counters=v.counters + ans.counters)


def passes(st) -> tuple:
    """The ReSTIR stages after the G-buffer, in order (temporal / spatial only where ``st`` runs them)."""
    out = [("initial", initial_pass)]
    if st.temporal:
        out.append(("temporal", temporal_pass))
    if st.spatial:
        out.append(("spatial", spatial_pass))
    return tuple(out) + (("shade", shade_pass),)
