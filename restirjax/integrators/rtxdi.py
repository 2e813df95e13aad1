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

from ..restir import reservoir as rs
from ..restir.bridge import evaluate, surface_of, visible
from ..restir.initial import initial_sampling
from ..restir.reuse import boiling_filter, spatial, temporal
from .gbuffer import camera_at, primary, project


def init_state(st, scene, height: int, width: int) -> dict:
    n = height * width
    z3 = jnp.zeros((n, 3), jnp.float32)
    from ..restir.bridge import Surface
    prev_s = Surface(hit=jnp.zeros((n,), bool), x=z3, n=z3, wo=z3, mat=jnp.zeros((n,), jnp.int32),
                     depth=jnp.full((n,), jnp.inf, jnp.float32))
    return {"res": rs.empty(n), "surf": prev_s, "has_prev": jnp.asarray(False)}


def frame_rtxdi(st, scene, accel, state, params, rp, frame, height: int, width: int):
    """One frame. Returns (state, radiance (N, 3), counters)."""
    seed = params.seed
    cam = camera_at(scene, frame, params.camera_orbit)
    g = primary(scene, accel, height, width, seed, frame, cam)
    s = surface_of(g)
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

    new_state = {"res": r, "surf": s, "has_prev": jnp.asarray(True)}
    counters = {"shaded": jnp.sum(g.hit), "shadow_rays": shadow, "vis_queries": c["candidates"],
                "bsdf_rays": c["bsdf_rays"]}
    return new_state, L, counters
