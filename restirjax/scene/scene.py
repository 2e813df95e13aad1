"""The ``Scene`` pytree, its static ``SceneFeatures`` and the one host-side builder ``make_scene``.

Light index space (shared by every light sampler, reservoir and table):

    [0, E)              emissive triangles (``light_tri[i]`` is the triangle)
    [E, E + P)          point lights
    E + P               the sun, if ``features.has_sun``
    E + P + has_sun     the environment, if ``features.has_env``

``n_lights = E + P + has_sun + has_env``.  Triangles, points are "local" lights (RTXDI's term), the sun
and the environment are "infinite" lights.  All counts and flags live in ``SceneFeatures`` (static), so
code for a light type that a scene lacks is never traced.  Features are derived from content by
``make_scene``; nothing sets them by hand.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import re
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..types import pytree_dataclass, static

log = logging.getLogger(__name__)

# Scenes with more triangles than this use a BVH (JAX on GPU, Embree on CPU) instead of brute force.
BRUTE_FORCE_MAX_TRIS = 256


@dataclasses.dataclass(frozen=True)
class SceneFeatures:
    """Static facts about a scene, derived from its content; they decide which code is compiled."""

    n_tris: int
    n_materials: int
    n_emissive: int  # emissive triangles (area lights)
    n_points: int
    has_sun: bool
    has_env: bool
    env_kind: str  # "none" | "constant" | "gradient" | "map"
    has_glossy: bool
    use_bvh: bool

    @property
    def has_area_lights(self) -> bool:
        return self.n_emissive > 0

    @property
    def has_point_lights(self) -> bool:
        return self.n_points > 0

    @property
    def n_local(self) -> int:
        return self.n_emissive + self.n_points

    @property
    def n_lights(self) -> int:
        return self.n_local + int(self.has_sun) + int(self.has_env)

    @property
    def sun_index(self) -> int:
        return self.n_local

    @property
    def env_index(self) -> int:
        return self.n_local + int(self.has_sun)


@pytree_dataclass
class Camera:
    """Pinhole camera. ``right = forward x up`` so that +x of the image is the camera's right."""

    origin: jax.Array  # (3,)
    forward: jax.Array  # (3,) unit
    right: jax.Array  # (3,) unit
    up: jax.Array  # (3,) unit
    tan_half_fov: jax.Array  # () tangent of half the vertical field of view


@pytree_dataclass
class Scene:
    """Triangles, materials, lights and camera of one scene (all arrays float32 / int32)."""

    tri_verts: jax.Array  # (T, 3, 3) vertex positions per triangle
    tri_normal: jax.Array  # (T, 3) unit geometric normal (right-hand winding)
    tri_area: jax.Array  # (T,)
    tri_mat: jax.Array  # (T,) int32 material index
    tri_light: jax.Array  # (T,) int32 light index of an emissive triangle, -1 otherwise
    mat_albedo: jax.Array  # (M, 3) Lambertian albedo
    mat_emission: jax.Array  # (M, 3) emitted radiance
    mat_roughness: jax.Array  # (M,) GGX alpha (used only when features.has_glossy)
    mat_specular: jax.Array  # (M,) weight of the GGX lobe in [0, 1] (0 = pure Lambertian)
    light_tri: jax.Array  # (E,) int32 triangle of emissive light i
    light_radiance: jax.Array  # (E, 3)
    light_two_sided: jax.Array  # (E,) float 1.0 if the emitter emits on both sides
    point_pos: jax.Array  # (P, 3)
    point_intensity: jax.Array  # (P, 3) radiant intensity [W/sr]
    sun_dir: jax.Array  # (3,) unit direction towards the sun
    sun_radiance: jax.Array  # (3,)
    sun_cos_max: jax.Array  # () cosine of the sun's angular radius
    env_zenith: jax.Array  # (3,) sky radiance straight up (constant env: all three equal)
    env_horizon: jax.Array  # (3,)
    env_ground: jax.Array  # (3,) radiance from below the horizon
    env_map: jax.Array  # (H, W, 3) equirect radiance (env_kind "map"; else (1, 1, 3) zeros)
    env_cdf: jax.Array  # (H * W,) CDF over texels of lum * sin(theta) (importance sampling the map)
    env_pmf: jax.Array  # (H * W,) texel probabilities
    light_power: jax.Array  # (n_lights,) luminance power used by the power sampler
    camera: Camera
    bounds_lo: jax.Array  # (3,)
    bounds_hi: jax.Array  # (3,)
    scale: jax.Array  # () bounding-box diagonal; ray epsilons scale with it
    exposure: jax.Array  # () display exposure for metrics and previews
    features: SceneFeatures = static()
    name: str = static("scene")
    label: str = static("scene")  # the name shown in tables ("(proxy)" for stand-ins)
    content_hash: str = static("")
    # Light-sampling structures, attached on demand by ``restirjax.lights.prepare_scene`` (None: absent).
    light_bvh: object = None
    light_mipmap: object = None

    @property
    def eps(self) -> jax.Array:
        """Self-intersection offset, proportional to the scene size."""
        return self.scale * 1e-5


