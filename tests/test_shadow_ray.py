"""``geometry.shadow_ray``: a shadow ray from a surface to a point on a small, near light does not hit the light's
own surface before t_max, at any angle.  Deterministic (no statistics): every lane must be visible.

The positive control is the ray the project traced until session 14 (origin offset, direction from the un-offset
point, t_max from the un-offset distance): in the same configuration it is blocked on 98.7 % of the lanes (measured), so
the check can fail.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from restirjax import rayquery
from restirjax.accel import build_accel, occluded
from restirjax.geometry import offset_origin, shadow_ray, shadow_t_max
from restirjax.scene.proxies import _Mesh
from restirjax.scene.scene import CameraSpec, Material, make_scene


def _floor_and_lamp():
    """A 10 x 10 m floor (y = 0, normal +y) and a 6 cm emitter 0.3 m above it facing down: the lamp is near the
    receivers (0.3 m against a 14 m diagonal), the regime where the old ray occluded itself."""
    m = _Mesh()
    m.add(np.array([[-5, 0, -5], [-5, 0, 5], [5, 0, 5], [5, 0, -5]], float), np.array([[0, 1, 2], [0, 2, 3]]), 0)
    r = 0.03
    m.add(np.array([[-r, 0.3, -r], [r, 0.3, -r], [r, 0.3, r], [-r, 0.3, r]]), np.array([[0, 1, 2], [0, 2, 3]]), 1)
    v, f, fm = m.arrays()
    mats = [Material((0.5, 0.5, 0.5)), Material((0.9,) * 3, emission=(10.0, 10.0, 10.0))]
    return make_scene(v, f, fm, mats, CameraSpec(origin=(0, 1, -4), target=(0, 0, 0), vfov_deg=60.0), name="lamp")


def _lanes(n=4096, seed=0):
    """Receivers on the floor out to 4 m (the lamp seen from straight above down to cos 0.075) and points on the
    lamp strictly inside it (the 2 % border left out: an edge point's ray may graze the quad's edge either way)."""
    rng = np.random.default_rng(seed)
    rad = 4.0 * np.sqrt(rng.random(n))
    phi = 2 * np.pi * rng.random(n)
    x = np.stack([rad * np.cos(phi), np.zeros(n), rad * np.sin(phi)], -1)
    p = np.stack([rng.uniform(-0.0294, 0.0294, n), np.full(n, 0.3), rng.uniform(-0.0294, 0.0294, n)], -1)
    d = p - x
    dist = np.linalg.norm(d, axis=-1)
    n_up = np.tile([0.0, 1.0, 0.0], (n, 1))
    return (jnp.asarray(x, jnp.float32), jnp.asarray(n_up, jnp.float32), jnp.asarray(d / dist[:, None], jnp.float32),
            jnp.asarray(dist, jnp.float32))


@pytest.mark.parametrize("backend", ["brute", "bvh"])
def test_shadow_ray_never_hits_its_own_light(backend):
    sc = _floor_and_lamp()
    accel = build_accel(sc, backend=backend, use_cache=False)
    x, n, wi, dist = _lanes()
    live = jnp.ones(x.shape[0], bool)
    vis, rays = rayquery.shadow(accel, sc, x, n, wi, dist, live)
    assert int(rays) == x.shape[0]
    assert bool(jnp.all(vis)), int(jnp.sum(~vis))
    # the positive control: the pre-fix ray (direction from the un-offset point) is blocked by the lamp itself
    o = offset_origin(sc, x, n, wi)
    old = occluded(accel, o, wi, jnp.zeros(x.shape[0]), shadow_t_max(sc, dist))
    assert float(jnp.mean(old)) > 0.5, float(jnp.mean(old))


def test_shadow_ray_geometry():
    """The ray starts at the offset origin, points at the target, and stops eps (1 + 1e-4 slack) short of it; an
    infinite distance keeps wi; a target within eps of x's tangent plane keeps wi (the aimed ray would cross x's
    own surface)."""
    sc = _floor_and_lamp()
    x, n, wi, dist = _lanes(256)
    o, d, t = shadow_ray(sc, x, n, wi, dist)
    target = x + wi * dist[:, None]
    reach = jnp.linalg.norm(target - o, axis=-1)
    np.testing.assert_allclose(np.asarray(o + d * reach[:, None]), np.asarray(target), atol=1e-5)  # float32 at 4 m
    np.testing.assert_allclose(np.asarray(t), np.asarray((reach - sc.eps) * (1 - 1e-4)), rtol=1e-6)
    inf = jnp.full_like(dist, jnp.inf)
    _o, d_inf, t_inf = shadow_ray(sc, x, n, wi, inf)
    assert bool(jnp.all(d_inf == wi)) and bool(jnp.all(jnp.isinf(t_inf)))
    # a target at height eps / 4 above the floor: the aimed ray would dip below the offset origin's side
    flat = jnp.asarray([[1.0, float(sc.eps) / 4, 0.0]]) / jnp.linalg.norm(jnp.asarray([1.0, float(sc.eps) / 4, 0.0]))
    _o, d_flat, _t = shadow_ray(sc, x[:1] * 0, n[:1], flat, jnp.ones(1))
    assert bool(jnp.all(d_flat == flat))
