"""Visibility-cache queries: addressing, the per-query decision, the estimate, the lane record.

Spec: ``../shared/docs/viscache.md`` §1.1, §1.2, §1.7, §3.1.  A *query* is one live shadow ray the host
estimator would trace with the cache off.  ``Querier`` is the frame's read-only view of the cache (the
frame-start table, the traced knobs, the camera); ``ask`` addresses and decides a batch of queries,
``estimate`` turns the traced visibility of the traced lanes into the value the host uses (V̂), and
``record`` makes the lane records the frame's one update consumes.  ``rayquery.shadow_cached`` is the
only caller in the integrators.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .. import rng
from ..restir import hashgrid
from ..restir.hashgrid import _mix
from ..types import pytree_dataclass, static
from . import table as T
from .config import MAX_VERTICES, STAGES, VisCacheStatic

TAG_LOCAL, TAG_SUN, TAG_ENV = 1, 2, 3


@pytree_dataclass
class Querier:
    """The frame's read-only view of the cache: decisions read only this (the frame-start table)."""

    table: T.Table
    p: object  # VisCacheParams
    eye: jax.Array  # (3,) camera position of this frame
    pix_scale: jax.Array  # () world size of one pixel per unit camera distance (2 tan(fov/2) / H)
    base: jax.Array  # () finest cell size b0 = scene.scale * 2^-18 (as the cell pool)
    frame: jax.Array  # () uint32
    seed: jax.Array  # () uint32
    vc: VisCacheStatic = static()
    width: int = static()
    bayer_n: int = static(4)
    active: jax.Array | None = None  # () bool: the cache answers this batch (pt.cache_depth); None: always
    lane_pix: jax.Array | None = None  # (Q,) int32: each lane's pixel where the lanes are permuted (pt.compact)


def make_querier(vc, params, table, cam, scene, screen, frame, seed, bayer_n: int = 4) -> Querier:
    return Querier(table=table, p=params, eye=cam.origin, pix_scale=2.0 * cam.tan_half_fov / screen.height,
                   base=jnp.asarray(scene.scale * 2.0**-18, jnp.float32), frame=jnp.asarray(frame, jnp.uint32),
                   seed=jnp.asarray(seed, jnp.uint32), vc=vc, width=screen.width, bayer_n=int(bayer_n))


def _octa(w):
    """Octahedral map of unit directions to [0, 1)^2 (z up)."""
    a = jnp.abs(w).sum(-1, keepdims=True)
    p = w / jnp.maximum(a, 1e-30)
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    sx = jnp.where(px >= 0, 1.0, -1.0)
    sy = jnp.where(py >= 0, 1.0, -1.0)
    ox = jnp.where(pz < 0, (1.0 - jnp.abs(py)) * sx, px)
    oy = jnp.where(pz < 0, (1.0 - jnp.abs(px)) * sy, py)
    o = jnp.stack([ox, oy], -1) * 0.5 + 0.5
    return jnp.clip(o, 0.0, 1.0 - 2.0**-24)


@pytree_dataclass
class Address:
    h: jax.Array  # (Q,) uint32
    chk: jax.Array  # (Q,) uint32 (odd, never 0)
    u: jax.Array | None  # (Q, 3) int32 quantised receiver offset (gate_stats)
    beta: jax.Array | None  # (Q,) int32 light-split bit (gate_stats)


