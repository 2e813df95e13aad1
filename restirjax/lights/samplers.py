"""Emissive light samplers: a discrete distribution over the scene's light index space.

Contract (pbrt's ``LightSampler``): ``sample_light(kind, scene, x, n, u) -> (index, pmf)`` and the
partner ``light_pmf(kind, scene, x, n, index) -> pmf`` with the same conditioning.  ``x, n`` (the
shading point and normal, ``(N, 3)``) are ignored by the context-free samplers ``uniform`` and
``power`` and used by shading-point-conditional ones.  ``u: (N,)`` uniforms in [0, 1).

| kind       | P(l)                                          | cost           |
|------------|-----------------------------------------------|----------------|
| uniform    | 1 / n_lights                                  | O(1)           |
| power      | Phi_l / sum Phi (CDF search)                  | O(log N)       |
| pdf_mipmap | Phi_l / sum Phi (RTXDI 4-ary pdf-mipmap descent) | O(log4 N)   |
| light_bvh  | shading-point conditional (Moreau 2019)       | O(depth)       |

``pdf_mipmap`` and ``light_bvh`` need host-built structures: ``prepare_scene(scene, kind)`` attaches
them (built once per scene content and cached).  Power falls back to uniform if every light has zero
power.  A zero-power light has pmf 0 under ``power``/``pdf_mipmap``; it emits nothing, so estimators
stay unbiased.  ``light_bvh`` gives pmf 0 to lights that cannot reach (x, n) (importance bound 0).
"""
from __future__ import annotations


import jax.numpy as jnp
import numpy as np

from ..sampling import sample_discrete_cdf
from . import light_bvh, pdf_mipmap

SAMPLERS = ("uniform", "power", "light_bvh", "pdf_mipmap")
_CACHE: dict = {}


def prepare_scene(scene, kind: str):
    """Return ``scene`` with the structure sampler ``kind`` needs attached (cached per scene content)."""
    check_sampler(kind)
    if kind == "light_bvh" and scene.light_bvh is None:
        key = ("light_bvh", scene.content_hash, scene.features)
        if key not in _CACHE:
            _CACHE[key] = light_bvh.build_for_scene(scene)
        return scene.replace(light_bvh=_CACHE[key])
    if kind == "pdf_mipmap" and scene.light_mipmap is None:
        key = ("pdf_mipmap", scene.content_hash, scene.features)
        if key not in _CACHE:
            pw = np.asarray(scene.light_power)
            _CACHE[key] = (pdf_mipmap.build_pdf_mipmap(pw),
                           pdf_mipmap.build_pdf_mipmap(pw[: scene.features.n_local]))
        return scene.replace(light_mipmap=_CACHE[key])
    return scene


def _structure(scene, kind):
    s = scene.light_bvh if kind == "light_bvh" else scene.light_mipmap
    if s is None:
        raise ValueError(f"sampler={kind!r} needs prepare_scene(scene, {kind!r}) before tracing")
    return s


def check_sampler(kind: str) -> None:
    if kind not in SAMPLERS:
        raise ValueError(f"sampler={kind!r} is not one of {SAMPLERS}")


def _power_weights(scene, nl):
    p = jnp.maximum(scene.light_power[:nl], 0.0)
    total = jnp.sum(p)
    w = jnp.where(total > 0, p / jnp.where(total > 0, total, 1.0), 1.0 / nl)
    return w


def n_domain(scene, local_only: bool) -> int:
    """Size of the sampled index range: all lights, or the local ones ([0, n_local))."""
    return scene.features.n_local if local_only else scene.features.n_lights


def sample_light(kind: str, scene, x, n, u, local_only: bool = False):
    """Draw a light index for each of N shading points. Returns ``(index int32 (N,), pmf (N,))``.

    ``local_only`` restricts the distribution to the local lights (emissive triangles and points),
    as RTXDI's local-light candidates; infinite lights then have pmf 0.
    """
    check_sampler(kind)
    nl = n_domain(scene, local_only)
    if nl == 0:
        z = jnp.zeros(u.shape, jnp.int32)
        return z, jnp.zeros(u.shape, jnp.float32)
    if kind == "uniform":
        idx = jnp.minimum((u * nl).astype(jnp.int32), nl - 1)
        return idx, jnp.full(u.shape, 1.0 / nl, jnp.float32)
    if kind == "light_bvh":
        return light_bvh.sample(_structure(scene, kind), x, n, u, local_only=local_only)
    if kind == "pdf_mipmap":
        return pdf_mipmap.sample(_structure(scene, kind)[int(local_only)], u)
    w = _power_weights(scene, nl)
    cdf = jnp.cumsum(w)
    cdf = cdf / cdf[-1]
    idx = sample_discrete_cdf(cdf, u)
    return idx, w[idx]


def light_pmf(kind: str, scene, x, n, index, local_only: bool = False):
    """Probability that ``sample_light`` returns ``index`` at the shading point (x, n)."""
    check_sampler(kind)
    nl = n_domain(scene, local_only)
    if nl == 0:
        return jnp.zeros(jnp.shape(index), jnp.float32)
    valid = (index >= 0) & (index < nl)
    if kind == "uniform":
        return jnp.where(valid, 1.0 / nl, 0.0)
    if kind == "light_bvh":
        return light_bvh.pmf(_structure(scene, kind), x, n, index, local_only=local_only)
    if kind == "pdf_mipmap":
        return pdf_mipmap.pmf(_structure(scene, kind)[int(local_only)], index)
    w = _power_weights(scene, nl)
    return jnp.where(valid, w[jnp.clip(index, 0, nl - 1)], 0.0)


__all__ = ["SAMPLERS", "check_sampler", "light_pmf", "n_domain", "prepare_scene", "sample_light"]
