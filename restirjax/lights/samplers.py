"""Emissive light samplers: a discrete distribution over the scene's light index space.

Contract (pbrt's ``LightSampler``): ``sample_light(kind, scene, x, n, u) -> (index, pmf)`` and the
partner ``light_pmf(kind, scene, x, n, index) -> pmf`` with the same conditioning.  ``x, n`` (the
shading point and normal, ``(N, 3)``) are ignored by the context-free samplers ``uniform`` and
``power`` and used by shading-point-conditional ones.  ``u: (N,)`` uniforms in [0, 1).

| kind      | P(l)                         | cost        |
|-----------|------------------------------|-------------|
| uniform   | 1 / n_lights                 | O(1)        |
| power     | Phi_l / sum Phi (CDF search) | O(log N)    |

Power falls back to uniform if every light has zero power.  A zero-power light has pmf 0 under
``power``; it emits nothing, so the estimator stays unbiased.
"""
from __future__ import annotations


import jax.numpy as jnp

from ..sampling import sample_discrete_cdf

SAMPLERS = ("uniform", "power")


def check_sampler(kind: str) -> None:
    if kind not in SAMPLERS:
        raise ValueError(f"sampler={kind!r} is not one of {SAMPLERS}")


def _power_weights(scene):
    p = jnp.maximum(scene.light_power, 0.0)
    total = jnp.sum(p)
    n = scene.features.n_lights
    w = jnp.where(total > 0, p / jnp.where(total > 0, total, 1.0), 1.0 / n)
    return w


def sample_light(kind: str, scene, x, n, u):
    """Draw a light index for each of N shading points. Returns ``(index int32 (N,), pmf (N,))``."""
    check_sampler(kind)
    nl = scene.features.n_lights
    if nl == 0:
        z = jnp.zeros(u.shape, jnp.int32)
        return z, jnp.zeros(u.shape, jnp.float32)
    if kind == "uniform":
        idx = jnp.minimum((u * nl).astype(jnp.int32), nl - 1)
        return idx, jnp.full(u.shape, 1.0 / nl, jnp.float32)
    w = _power_weights(scene)
    cdf = jnp.cumsum(w)
    cdf = cdf / cdf[-1]
    idx = sample_discrete_cdf(cdf, u)
    return idx, w[idx]


def light_pmf(kind: str, scene, x, n, index):
    """Probability that ``sample_light`` returns ``index`` at the shading point (x, n)."""
    check_sampler(kind)
    nl = scene.features.n_lights
    if nl == 0:
        return jnp.zeros(jnp.shape(index), jnp.float32)
    valid = (index >= 0) & (index < nl)
    if kind == "uniform":
        return jnp.where(valid, 1.0 / nl, 0.0)
    w = _power_weights(scene)
    return jnp.where(valid, w[jnp.clip(index, 0, nl - 1)], 0.0)


__all__ = ["SAMPLERS", "check_sampler", "sample_light", "light_pmf"]
