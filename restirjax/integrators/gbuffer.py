"""Primary visibility: camera rays, closest hits and the G-buffer every integrator shades."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .. import rayquery, rng
from ..lights.lights import emitted, env_radiance, sun_radiance_along
from ..sampling import dot, normalize
from ..types import pytree_dataclass


def materialise(x):
    """``x`` (a pytree) through one ``lax.optimization_barrier`` on the CPU; ``x`` itself elsewhere.

    XLA:CPU fuses a cheap producer into each of its consumers and so recomputes it in every one: the
    camera rays, the light sample and the rng uniforms of a frame were recomputed in several fusions
    (issue 13; vanilla cornell_1al 256² on the 2-core CPU box ~2x faster with the barriers:
    bench/RESULTS.md, "CPU: restirjax vs Mitsuba 3", session 9).  Every caller is code that vanilla
    and pt's x_1 share (``primary``, ``vanilla_uniforms``, ``shade_vertex``), so pt at b = 0 still equals
    vanilla bit for bit.  Not on GPUs: untested there, and the GPU code stays as it was."""
    return jax.lax.optimization_barrier(x) if jax.default_backend() == "cpu" else x


@pytree_dataclass
class GBuffer:
    """Primary-hit surface per pixel, flattened to N = H * W lanes (row-major, row 0 at the top)."""

    hit: jax.Array  # (N,) bool: the camera ray hit geometry
    x: jax.Array  # (N, 3) hit position
    n: jax.Array  # (N, 3) shading normal, flipped to face the camera
    tri: jax.Array  # (N,) int32 triangle id (-1 on miss)
    mat: jax.Array  # (N,) int32 material id (0 on miss)
    wo: jax.Array  # (N, 3) unit direction from x back to the camera
    depth: jax.Array  # (N,) distance from the camera (inf on miss)
    Le: jax.Array  # (N, 3) radiance the camera sees directly (emitters, sky, sun)


ORBIT_PERIOD = 32.0  # frames per period of the animated camera path


def camera_at(scene, frame, orbit):
    """The camera at ``frame`` on the animated path: a lateral sway of amplitude ``orbit`` x scene size
    (``orbit = 0``: the static camera)."""
    cam = scene.camera
    phase = 2.0 * jnp.pi * jnp.asarray(frame, jnp.float32) / ORBIT_PERIOD
    shift = orbit * 0.02 * scene.scale * (jnp.sin(phase) * cam.right + 0.25 * jnp.sin(2.0 * phase) * cam.up)
    return cam.replace(origin=cam.origin + shift)


def project(cam, x, screen):
    """Continuous pixel coordinates (col, row) of world points x under ``cam`` and their distance."""
    width, height = screen.width, screen.height
    d = x - cam.origin
    z = dot(d, cam.forward)
    zs = jnp.where(z > 1e-12, z, 1.0)
    aspect = width / height
    sx = dot(d, cam.right) / zs / (cam.tan_half_fov * aspect)
    sy = dot(d, cam.up) / zs / cam.tan_half_fov
    col = (sx + 1.0) * 0.5 * width
    row = (1.0 - sy) * 0.5 * height
    ok = z > 1e-12
    return jnp.where(ok, col, -1.0), jnp.where(ok, row, -1.0), jnp.sqrt(dot(d, d))


def camera_rays(scene, screen, jitter, cam=None):
    """Pinhole rays through pixel (i, j) + jitter; jitter (N, 2) in [0, 1). Returns (o, d unit)."""
    cam = scene.camera if cam is None else cam
    width, height = screen.width, screen.height
    n = height * width
    idx = jnp.arange(n, dtype=jnp.int32)
    row = (idx // width).astype(jnp.float32)
    col = (idx % width).astype(jnp.float32)
    aspect = width / height
    sx = (2.0 * (col + jitter[:, 0]) / width - 1.0) * cam.tan_half_fov * aspect
    sy = (1.0 - 2.0 * (row + jitter[:, 1]) / height) * cam.tan_half_fov
    d = normalize(cam.forward + sx[:, None] * cam.right + sy[:, None] * cam.up)
    o = jnp.broadcast_to(cam.origin, d.shape)
    return o, d


def primary(scene, accel, screen, seed, frame, cam=None) -> GBuffer:
    """Trace one jittered camera ray per pixel (box pixel filter) and build the G-buffer."""
    n_px = screen.n
    o, d = camera_rays(scene, screen, rng.uniform(rng.CAMERA_JITTER, seed, frame, (n_px, 2)), cam)
    o, d = materialise((o, d))  # computed once, not in each consumer's fusion (CPU)
    h, _ = rayquery.camera(accel, o, d)  # n_px rays (FrameStats.rays counts them per pixel)
    hit = h.tri >= 0
    tri = jnp.clip(h.tri, 0, scene.features.n_tris - 1)
    x = o + h.t[:, None] * d
    ng = scene.tri_normal[tri]
    wo = -d
    side = dot(ng, wo)
    n = jnp.where((side >= 0)[:, None], ng, -ng)
    Le_surf = emitted(scene, jnp.where(hit, h.tri, -1), side)
    Le_miss = env_radiance(scene, d) + sun_radiance_along(scene, d)
    Le = jnp.where(hit[:, None], Le_surf, Le_miss)
    x = jnp.where(hit[:, None], x, 0.0)
    return GBuffer(hit=hit, x=x, n=n, tri=jnp.where(hit, h.tri, -1), mat=scene.tri_mat[tri],
                   wo=wo, depth=jnp.where(hit, h.t, jnp.inf), Le=Le)


def gbuffer_pass(cfg, fin, v):
    """Stage: this frame's camera and the G-buffer of its primary hits (counts the shaded pixels)."""
    cam = camera_at(fin.scene, fin.frame, fin.params.camera_orbit)
    g = primary(fin.scene, fin.accel, cfg.screen, fin.params.seed, fin.frame, cam)
    return v.replace(cam=cam, g=g, counters=v.counters.set(shaded=jnp.sum(g.hit)))
