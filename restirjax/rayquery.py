"""The one ray-query boundary: every visibility and closest-hit query of the integrators passes here.

Integrators (``integrators/``) and the ReSTIR stages (``restir/``) never call the accel backends
(``restirjax.accel.closest_hit`` / ``occluded``) themselves; they ask this module, and every answer
comes back together with its **ray count**: an int32 scalar, the number of lanes actually traced.
The frame counters (``shadow_rays``, ``bsdf_rays``) are sums of these counts, so a query that is
answered without tracing is counted here and nowhere else.

Queries (N lanes; non-live lanes are not traced: their t_max is 0, they count 0 rays):

- ``shadow(accel, scene, x, n, wi, dist, live) -> (visible (N,) bool, rays)``: is the light point at
  distance ``dist`` along ``wi`` visible from the surface point ``x`` (normal ``n``)?  The origin is
  offset off the surface and the ray is aimed from there at the light point, stopping short of it
  (``geometry.shadow_ray``).  Non-live lanes read as visible; callers mask them with ``live``.
- ``closest(accel, scene, x, n, wi, live) -> (Hit, rays)``: the first surface along ``wi`` from the
  surface point (a BSDF / BRDF-candidate ray; t_max = inf on live lanes).
- ``camera(accel, o, d) -> (Hit, rays)``: primary rays from the camera (every lane is traced).
- ``shadow_cached(qr, stage, vertex, accel, scene, x, n, light, wi, dist, live) -> VisAnswer``: a
  shadow query the visibility cache may answer (``restirjax.viscache``; ``qr`` None or a stage the
  cache does not answer: exactly ``shadow``; ``qr.active`` false: traced as ``shadow``, no cache query and no
  record).  The answer carries the value the estimator uses
  (``value``: V, or the cache's V̂), the binary answer (``visible``: for discards and MIS weights), the
  rays traced, the lane records for the frame's cache update and the cache counters.

Where things plug in:

- **A visibility cache** (or any other way of answering a query without tracing, e.g. reusing a
  previous frame's answer or a conservative bound) sits in ``shadow``/``closest``: look the lanes
  up first, trace only the misses, and return ``rays`` = the lanes actually traced.  Because every
  query goes through here, the counters stay right without touching any integrator.
- **A new ray-tracing backend** (OptiX, a hardware RT core, another CPU library) plugs in below this
  module, as a registered backend type in ``restirjax.accel`` (``accel.base.register_backend``); this
  module and its callers do not change.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .accel import Hit
from .accel import closest_hit as _closest_hit
from .types import pytree_dataclass
from .accel import occluded as _occluded
from .geometry import offset_origin, shadow_ray


def _count(live) -> jax.Array:
    """Number of lanes traced (int32 scalar)."""
    return jnp.sum(live).astype(jnp.int32)


def shadow(accel, scene, x, n, wi, dist, live) -> tuple[jax.Array, jax.Array]:
    """Shadow rays from surface points ``x`` (normals ``n``) towards light points at ``dist`` along
    ``wi`` (inf: a light at infinity).  Only ``live`` lanes are traced.  Returns (visible, rays)."""
    lanes = x.shape[0]
    o, d, t_max = shadow_ray(scene, x, n, wi, dist)
    blocked = _occluded(accel, o, d, jnp.zeros(lanes), jnp.where(live, t_max, 0.0))
    return ~blocked, _count(live)


def closest(accel, scene, x, n, wi, live) -> tuple[Hit, jax.Array]:
    """Closest hits of rays leaving surface points ``x`` (normals ``n``) along ``wi``.  Only ``live``
    lanes are traced (the others miss).  Returns (Hit, rays)."""
    lanes = x.shape[0]
    o = offset_origin(scene, x, n, wi)
    h = _closest_hit(accel, o, wi, jnp.zeros(lanes), jnp.where(live, jnp.inf, 0.0))
    return h, _count(live)


def camera(accel, o, d) -> tuple[Hit, jax.Array]:
    """Closest hits of camera rays (origins ``o``, directions ``d``; every lane traced).  Returns
    (Hit, rays)."""
    lanes = o.shape[0]
    h = _closest_hit(accel, o, d, jnp.zeros(lanes), jnp.full(lanes, jnp.inf))
    return h, jnp.int32(lanes)


@pytree_dataclass
class VisAnswer:
    value: jax.Array  # (N,) f32 the visibility the estimator multiplies by (V, or the cache's V̂)
    visible: jax.Array  # (N,) bool binary answer (traced V, or the trusted verdict where skipped)
    rays: jax.Array  # () int32 shadow rays traced
    counters: object  # pipeline.Counters: shadow_rays and the cache's vc_* query counters
    rec: object = None  # viscache.table.Records (None: no cache)
    query: object = None  # viscache.query.Query (None: no cache)


def shadowed(ans: VisAnswer, F, live):
    """``F`` (N, C) times the answer's visibility on ``live`` lanes, 0 elsewhere.  Lanes the cache does not
    trust get exactly ``where(V, F, 0)`` (selection, never arithmetic: a cache that trusts nothing is bit
    for bit no cache); trusted lanes get ``F * V̂``."""
    plain = jnp.where((live & ans.visible)[:, None], F, 0.0)
    if ans.query is None:
        return plain
    return jnp.where((live & ans.query.trusted)[:, None], F * ans.value[:, None], plain)


def shadow_cached(qr, stage: str, vertex: int, accel, scene, x, n, light, wi, dist, live) -> VisAnswer:
    """A shadow query (``stage`` in nee / candidate / final / bias, path vertex ``vertex``) that the
    visibility cache ``qr`` (a ``viscache.query.Querier`` or None) may answer without tracing.  Only the
    lanes the cache decides to trace are traced; ``rays`` counts them."""
    from .pipeline import Counters

    if qr is None or not qr.vc.answers(stage):
        vis, rays = shadow(accel, scene, x, n, wi, dist, live)
        return VisAnswer(value=vis.astype(jnp.float32), visible=vis, rays=rays,
                         counters=Counters.zeros().set(shadow_rays=rays))
    from .viscache import query as vq

    # qr.active false (pt.cache_depth): every live lane traces, none is a cache query or records
    asked = live if qr.active is None else live & qr.active
    qy = vq.ask(qr, stage, vertex, scene, x, n, light, wi, dist, asked)
    traced = qy.traced if qr.active is None else qy.traced | (live & ~asked)
    vis, rays = shadow(accel, scene, x, n, wi, dist, traced)
    value = vq.estimate(qr, qy, vis, stage)
    visible = jnp.where(traced | ~live, vis, qy.vis)  # skipped lanes are trusted: their verdict
    skipped = live & ~traced
    c = Counters.zeros().set(shadow_rays=rays, vc_queries=jnp.sum(asked), vc_traced=jnp.sum(qy.traced),
                             vc_skip_vis=jnp.sum(skipped & qy.vis), vc_skip_occ=jnp.sum(skipped & ~qy.vis),
                             vc_probes=jnp.sum(qy.trusted & qy.traced))
    rec = vq.record(qr, qy, vis & qy.traced)
    return VisAnswer(value=value, visible=visible, rays=rays, counters=c, rec=rec, query=qy)


__all__ = ["VisAnswer", "camera", "closest", "shadow", "shadow_cached", "shadowed"]