@dataclasses.dataclass
class Material:
    """Host-side material description used by scene builders."""

    albedo: Sequence[float] = (0.8, 0.8, 0.8)
    emission: Sequence[float] = (0.0, 0.0, 0.0)
    roughness: float = 0.3
    specular: float = 0.0
    two_sided_emission: bool = False
    name: str = ""


@dataclasses.dataclass
class Sun:
    direction: Sequence[float]  # towards the sun (normalised here)
    radiance: Sequence[float]
    angular_radius_deg: float = 0.27


@dataclasses.dataclass
class Environment:
    """Sky: constant (``zenith`` only), a zenith/horizon/ground gradient, or an equirect ``map``.

    ``map``: (H, W, 3) linear radiance (e.g. read from an EXR), row 0 = straight up (+y), column u =
    azimuth phi / 2 pi with direction (sin t cos phi, cos t, sin t sin phi); ``scale`` multiplies it.
    """

    zenith: Sequence[float] = (0.0, 0.0, 0.0)
    horizon: Sequence[float] | None = None  # None: constant sky equal to zenith
    ground: Sequence[float] | None = None
    map: object = None
    scale: float = 1.0


@dataclasses.dataclass
class CameraSpec:
    origin: Sequence[float]
    target: Sequence[float] | None = None
    direction: Sequence[float] | None = None
    up: Sequence[float] = (0.0, 1.0, 0.0)
    vfov_deg: float = 39.3077


def luminance(rgb) -> np.ndarray:
    """Rec.709 luminance (RTXDI's RTXDI_Luminance), numpy."""
    rgb = np.asarray(rgb, np.float64)
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


MAX_COORD = 1e15  # |vertex coordinate|: squares stay far inside float32
MAX_RADIANCE = 1e30  # emission, intensities, sky and light powers: products stay inside float32
SCENE_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")


class SceneError(ValueError):
    """Bad scene input (empty mesh, NaN vertices, unknown scene, missing asset...)."""


