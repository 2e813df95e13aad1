"""Warps, discrete sampling and numeric helpers (pure functions of explicit uniforms ``u``).

Every warp comes with its density: ``sample_x(u) -> value`` and ``x_pdf(...) -> pdf`` (pbrt's triple).
Densities are per unit solid angle unless the name says otherwise.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

INV_PI = 1.0 / jnp.pi
INV_4PI = 1.0 / (4.0 * jnp.pi)
ONE_MINUS_EPS = 1.0 - 2.0**-24  # largest float32 below 1


def safe_div(a, b):
    """a / b, and 0 where b == 0 (both branches finite: the 'double where')."""
    ok = b != 0
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def dot(a, b):
    """Batched dot product over the last axis (spelled out: cheaper than a tiny reduction)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross(a, b):
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def normalize(v):
    n2 = dot(v, v)
    inv = jax.lax.rsqrt(jnp.where(n2 > 0, n2, 1.0))
    return v * jnp.where(n2 > 0, inv, 0.0)[..., None]


def luminance(rgb):
    """Rec.709 luminance (RTXDI_Luminance)."""
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


def onb(n):
    """Orthonormal basis (t, b) around unit n (Duff et al. 2017, branchless)."""
    s = jnp.where(n[..., 2] >= 0, 1.0, -1.0)
    a = -1.0 / (s + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    t = jnp.stack([1.0 + s * n[..., 0] ** 2 * a, s * b, -s * n[..., 0]], axis=-1)
    bb = jnp.stack([b, s + n[..., 1] ** 2 * a, -n[..., 1]], axis=-1)
    return t, bb


def to_world(local, n):
    t, b = onb(n)
    return local[..., 0:1] * t + local[..., 1:2] * b + local[..., 2:3] * n


def sample_cosine_hemisphere(u):
    """Cosine-weighted direction around +z (local frame); pdf = cos(theta)/pi."""
    r = jnp.sqrt(u[..., 0])
    phi = 2.0 * jnp.pi * u[..., 1]
    z = jnp.sqrt(jnp.maximum(0.0, 1.0 - u[..., 0]))
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], axis=-1)


def sample_disk(u):
    """Uniform point (x, y, 0) on the unit disk (polar map: r = sqrt(u_0)); area density 1/pi."""
    r = jnp.sqrt(u[..., 0])
    phi = 2.0 * jnp.pi * u[..., 1]
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), jnp.zeros_like(r)], axis=-1)


def cosine_hemisphere_pdf(cos_theta):
    return jnp.maximum(cos_theta, 0.0) * INV_PI


def sample_uniform_sphere(u):
    """Uniform direction on the unit sphere; pdf = 1/(4 pi)."""
    z = 1.0 - 2.0 * u[..., 0]
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * jnp.pi * u[..., 1]
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], axis=-1)


def sample_uniform_cone(u, cos_max):
    """Uniform direction in the cone of half-angle acos(cos_max) around +z; pdf = 1/(2 pi (1-cos_max))."""
    z = 1.0 - u[..., 0] * (1.0 - cos_max)
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * jnp.pi * u[..., 1]
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], axis=-1)


def uniform_cone_pdf(cos_max):
    return safe_div(1.0, 2.0 * jnp.pi * (1.0 - cos_max))


def sample_triangle(u):
    """Uniform barycentrics (b1, b2) on a triangle (sqrt warp); area density 1/A."""
    su = jnp.sqrt(u[..., 0])
    return su * (1.0 - u[..., 1]), su * u[..., 1]


def power_heuristic(pa, pb):
    """Veach's power heuristic (beta = 2) weight of technique a."""
    a2, b2 = pa * pa, pb * pb
    return safe_div(a2, a2 + b2)


def sample_discrete_cdf(cdf, u):
    """Index i with P(i) = cdf[i] - cdf[i-1] for a normalised, non-decreasing cdf (last entry 1)."""
    n = cdf.shape[0]
    i = jnp.searchsorted(cdf, u, side="right")
    return jnp.clip(i, 0, n - 1).astype(jnp.int32)
