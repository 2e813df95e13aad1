"""Points on lights: ``(light index, uv) -> LiSample`` given the receiver, and the matching densities.

A light sample is the pair (l, uv) (RTXDI's primary-sample convention, restir_reference.md §0): the
light's own routine maps uv to a point or direction *given the receiver x*, and its solid-angle pdf is
always evaluated at the receiver that uses it.

| light type        | uv -> sample                       | pdf (solid angle at x)           | delta |
|-------------------|------------------------------------|----------------------------------|-------|
| emissive triangle | uniform by area (sqrt warp)        | r^2 / (cos_l * A)                | no    |
| point             | fixed position, L = I / r^2        | 1                                | yes   |
| sun               | uniform in its cone                | 1 / (2 pi (1 - cos_max))         | no    |
| environment       | uniform sphere (constant/gradient) | 1 / (4 pi)                       | no    |
| environment map   | texel ~ lum sin(theta), jittered   | P(texel) H W / (2 pi^2 sin t)    | no    |

Only the light types a scene has are traced (static ``SceneFeatures``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ..sampling import (INV_4PI, dot, normalize, safe_div, sample_triangle, sample_uniform_cone,
                        sample_uniform_sphere, to_world, uniform_cone_pdf)
from ..types import pytree_dataclass


@pytree_dataclass
class LiSample:
    """Incident radiance sample at x from one light. All fields (N,...) ."""

    L: jax.Array  # (N, 3) radiance arriving along wi (point lights: I / r^2)
    wi: jax.Array  # (N, 3) unit direction from x towards the light
    dist: jax.Array  # (N,) distance to the light point (inf for sun / environment)
    pdf: jax.Array  # (N,) solid-angle pdf of wi given (l, x); 1 for delta lights
    delta: jax.Array  # (N,) bool: point light (cannot be hit by BSDF rays)
    valid: jax.Array  # (N,) bool: pdf > 0 and the light faces x


def _env_texel(scene, w):
    """Equirect texel (row, col) and in-texel fractions of unit direction w (+y up, row 0 at the top)."""
    h, wd = scene.env_map.shape[:2]
    theta = jnp.arccos(jnp.clip(w[..., 1], -1.0, 1.0))
    phi = jnp.mod(jnp.arctan2(w[..., 2], w[..., 0]), 2.0 * jnp.pi)
    fv = theta / jnp.pi * h
    fu = phi / (2.0 * jnp.pi) * wd
    row = jnp.clip(jnp.floor(fv).astype(jnp.int32), 0, h - 1)
    col = jnp.clip(jnp.floor(fu).astype(jnp.int32), 0, wd - 1)
    return row, col, jnp.clip(fv - row, 0.0, 1.0), jnp.clip(fu - col, 0.0, 1.0), theta


def env_sample(scene, uv):
    """Direction from the primary sample uv and its solid-angle pdf (uniform sphere, or the map's IS)."""
    if scene.features.env_kind != "map":
        return sample_uniform_sphere(uv), jnp.full(uv.shape[:-1], INV_4PI)
    h, wd = scene.env_map.shape[:2]
    k = jnp.clip(jnp.searchsorted(scene.env_cdf, uv[:, 0], side="right"), 0, h * wd - 1).astype(jnp.int32)
    lo = jnp.where(k > 0, scene.env_cdf[jnp.maximum(k - 1, 0)], 0.0)
    p = scene.env_pmf[k]
    fv = jnp.clip(safe_div(uv[:, 0] - lo, p), 0.0, 1.0 - 2.0**-24)
    theta = jnp.pi * ((k // wd).astype(jnp.float32) + fv) / h
    phi = 2.0 * jnp.pi * ((k % wd).astype(jnp.float32) + uv[:, 1]) / wd
    st = jnp.sin(theta)
    w = jnp.stack([st * jnp.cos(phi), jnp.cos(theta), st * jnp.sin(phi)], -1)
    return w, safe_div(p * h * wd, 2.0 * jnp.pi**2 * st)


def env_pdf(scene, w):
    """Solid-angle pdf of ``env_sample`` producing direction w."""
    if scene.features.env_kind != "map":
        return jnp.full(w.shape[:-1], INV_4PI)
    h, wd = scene.env_map.shape[:2]
    row, col, _, _, theta = _env_texel(scene, w)
    return safe_div(scene.env_pmf[row * wd + col] * h * wd, 2.0 * jnp.pi**2 * jnp.sin(theta))


def env_uv_of_direction(scene, w):
    """Inverse of ``env_sample``: the primary sample that produces direction w."""
    if scene.features.env_kind != "map":
        u0 = jnp.clip(0.5 * (1.0 - w[:, 2]), 0.0, 1.0 - 2.0**-24)
        u1 = jnp.mod(jnp.arctan2(w[:, 1], w[:, 0]) / (2.0 * jnp.pi), 1.0)
        return jnp.stack([u0, jnp.clip(u1, 0.0, 1.0 - 2.0**-24)], -1)
    wd = scene.env_map.shape[1]
    row, col, fv, fu, _ = _env_texel(scene, w)
    k = row * wd + col
    lo = jnp.where(k > 0, scene.env_cdf[jnp.maximum(k - 1, 0)], 0.0)
    u0 = jnp.clip(lo + fv * scene.env_pmf[k], 0.0, 1.0 - 2.0**-24)
    return jnp.stack([u0, jnp.clip(fu, 0.0, 1.0 - 2.0**-24)], -1)


def env_radiance(scene, w):
    """Sky radiance along unit direction w (constant, zenith/horizon/ground gradient, or map; +y up)."""
    f = scene.features
    if not f.has_env:
        return jnp.zeros(w.shape, jnp.float32)
    if f.env_kind == "map":
        row, col, _, _, _ = _env_texel(scene, w)
        return scene.env_map[row, col]
    if f.env_kind == "constant":
        return jnp.broadcast_to(scene.env_zenith, w.shape)
    y = w[..., 1:2]
    sky = scene.env_horizon + (scene.env_zenith - scene.env_horizon) * jnp.clip(y, 0.0, 1.0)
    return jnp.where(y >= 0, sky, scene.env_ground)


def sun_radiance_along(scene, w):
    """Sun radiance seen along w (inside its cone), for camera rays."""
    if not scene.features.has_sun:
        return jnp.zeros(w.shape, jnp.float32)
    inside = dot(w, scene.sun_dir) >= scene.sun_cos_max
    return jnp.where(inside[..., None], scene.sun_radiance, 0.0)


def emitted(scene, tri, wo_dot_n):
    """Radiance leaving emissive triangle ``tri`` towards a viewer with dot(n_geo, w_to_viewer) given."""
    f = scene.features
    if f.n_emissive == 0:
        return jnp.zeros(tri.shape + (3,), jnp.float32)
    li = scene.tri_light[jnp.clip(tri, 0, f.n_tris - 1)]
    is_emit = (tri >= 0) & (li >= 0)
    lic = jnp.clip(li, 0, f.n_emissive - 1)
    facing = (wo_dot_n > 0) | (scene.light_two_sided[lic] > 0)
    return jnp.where((is_emit & facing)[..., None], scene.light_radiance[lic], 0.0)


def triangle_light_pdf(scene, li, dist, cos_l):
    """Solid-angle pdf at the receiver of area-uniform sampling on emissive triangle ``li``."""
    a = scene.tri_area[scene.light_tri[jnp.clip(li, 0, scene.features.n_emissive - 1)]]
    return safe_div(dist * dist, jnp.abs(cos_l) * a)


LIGHT_TYPES = ("triangle", "point", "sun", "env")


def sample_li(scene, index, x, uv, types=LIGHT_TYPES) -> LiSample:
    """Map the light sample (index, uv) to incident radiance at receiver points x. Shapes (N,), (N,3), (N,2).

    ``types``: the light types ``index`` can belong to (a static subset; a caller that knows its stream
    draws only local lights, say, skips the other branches).  Indices of other types are invalid.
    """
    f = scene.features
    n_rays = x.shape[0]
    L = jnp.zeros((n_rays, 3), jnp.float32)
    wi = jnp.zeros((n_rays, 3), jnp.float32).at[:, 1].set(1.0)
    dist = jnp.full((n_rays,), jnp.inf, jnp.float32)
    pdf = jnp.zeros((n_rays,), jnp.float32)
    delta = jnp.zeros((n_rays,), bool)
    valid = jnp.zeros((n_rays,), bool)

    def put(mask, L_, wi_, dist_, pdf_, delta_, valid_):
        m3 = mask[:, None]
        return (jnp.where(m3, L_, L), jnp.where(m3, wi_, wi), jnp.where(mask, dist_, dist),
                jnp.where(mask, pdf_, pdf), jnp.where(mask, delta_, delta), jnp.where(mask, valid_, valid))

    if f.n_emissive > 0 and "triangle" in types:
        li = jnp.clip(index, 0, f.n_emissive - 1)
        tri = scene.light_tri[li]
        v = scene.tri_verts[tri]
        b1, b2 = sample_triangle(uv)
        p = v[:, 0] + b1[:, None] * (v[:, 1] - v[:, 0]) + b2[:, None] * (v[:, 2] - v[:, 0])
        d = p - x
        r = jnp.sqrt(dot(d, d))
        w = normalize(d)
        cos_l = -dot(scene.tri_normal[tri], w)
        two = scene.light_two_sided[li] > 0
        ok = ((cos_l > 0) | (two & (cos_l < 0))) & (r > 0)
        pdf_t = triangle_light_pdf(scene, li, r, cos_l)
        ok = ok & (pdf_t > 0) & jnp.isfinite(pdf_t)
        m = index < f.n_emissive
        L, wi, dist, pdf, delta, valid = put(m, scene.light_radiance[li], w, r, pdf_t, False, ok)

    if f.n_points > 0 and "point" in types:
        pi_ = jnp.clip(index - f.n_emissive, 0, f.n_points - 1)
        d = scene.point_pos[pi_] - x
        r2 = dot(d, d)
        r = jnp.sqrt(r2)
        Lp = scene.point_intensity[pi_] * safe_div(1.0, r2)[:, None]
        m = (index >= f.n_emissive) & (index < f.n_local)
        L, wi, dist, pdf, delta, valid = put(m, Lp, normalize(d), r, 1.0, True, r2 > 0)

    if f.has_sun and "sun" in types:
        local = sample_uniform_cone(uv, scene.sun_cos_max)
        w = to_world(local, jnp.broadcast_to(scene.sun_dir, x.shape))
        pdf_s = uniform_cone_pdf(scene.sun_cos_max)
        is_delta = pdf_s <= 0  # zero angular radius: a directional light
        m = index == f.sun_index
        L, wi, dist, pdf, delta, valid = put(
            m, jnp.broadcast_to(scene.sun_radiance, x.shape), w, jnp.inf,
            jnp.where(is_delta, 1.0, pdf_s), is_delta, True)

    if f.has_env and "env" in types:
        w, pdf_e = env_sample(scene, uv)
        m = index == f.env_index
        L, wi, dist, pdf, delta, valid = put(m, env_radiance(scene, w), w, jnp.inf, pdf_e, False, pdf_e > 0)

    valid = valid & (index >= 0) & (index < f.n_lights)
    return LiSample(L=L, wi=wi, dist=dist, pdf=jnp.where(valid, pdf, 0.0), delta=delta, valid=valid)
