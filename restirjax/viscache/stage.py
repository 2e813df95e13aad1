"""The visibility cache in the frame pipeline: the querier every stage asks, the frame's one update.

Stages that issue shadow queries get the frame-start cache with ``querier(cfg, fin, v)`` (None when
the config has no cache), ask through ``rayquery.shadow_cached`` and hand the answer to ``take``
(lane records, counters, diagnostics AOVs).  ``update_pass`` is the frame's last stage (``render.passes``
adds it when the cache is on): all lane records of the frame, every stage and vertex concatenated,
feed one deterministic update of the table, which becomes the next frame's state.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..types import pytree_dataclass
from . import query as vq
from . import table as T
from .config import capacity_of


def enabled(cfg) -> bool:
    vc = getattr(cfg, "viscache", None)
    return vc is not None and vc.on


def init(cfg, scene=None) -> T.Table:
    vc = cfg.viscache
    return T.empty(capacity_of(vc, cfg.width, cfg.height), vc.gate_stats, vc.diagnostics)


def init_aov(cfg):
    """The diagnostics AOVs before the first frame (zeros; None without diagnostics): the state has the
    same structure on every frame, so ``frame`` compiles once."""
    if not (enabled(cfg) and cfg.viscache.diagnostics):
        return None
    n = cfg.width * cfg.height
    return Aov(tier=jnp.zeros((n,), jnp.int8), mu=jnp.zeros((n,), jnp.float32), n=jnp.zeros((n,), jnp.float32),
               key=jnp.zeros((n,), jnp.uint32))


def querier(cfg, fin, v):
    """The frame-start cache of this frame (None without a cache)."""
    if not enabled(cfg):
        return None
    bayer_n = cfg.restir.bayer_n if cfg.restir is not None and cfg.restir.pool else 4
    return vq.make_querier(cfg.viscache, fin.params.viscache, fin.state.viscache, v.cam, fin.scene, cfg.screen,
                           fin.frame, fin.params.seed, bayer_n)


@pytree_dataclass
class Aov:
    """Diagnostics AOVs of the primary nee / final query of each pixel."""

    tier: jax.Array  # (N,) int8: 0 miss, 1 boot, 2 trusted-vis, 3 trusted-occ, 4 probe
    mu: jax.Array  # (N,) f32
    n: jax.Array  # (N,) f32
    key: jax.Array  # (N,) uint32 checksum (a key colour)


def take(cfg, v, ans, aov: bool = False):
    """``v`` with the answer's lane records added (and its diagnostics AOVs when ``aov``).  Its counters
    (``ans.counters``) are the host stage's to add (they are part of what the host returns)."""
    if ans is None or ans.rec is None:
        return v
    v = v.replace(vc=v.vc + (ans.rec,))
    if aov and cfg.viscache.diagnostics:
        q = ans.query
        v = v.replace(vc_aov=Aov(tier=vq.tier(q), mu=jnp.where(q.live, q.mu, 0.0), n=jnp.where(q.live, q.N, 0.0),
                                 key=jnp.where(q.live, q.addr.chk, jnp.uint32(0))))
    return v


def update_pass(cfg, fin, v):
    """Stage: the frame's one cache update from every lane record of the frame."""
    t = fin.state.viscache
    if v.vc:
        rec = T.concat(v.vc)
        t, us = T.update(t, rec, fin.params.viscache, cfg.viscache, jnp.asarray(fin.frame, jnp.int32))
        c = v.counters.set(vc_obs=jnp.sum(rec.obs) - us.collisions, vc_collisions=us.collisions, vc_claims=us.claims,
                           vc_halvings=us.halvings, vc_live_keys=us.live_keys, vc_flips=us.flips)
    else:
        c = v.counters.set(vc_live_keys=jnp.sum(t.key != 0))
    aov = None
    if cfg.viscache.diagnostics:
        aov = v.vc_aov if v.vc_aov is not None else init_aov(cfg)
    nxt = v.next.replace(viscache=t, vc_aov=aov)
    return v.replace(next=nxt, counters=c, vc=())


__all__ = ["Aov", "enabled", "init", "init_aov", "querier", "take", "update_pass"]
