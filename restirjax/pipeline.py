"""The typed frame pipeline: what a frame's passes read, build and count.

A frame is an ordered tuple of *stages* (``render.passes(cfg)``); every stage has the one signature

    stage(cfg: RenderConfig, fin: FrameIn, v: FrameVars) -> FrameVars

``FrameIn`` holds what is fixed for the whole frame (scene, accel, the previous frame's ``FrameState``,
the traced ``Params``, the frame index); ``FrameVars`` is what the stages build up in order (camera,
G-buffer, surfaces, the pixel reservoirs, radiance, the next ``FrameState``, the ``Counters``).  The
pass order of each integrator is written once (``render.passes``), and both the fused ``frame`` and
``bench.restir``'s per-stage timing iterate it.

Sizes are ``Screen(width, height)`` (always in that order); counters are int32 scalars in a typed
pytree (no dict bags), added with ``Counters.add``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from .types import pytree_dataclass


@dataclasses.dataclass(frozen=True)
class Screen:
    """The image size, static: (width, height) in that order everywhere."""

    width: int
    height: int

    @property
    def n(self) -> int:
        return self.width * self.height


@pytree_dataclass
class Counters:
    """Per-frame counters (int32 scalars)."""

    shaded: jax.Array  # pixels whose camera ray hit geometry
    shadow_rays: jax.Array  # shadow rays traced
    vis_queries: jax.Array  # visibility queries the estimator would issue with no early-out / cache
    bsdf_rays: jax.Array  # BSDF (closest-hit) rays traced besides the camera rays
    pool_collisions: jax.Array  # restir_3d pool writers dropped because another cell owns their bucket
    cv_records: jax.Array  # pt.cv.mode != off: R̂ records offered to the radiance cells' update
    cv_drops: jax.Array  # of those, dropped: their bucket is owned by another cell
    rpt_shifts: jax.Array  # restir_pt: shifts attempted on a valid base sample and an offset with a primary hit
    rpt_shift_fails: jax.Array  # of those, failed (F' = 0: invalid, not invertible, occluded or no contribution)
    rpt_rc_shifts: jax.Array  # of the attempted, those whose base path has a reconnection vertex (k_rc >= 2)
    # the visibility cache (viscache.md §1.8; all 0 without it)
    vc_queries: jax.Array  # cache-eligible live queries
    vc_traced: jax.Array  # of those, traced
    vc_skip_vis: jax.Array  # skipped as visible
    vc_skip_occ: jax.Array  # skipped as occluded
    vc_probes: jax.Array  # traced at trusted keys (skip: probe_rate; cv_rr: the roulette's survivors)
    vc_obs: jax.Array  # lanes that carried an observation into the update
    vc_collisions: jax.Array  # observations dropped: no slot in their key's probe window
    vc_claims: jax.Array  # slots claimed by new keys
    vc_halvings: jax.Array  # keys halved by the accelerated decay on disagreement
    vc_live_keys: jax.Array  # occupied slots after the update
    vc_flips: jax.Array  # keys whose trust changed (diagnostics)

    @staticmethod
    def zeros() -> "Counters":
        z = jnp.int32(0)
        return Counters(**{f.name: z for f in dataclasses.fields(Counters)})

    def __add__(self, other: "Counters") -> "Counters":
        return jax.tree.map(lambda a, b: a + b, self, other)

    def add(self, **kw) -> "Counters":
        """These counters plus the named increments (``c.add(shadow_rays=n)``)."""
        return self.replace(**{k: getattr(self, k) + jnp.asarray(v, jnp.int32) for k, v in kw.items()})

    def set(self, **kw) -> "Counters":
        return self.replace(**{k: jnp.asarray(v, jnp.int32) for k, v in kw.items()})


@pytree_dataclass
class FrameState:
    """What persists from one frame to the next (``None``: the integrator keeps none of it).

    ``res``/``surf``: last frame's pixel reservoirs and their surfaces (temporal reuse);
    ``has_prev``: whether they exist; ``pool``: the cell pool; ``keys``: restir_3d's hash-grid keys;
    ``viscache``: the visibility cache's table; ``cv``: pt's radiance cells; ``vc_aov``: its diagnostics AOVs of the frame
    (``viscache.stage.Aov``; outputs only, never read by the next frame)."""

    res: Any = None
    surf: Any = None
    has_prev: Any = None
    pool: Any = None
    keys: Any = None
    viscache: Any = None
    vc_aov: Any = None
    cv: Any = None  # pt's radiance cells (``integrators/cv.py``; pt.cv.mode != off)
    rpt: Any = None  # restir_pt: (path reservoirs, primary hits) of the previous frame (``integrators/restir_pt.py``)


@pytree_dataclass
class FrameIn:
    """A frame's inputs, the same for all its stages."""

    scene: Any
    accel: Any
    state: FrameState  # the previous frame's state
    params: Any  # render.Params (traced)
    frame: jax.Array  # () uint32 frame index


@pytree_dataclass
class FrameVars:
    """What the stages build, in order (``None`` until a stage sets it)."""

    counters: Counters
    next: FrameState  # the state this frame returns
    cam: Any = None  # the camera of this frame
    g: Any = None  # GBuffer of the primary hits
    s: Any = None  # restir.bridge.Surface of the primary hits
    r: Any = None  # pixel reservoirs (ReSTIR)
    L: Any = None  # (N, 3) radiance
    vc: tuple = ()  # viscache lane records of the stages so far (the update after the last stage eats them)
    vc_aov: Any = None  # viscache diagnostics AOVs of the primary nee/final queries
    pt_vertex: Any = None  # pt's per-bounce counter table (integrators/pt.py VERTEX_FIELDS; None otherwise)

    @staticmethod
    def start(state: FrameState) -> "FrameVars":
        return FrameVars(counters=Counters.zeros(), next=state)


Stage = Callable[[Any, FrameIn, FrameVars], FrameVars]


def run_stages(stages, cfg, fin: FrameIn, v: FrameVars) -> FrameVars:
    """Apply ``stages`` (``((name, stage), ...)``) in order."""
    for _name, stage in stages:
        v = stage(cfg, fin, v)
    return v


__all__ = ["Screen", "Counters", "FrameState", "FrameIn", "FrameVars", "Stage", "run_stages"]