def address(qr: Querier, scene, x, n, light, wi, dist, vertex: int) -> Address:
    """Key (receiver cell A x light bucket B) of each query (spec §1.2).  ``vertex``: the path vertex k (a
    Python int, or a traced int32 inside pt's loop); k >= 1 adds ``viscache.pt_level_offset`` levels."""
    f = scene.features
    vc, p = qr.vc, qr.p
    base = qr.base
    d = jnp.sqrt(jnp.sum((x - qr.eye) ** 2, axis=-1))
    if isinstance(vertex, int):
        off = p.pt_level_offset if vertex >= 1 else 0
    else:  # a traced path vertex (pt's loop counter)
        off = jnp.where(vertex >= 1, p.pt_level_offset, 0)
    L_A = jnp.clip(hashgrid.level_of(p.footprint_px * d * qr.pix_scale, base) + off, 0, hashgrid.N_LEVELS - 1)
    sA = base * jnp.exp2(L_A.astype(jnp.float32))
    cA = jnp.floor(x / sA[:, None]).astype(jnp.int32)
    L_A2 = L_A
    if vc.normal_addr:
        o = ((n[:, 0] + 1e-3 < 0).astype(jnp.int32) + 2 * (n[:, 1] + 1e-3 < 0).astype(jnp.int32)
             + 4 * (n[:, 2] + 1e-3 < 0).astype(jnp.int32))
        L_A2 = L_A + 32 * o
    hA, kA = hashgrid.hash_key(cA, L_A2)
    # light bucket
    is_sun = (light == f.sun_index) if f.has_sun else jnp.zeros(light.shape, bool)
    is_env = (light == f.env_index) if f.has_env else jnp.zeros(light.shape, bool)
    finite = jnp.isfinite(dist)
    y = x + wi * jnp.where(finite, dist, 0.0)[:, None]
    t_y = jnp.where(finite, dist, 0.0)
    L_B = hashgrid.level_of(p.light_angle * t_y, base)
    sB = base * jnp.exp2(L_B.astype(jnp.float32))
    yB = y / sB[:, None]
    cB_loc = jnp.floor(yB).astype(jnp.int32)
    m = p.env_bins.astype(jnp.float32)
    o = _octa(wi)
    env_bin = jnp.floor(o * m).astype(jnp.int32)
    cB_env = jnp.concatenate([env_bin, jnp.zeros_like(env_bin[:, :1])], -1)
    tag = jnp.where(is_sun, TAG_SUN, jnp.where(is_env, TAG_ENV, TAG_LOCAL)).astype(jnp.int32)
    cB = jnp.where((tag == TAG_LOCAL)[:, None], cB_loc, jnp.where((tag == TAG_ENV)[:, None], cB_env, 0))
    L_B = jnp.where(tag == TAG_LOCAL, L_B, 0)
    hB, kB = hashgrid.hash_key(cB, L_B + 256 * tag)
    h = _mix(hA ^ _mix(hB ^ jnp.uint32(0x9E3779B9)))
    chk = _mix(kA ^ _mix(kB ^ jnp.uint32(0x7F4A7C15))) | jnp.uint32(1)
    u = beta = None
    if vc.gate_stats:
        u = jnp.clip(jnp.round(T.U_SCALE * (x / sA[:, None] - cA.astype(jnp.float32) - 0.5)), -128, 127).astype(jnp.int32)
        q = p.posb_quant
        s = jnp.exp2(q.astype(jnp.float32))
        frac = jnp.clip(yB - cB_loc.astype(jnp.float32), 0.0, 1.0 - 2.0**-24)
        b_loc = jnp.sum(jnp.floor(s * frac).astype(jnp.int32), -1) % 2
        sub = jnp.floor(o * m * s).astype(jnp.int32)
        b_env = (sub[:, 0] + sub[:, 1]) % 2
        beta = jnp.where(tag == TAG_LOCAL, b_loc, jnp.where(tag == TAG_ENV, b_env, 0)).astype(jnp.int32)
    return Address(h=h, chk=chk, u=u, beta=beta)


@pytree_dataclass
class Query:
    live: jax.Array  # (Q,) bool
    traced: jax.Array  # (Q,) bool: the lane's shadow ray is traced
    trusted: jax.Array  # (Q,) bool
    vis: jax.Array  # (Q,) bool verdict of a trusted key
    mu: jax.Array  # (Q,) f32
    N: jax.Array  # (Q,) f32
    q: jax.Array  # (Q,) f32 trace probability
    slot: jax.Array  # (Q,) int32 (C: miss)
    margin: jax.Array  # (Q,) f32
    addr: Address


def ask(qr: Querier, stage: str, vertex: int, scene, x, n, light, wi, dist, live) -> Query:
    """Address and decide the queries of one stage / vertex against the frame-start table; draw each
    query's trace decision (its own RNG stream: the cache never shifts another stage's numbers)."""
    vc, p, t = qr.vc, qr.p, qr.table
    s = STAGES.index(stage)
    if isinstance(vertex, int):
        if not 0 <= vertex < MAX_VERTICES:
            raise ValueError(f"viscache vertex {vertex} outside [0, {MAX_VERTICES})")
        draw, bound = s * MAX_VERTICES + vertex, None
    else:  # traced (pt's loop): the caller keeps 0 <= vertex < MAX_VERTICES (clipped here for the stream bound)
        draw = s * MAX_VERTICES + jnp.clip(jnp.asarray(vertex, jnp.int32), 0, MAX_VERTICES - 1)
        bound = (s + 1) * MAX_VERTICES
    a = address(qr, scene, x, n, light, wi, dist, vertex)
    slot, hit = T.lookup(t.key, a.h, a.chk, vc.bucket_slots)
    dcs = T.decide(t, slot, hit, p, vc, qr.frame.astype(jnp.int32))
    trusted = dcs.trusted & live
    if vc.mode == "skip":
        q = jnp.where(trusted, p.probe_rate, 1.0)
    else:  # cv_rr
        q = jnp.where(trusted, jnp.clip(p.q_scale * jnp.sqrt(jnp.maximum(dcs.mu * (1.0 - dcs.mu), 0.0)), p.q_min, 1.0),
                      1.0)
    xi = rng.uniform(rng.VISCACHE_TRACE, qr.seed, qr.frame, live.shape, draw, bound=bound)
    traced = live & (xi < q)
    return Query(live=live, traced=traced, trusted=trusted, vis=dcs.vis, mu=dcs.mu, N=dcs.N, q=q, slot=slot,
                 margin=dcs.margin, addr=a)


