"""Low-level ray geometry shared by every integrator: ray origins off a surface and shadow-ray extents.

This module sits below ``rayquery``, ``integrators`` and ``restir`` (it imports only ``sampling``), so
the integrators and the ReSTIR modules build their rays from one definition without importing each
other.
"""
from __future__ import annotations

import jax.numpy as jnp

from .sampling import dot


def offset_origin(scene, x, n, w):
    """Ray origin pushed off the surface along the side of n that w leaves from."""
    s = jnp.where(dot(n, w) >= 0, 1.0, -1.0)[:, None]
    return x + s * n * scene.eps


def shadow_t_max(scene, dist):
    """End of a shadow ray from an offset origin to a light point at ``dist`` (inf stays inf).

    The origin sits ``eps`` off the surface, so the light is ``dist - eps*cos`` away; stopping at
    ``(dist - eps)(1 - 1e-4)`` never reaches the light's own surface.
    """
    return jnp.where(jnp.isfinite(dist), jnp.maximum(dist - scene.eps, 0.0) * (1.0 - 1e-4), jnp.inf)


__all__ = ["offset_origin", "shadow_t_max"]