def _normalize(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n == 0:
        raise SceneError(f"cannot normalise vector {v.tolist()}")
    return v / n


def make_camera(spec: CameraSpec) -> Camera:
    o = np.asarray(spec.origin, np.float64)
    if spec.direction is not None:
        f = _normalize(spec.direction)
    elif spec.target is not None:
        f = _normalize(np.asarray(spec.target, np.float64) - o)
    else:
        raise SceneError("camera needs a target or a direction")
    r = _normalize(np.cross(f, np.asarray(spec.up, np.float64)))
    u = np.cross(r, f)
    if not (0.0 < spec.vfov_deg < 179.0):
        raise SceneError(f"camera vfov_deg={spec.vfov_deg} outside (0, 179)")
    t = math.tan(math.radians(spec.vfov_deg) / 2)
    f32 = lambda a: jnp.asarray(a, dtype=jnp.float32)  # noqa: E731
    return Camera(origin=f32(o), forward=f32(f), right=f32(r), up=f32(u), tan_half_fov=f32(t))


class SceneAssetMissing(SceneError):
    """The scene's asset file is not there (the ladder may run its labelled stand-in instead); a broken
    asset is a plain ``SceneError``."""


def check_renderable(scene) -> None:
    """Raise ``SceneError`` for a scene that would render black against a black reference and so score as
    perfect: no light at all, or no geometry in the camera's view and no sky.  (The renderer itself
    accepts such scenes: the numerical-extreme tests use them.)"""
    f = scene.features
    if f.n_lights == 0:
        raise SceneError(f"{scene.name}: the scene has no light (no emissive triangle, point light, sun or sky): "
                         "every estimator would render black and score as perfect against a black reference")
    if not f.has_env and not _bounds_in_view(scene):
        raise SceneError(f"{scene.name}: no geometry is in the camera's view and there is no sky: the image would "
                         "be black; check the camera (origin, target, vfov)")


def _bounds_in_view(scene) -> bool:
    """Conservative: False only when the scene's bounding box lies entirely outside one plane of the
    camera's view frustum (behind it, or beyond one side)."""
    cam = scene.camera
    lo, hi = np.asarray(scene.bounds_lo, np.float64), np.asarray(scene.bounds_hi, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    o, fwd = np.asarray(cam.origin, np.float64), np.asarray(cam.forward, np.float64)
    right, up = np.asarray(cam.right, np.float64), np.asarray(cam.up, np.float64)
    t = float(cam.tan_half_fov)
    d = corners - o
    z, x, y = d @ fwd, d @ right, d @ up
    ta = t * 2.0  # generous: any aspect up to 2:1 and a margin
    planes = (z, ta * z - x, ta * z + x, t * 1.5 * z - y, t * 1.5 * z + y)  # >= 0 inside
    return not any(np.all(p < 0) for p in planes)


def make_scene(
    vertices,
    faces,
    face_material,
    materials: Sequence[Material],
    camera: CameraSpec,
    *,
    point_lights: Sequence[tuple[Sequence[float], Sequence[float]]] = (),
    sun: Sun | None = None,
    env: Environment | None = None,
    name: str = "scene",
    label: str | None = None,
    exposure: float = 1.0,
) -> Scene:
    """Build a ``Scene`` from an indexed mesh, per-face materials and lights (host side, numpy).

    NaN/Inf vertices are an error; degenerate (zero-area) triangles are removed, counted and logged.
    Faces whose material has non-zero emission become emissive triangle lights.
    """
    if not isinstance(name, str) or not SCENE_NAME_RE.fullmatch(name) or ".." in name:
        # the name becomes a folder of the reference cache: never a path
        raise SceneError(f"scene name {name!r} is not allowed: letters, digits, '_', '-' and '.' "
                         "(not '..'), starting with a letter or digit")
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fm = np.asarray(face_material, np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"{name}: vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise SceneError(f"{name}: faces must be a non-empty (F, 3) array, got {f.shape}")
    if fm.shape != (f.shape[0],):
        raise SceneError(f"{name}: face_material must be (F,), got {fm.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise SceneError(f"{name}: face indices outside [0, {len(v)})")
    if not np.all(np.isfinite(v[np.unique(f)])):
        raise SceneError(f"{name}: {int((~np.isfinite(v)).any(1).sum())} vertices are NaN/Inf")
    big = np.abs(v[np.unique(f)]).max(axis=1) > MAX_COORD
    if big.any():
        raise SceneError(f"{name}: {int(big.sum())} vertices have a coordinate beyond ±{MAX_COORD:g}: float32 ray "
                         "arithmetic (squared distances) would overflow; rescale the mesh")
    if not (isinstance(exposure, (int, float)) and math.isfinite(exposure) and exposure > 0):
        raise SceneError(f"{name}: exposure={exposure!r} is not allowed: a finite number > 0")
    if len(materials) == 0 or fm.min() < 0 or fm.max() >= len(materials):
        raise SceneError(f"{name}: face materials must index the {len(materials)} materials")

    tv = v[f]  # (F, 3, 3)
    cr = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
    area2 = np.linalg.norm(cr, axis=1)
    # Degenerate relative to the triangle's own size (a sliver whose doubled area is below 1e-12 of its longest
    # edge squared, or zero), so one far-away triangle never makes the others degenerate.
    e2 = np.max(np.stack([np.sum((tv[:, i] - tv[:, (i + 1) % 3]) ** 2, axis=1) for i in range(3)]), axis=0)
    keep = (area2 > 0) & (area2 > 1e-12 * e2)
    n_bad = int((~keep).sum())
    if n_bad:
        log.warning("%s: removed %d degenerate triangles (of %d)", name, n_bad, len(f))
    if not keep.any():
        raise SceneError(f"{name}: every triangle is degenerate")
    tv, cr, area2, fm = tv[keep], cr[keep], area2[keep], fm[keep]
    normal = cr / area2[:, None]
    area = 0.5 * area2

    albedo = np.array([m.albedo for m in materials], np.float64).reshape(-1, 3)
    emission = np.array([m.emission for m in materials], np.float64).reshape(-1, 3)
    if not (np.all(np.isfinite(albedo)) and np.all(np.isfinite(emission))):
        raise SceneError(f"{name}: material albedo/emission must be finite")
    if np.any(albedo < 0) or np.any(albedo > 1) or np.any(emission < 0):
        raise SceneError(f"{name}: albedo must lie in [0, 1] and emission must be >= 0")
    rough = np.array([max(m.roughness, 1e-3) for m in materials], np.float64)
    spec = np.array([m.specular for m in materials], np.float64)

    emissive_mat = emission.max(axis=1) > 0
    light_tri = np.nonzero(emissive_mat[fm])[0]
    tri_light = np.full(len(fm), -1, np.int64)
    tri_light[light_tri] = np.arange(len(light_tri))
    light_rad = emission[fm[light_tri]]
    two_sided = np.array([materials[m].two_sided_emission for m in fm[light_tri]], np.float64)

    pl_pos = np.array([p for p, _ in point_lights], np.float64).reshape(-1, 3)
    pl_int = np.array([i for _, i in point_lights], np.float64).reshape(-1, 3)

    lo, hi = tv.reshape(-1, 3).min(0), tv.reshape(-1, 3).max(0)
    scale = float(np.linalg.norm(hi - lo))
    r_scene = 0.5 * scale

    # Luminance power per light (pbrt's Phi): area pi*A*L*(1+two_sided), point 4*pi*I,
    # sun and sky as the power crossing the scene's bounding disk (pbrt's infinite-light Phi).
    powers = [np.pi * area[light_tri] * luminance(light_rad) * (1.0 + two_sided),
              4.0 * np.pi * luminance(pl_int)]
    sun_dir = np.array([0.0, 1.0, 0.0])
    sun_rad = np.zeros(3)
    sun_cos = 1.0
    if sun is not None:
        sun_dir = _normalize(sun.direction)
        sun_rad = np.asarray(sun.radiance, np.float64)
        sun_cos = math.cos(math.radians(sun.angular_radius_deg))
        solid = 2 * np.pi * (1 - sun_cos)
        powers.append(np.array([np.pi * r_scene**2 * luminance(sun_rad) * solid]))
    env_kind = "none"
    env_z = env_h = env_g = np.zeros(3)
    env_map = np.zeros((1, 1, 3))
    env_pmf = np.ones(1)
    if env is not None and env.map is not None:
        env_map = np.asarray(env.map, np.float64) * float(env.scale)
        if env_map.ndim != 3 or env_map.shape[2] != 3 or env_map.shape[0] < 1 or env_map.shape[1] < 1:
            raise SceneError(f"{name}: env map must be (H, W, 3), got {env_map.shape}")
        if not np.all(np.isfinite(env_map)) or np.any(env_map < 0):
            n_bad = int((~np.isfinite(env_map) | (env_map < 0)).any(2).sum())
            log.warning("%s: env map: %d texels with Inf/NaN/negative radiance set to 0", name, n_bad)
            env_map = np.where(np.isfinite(env_map) & (env_map >= 0), env_map, 0.0)
        hh, ww = env_map.shape[:2]
        sin_t = np.sin(np.pi * (np.arange(hh) + 0.5) / hh)
        w_tex = luminance(env_map) * sin_t[:, None]  # texel solid angle is proportional to sin(theta)
        tot = w_tex.sum()
        env_pmf = (w_tex / tot if tot > 0 else np.full_like(w_tex, 1.0 / w_tex.size)).reshape(-1)
        env_kind = "map"
        mean_l = (luminance(env_map) * sin_t[:, None]).sum() / (sin_t.sum() * ww) if hh else 0.0
        powers.append(np.array([np.pi * r_scene**2 * 4 * np.pi * mean_l]))
    elif env is not None:
        env_z = np.asarray(env.zenith, np.float64)
        env_h = env_z if env.horizon is None else np.asarray(env.horizon, np.float64)
        env_g = env_h if env.ground is None else np.asarray(env.ground, np.float64)
        env_kind = "constant" if (env.horizon is None and env.ground is None) else "gradient"
        mean_l = luminance((env_z + 2 * env_h + env_g) / 4)
        powers.append(np.array([np.pi * r_scene**2 * 4 * np.pi * mean_l]))
    light_power = np.concatenate(powers) if powers else np.zeros(0)
    for what, a in (("emission", emission), ("point-light intensity", pl_int), ("sun radiance", sun_rad),
                    ("sky radiance", np.concatenate([np.ravel(env_z), np.ravel(env_h), np.ravel(env_g),
                                                     np.ravel(env_map)])), ("light power", light_power)):
        a = np.asarray(a, np.float64)
        if a.size and (not np.all(np.isfinite(a)) or np.abs(a).max() > MAX_RADIANCE):
            raise SceneError(f"{name}: {what} is non-finite or beyond {MAX_RADIANCE:g} (float32 overflow in the "
                             "estimators); scale the scene's lights down")

    features = SceneFeatures(
        n_tris=int(len(fm)),
        n_materials=len(materials),
        n_emissive=int(len(light_tri)),
        n_points=int(len(pl_pos)),
        has_sun=bool(sun is not None and luminance(sun_rad) > 0),
        has_env=env is not None,
        env_kind=env_kind,
        has_glossy=bool(np.any(spec > 0)),
        use_bvh=len(fm) > BRUTE_FORCE_MAX_TRIS,
    )
    if sun is not None and not features.has_sun:
        light_power = np.delete(light_power, features.n_local)

    h = hashlib.sha256()
    for a in (tv, fm, albedo, emission, rough, spec, pl_pos, pl_int, sun_dir, sun_rad, env_z, env_h, env_g, env_map):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    h.update(repr((camera, exposure, sun_cos, two_sided.tolist())).encode())

    f32 = lambda a: jnp.asarray(np.asarray(a, np.float32))  # noqa: E731
    i32 = lambda a: jnp.asarray(np.asarray(a, np.int32))  # noqa: E731
    return Scene(
        tri_verts=f32(tv), tri_normal=f32(normal), tri_area=f32(area), tri_mat=i32(fm),
        tri_light=i32(tri_light), mat_albedo=f32(albedo), mat_emission=f32(emission),
        mat_roughness=f32(rough), mat_specular=f32(spec), light_tri=i32(light_tri),
        light_radiance=f32(light_rad), light_two_sided=f32(two_sided), point_pos=f32(pl_pos),
        point_intensity=f32(pl_int), sun_dir=f32(sun_dir), sun_radiance=f32(sun_rad),
        sun_cos_max=f32(sun_cos), env_zenith=f32(env_z), env_horizon=f32(env_h),
        env_ground=f32(env_g), env_map=f32(env_map), env_cdf=f32(np.minimum(np.cumsum(env_pmf) / env_pmf.sum(), 1.0)),
        env_pmf=f32(env_pmf), light_power=f32(light_power), camera=make_camera(camera),
        bounds_lo=f32(lo), bounds_hi=f32(hi), scale=f32(scale), exposure=f32(exposure),
        features=features, name=name, label=label or name, content_hash=h.hexdigest()[:16],
    )