def estimate(qr: Querier, qy: Query, V, stage: str):
    """V̂ (f32) replacing the host's visibility V (bool, valid on traced lanes), spec §1.7.  Untrusted
    lanes get V by selection, never by arithmetic."""
    Vf = V.astype(jnp.float32)
    vc = qr.vc
    if vc.mode == "cv_rr":
        cv = qy.mu + jnp.where(qy.traced, (Vf - qy.mu) / jnp.where(qy.traced, qy.q, 1.0), 0.0)
        return jnp.where(qy.trusted, cv, Vf)
    binary = qy.vis.astype(jnp.float32)
    skipped = qy.trusted & ~qy.traced
    if stage in ("candidate", "bias") or vc.skip_value == "binary":
        val = binary
    else:
        val = qy.mu
    return jnp.where(skipped, val, Vf)


def writers(qr: Querier, lanes: int):
    """Lanes that may update the table this frame (all, or this frame's N x N Bayer phase of their pixels)."""
    if qr.vc.writers == "all":
        return jnp.ones((lanes,), bool)
    from ..restir.pool import bayer_matrix

    nb = qr.bayer_n
    idx = jnp.arange(lanes, dtype=jnp.int32) if qr.lane_pix is None else qr.lane_pix
    px, py = idx % qr.width, idx // qr.width
    sub = (qr.frame % jnp.uint32(nb * nb)).astype(jnp.int32)
    return bayer_matrix(nb)[py % nb, px % nb] == sub


def record(qr: Querier, qy: Query, V) -> T.Records:
    """The lane records of one batch of queries: traced lanes (of this frame's writers) observe."""
    obs = qy.traced & writers(qr, qy.live.shape[0])
    r = T.Records(h=qy.addr.h, chk=qy.addr.chk, slot=qy.slot, obs=obs, V=V.astype(jnp.int32))
    if qr.vc.gate_stats:
        r = r.replace(u=qy.addr.u, beta=qy.addr.beta)
    if qr.vc.diagnostics:
        r = r.replace(trusted=qy.trusted, decided=qy.live, margin=qy.margin)
    return r


def empty_records(qr: Querier, rows: int, lanes: int) -> T.Records:
    """``rows`` x ``lanes`` lane records that carry nothing (no observation, no decision, a miss): the
    buffer pt's loop fills one row per secondary vertex; rows it never reaches leave the update as is."""
    C = qr.table.capacity
    z = jnp.zeros((rows, lanes), jnp.int32)
    r = T.Records(h=z.astype(jnp.uint32), chk=z.astype(jnp.uint32) | jnp.uint32(1), slot=z + C,
                  obs=jnp.zeros((rows, lanes), bool), V=z)
    if qr.vc.gate_stats:
        r = r.replace(u=jnp.zeros((rows, lanes, 3), jnp.int32), beta=z)
    if qr.vc.diagnostics:
        r = r.replace(trusted=jnp.zeros((rows, lanes), bool), decided=jnp.zeros((rows, lanes), bool),
                      margin=jnp.full((rows, lanes), jnp.inf, jnp.float32))
    return r


def tier(qy: Query):
    """Diagnostics AOV: 0 miss / not live, 1 boot (untrusted hit), 2 trusted-vis, 3 trusted-occ, 4 probe."""
    hit = qy.live & (qy.N > 0)
    t = jnp.where(hit, 1, 0)
    t = jnp.where(qy.trusted, jnp.where(qy.vis, 2, 3), t)
    t = jnp.where(qy.trusted & qy.traced, 4, t)
    return t.astype(jnp.int8)


__all__ = ["Querier", "Query", "Address", "make_querier", "address", "ask", "estimate", "record", "writers", "tier", "empty_records"]
