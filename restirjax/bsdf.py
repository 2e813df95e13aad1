"""Surface BSDF: Lambertian, plus a GGX lobe compiled only for scenes with glossy materials.

``f = (1 - s) * albedo / pi + s * D G F / (4 cos_i cos_o)`` with ``s = mat_specular`` in [0, 1],
GGX (Trowbridge-Reitz) D with alpha = ``mat_roughness``, separable Smith G, Schlick F (F0 = 0.04).
Sampling picks the GGX lobe with probability ``s`` (visible-normal-free D·cos sampling), else the
cosine lobe; ``bsdf_pdf`` is the mixture density per unit solid angle.  Directions are unit vectors
in world space; ``n`` is the shading normal facing the viewer (``dot(n, wo) > 0``).
"""
from __future__ import annotations

import jax.numpy as jnp

from .sampling import (INV_PI, dot, normalize, safe_div, sample_cosine_hemisphere, to_world)

F0_DIELECTRIC = 0.04


def _ggx_d(cos_h, alpha):
    a2 = alpha * alpha
    c2 = cos_h * cos_h
    den = c2 * (a2 - 1.0) + 1.0
    return jnp.where(cos_h > 0, a2 / (jnp.pi * den * den), 0.0)


def _smith_g1(cos_v, alpha):
    a2 = alpha * alpha
    c = jnp.maximum(cos_v, 0.0)
    return safe_div(2.0 * c, c + jnp.sqrt(a2 + (1.0 - a2) * c * c))


def bsdf_eval(scene, mat, n, wo, wi):
    """f(wo, wi) (RGB, (N, 3)); zero below the surface. Does not include the cosine."""
    cos_i = dot(n, wi)
    cos_o = dot(n, wo)
    up = (cos_i > 0) & (cos_o > 0)
    albedo = scene.mat_albedo[mat]
    if not scene.features.has_glossy:
        return jnp.where(up[:, None], albedo * INV_PI, 0.0)
    s = scene.mat_specular[mat][:, None]
    alpha = scene.mat_roughness[mat]
    h = normalize(wi + wo)
    cos_h = dot(n, h)
    # Written symmetric in (wo, wi), so f(wo, wi) == f(wi, wo) bit for bit (reciprocity, T7): Schlick's
    # cos(wo, h) = cos(wi, h) in exact arithmetic, here their mean; the products are grouped per pair.
    cos_d = 0.5 * (dot(wo, h) + dot(wi, h))
    f_schlick = F0_DIELECTRIC + (1.0 - F0_DIELECTRIC) * (1.0 - jnp.clip(cos_d, 0.0, 1.0)) ** 5
    spec = _ggx_d(cos_h, alpha) * (_smith_g1(cos_i, alpha) * _smith_g1(cos_o, alpha)) * f_schlick
    spec = safe_div(spec, 4.0 * (cos_i * cos_o))
    f = (1.0 - s) * albedo * INV_PI + s * spec[:, None]
    return jnp.where(up[:, None], f, 0.0)


def bsdf_pdf(scene, mat, n, wo, wi):
    """Solid-angle density of ``bsdf_sample`` producing wi."""
    cos_i = dot(n, wi)
    pd = jnp.where(cos_i > 0, cos_i * INV_PI, 0.0)
    if not scene.features.has_glossy:
        return pd
    s = scene.mat_specular[mat]
    alpha = scene.mat_roughness[mat]
    h = normalize(wi + wo)
    cos_h = dot(n, h)
    ps = safe_div(_ggx_d(cos_h, alpha) * cos_h, 4.0 * jnp.abs(dot(wo, h)))
    ps = jnp.where((cos_i > 0) & (dot(n, wo) > 0), ps, 0.0)
    return (1.0 - s) * pd + s * ps


def bsdf_sample(scene, mat, n, wo, u):
    """Sample wi from the BSDF. ``u: (N, 3)`` (the third number picks the lobe). Returns (wi, pdf)."""
    wd = to_world(sample_cosine_hemisphere(u[:, :2]), n)
    if not scene.features.has_glossy:
        return wd, jnp.maximum(dot(n, wd), 0.0) * INV_PI
    s = scene.mat_specular[mat]
    alpha = scene.mat_roughness[mat]
    tan2 = alpha * alpha * u[:, 0] / jnp.maximum(1.0 - u[:, 0], 1e-7)
    cos_t = 1.0 / jnp.sqrt(1.0 + tan2)
    sin_t = jnp.sqrt(jnp.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * jnp.pi * u[:, 1]
    h = to_world(jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t], -1), n)
    ws = 2.0 * dot(wo, h)[:, None] * h - wo
    wi = jnp.where((u[:, 2] < s)[:, None], ws, wd)
    return wi, bsdf_pdf(scene, mat, n, wo, wi)
