"""Scene names -> ``Scene``: the built-in Cornell boxes, the asset scenes and their procedural proxies.

``load_scene(name, assets_dir=None)`` builds (and caches in-process) one of ``SCENE_NAMES``.  Asset
scenes (``sponza``, ``bistro_*``) are described by YAML files in the repository's ``scenes/`` folder
and read their meshes from the assets directory (``assets_dir`` or ``$RESTIRJAX_ASSETS``).  A missing
asset is a ``SceneError`` naming the expected path(s) and the ``*_proxy`` stand-in; there is never a
silent fallback.  ``load_scene_file(path)`` loads any scene YAML (schema in ``scenes/README.md``).
"""
from __future__ import annotations

import functools
import logging
import os
from pathlib import Path
from typing import Any

import numpy as np

from . import builtin, proxies
from .loaders import load_mesh_data
from .scene import (CameraSpec, Environment, Material, Scene, SceneAssetMissing, SceneError, Sun, check_renderable,
                    make_scene)

log = logging.getLogger(__name__)

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"

MATRIX = ("cornell_1al", "cornell_1pl", "cornell_3al", "cornell_32pl", "sponza", "bistro_interior",
          "bistro_exterior")
PROXY_NAMES = ("sponza_proxy", "bistro_interior_proxy", "bistro_exterior_proxy")
EXTRA_NAMES = ("cornell_glossy",)  # built-ins outside the matrix (pathtracing.md §6: the GGX rows)
SCENE_NAMES = MATRIX + PROXY_NAMES + EXTRA_NAMES

_ASSET_YAML = {"sponza": "sponza.yaml", "bistro_interior": "bistro_interior.yaml",
               "bistro_exterior": "bistro_exterior.yaml"}

_LABELS = {
    "cornell_1al": "Cornell box, 1 area light",
    "cornell_1pl": "Cornell box, 1 point light",
    "cornell_3al": "Cornell box, 3 area lights",
    "cornell_32pl": "Cornell box, 32 point lights",
    "sponza": "Sponza (Crytek, decimated 63k)",
    "bistro_interior": "Bistro interior (user asset)",
    "bistro_exterior": "Bistro exterior (user asset)",
    "sponza_proxy": "Sponza-like courtyard (proxy)",
    "bistro_interior_proxy": "Bistro-like interior (proxy)",
    "bistro_exterior_proxy": "Bistro-like street (proxy)",
    "cornell_glossy": "Cornell box, 3 area lights, glossy floor and tall block",
}


def scene_label(name: str) -> str:
    """The name shown in tables (proxies say "(proxy)")."""
    _check_name(name)
    return _LABELS[name]


def _check_name(name: str) -> None:
    if name not in SCENE_NAMES:
        raise SceneError(f"unknown scene {name!r}; valid names: {', '.join(SCENE_NAMES)}")


def resolve_assets_dir(assets_dir=None) -> str | None:
    """``assets_dir`` or ``$RESTIRJAX_ASSETS`` as an absolute path (relative paths: from the cwd)."""
    d = os.fspath(assets_dir) if assets_dir is not None else os.environ.get("RESTIRJAX_ASSETS") or None
    return os.path.abspath(os.path.expanduser(d)) if d else None


def load_scene(name: str, assets_dir=None) -> Scene:
    """Build scene ``name`` (cached per (name, assets_dir))."""
    _check_name(name)
    scene = _load_cached(name, resolve_assets_dir(assets_dir) if name in _ASSET_YAML else None)
    check_renderable(scene)  # a broken scene is an error here, before anything renders
    return scene


@functools.lru_cache(maxsize=32)
def _load_cached(name: str, assets_dir: str | None) -> Scene:
    if name in builtin.BUILTIN:
        return builtin.BUILTIN[name]()
    if name in proxies.PROXIES:
        return proxies.PROXIES[name]()
    return load_scene_file(SCENES_DIR / _ASSET_YAML[name], assets_dir=assets_dir)


# --- scene YAML files ------------------------------------------------------------------------------


def _vec3(x, what, path) -> tuple[float, float, float]:
    try:
        a = np.asarray(x, np.float64).reshape(-1)
    except Exception as e:
        raise SceneError(f"{path}: {what} must be 3 numbers, got {x!r}") from e
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SceneError(f"{path}: {what} must be 3 finite numbers, got {x!r}")
    return tuple(float(v) for v in a)


def _material(d: dict, path, what, fallback: Material | None = None) -> Material:
    base = fallback or Material()
    if not isinstance(d, dict):
        raise SceneError(f"{path}: {what} must be a mapping")
    unknown = set(d) - {"albedo", "emission", "roughness", "specular", "two_sided", "name"}
    if unknown:
        raise SceneError(f"{path}: {what}: unknown keys {sorted(unknown)}")
    return Material(
        albedo=_vec3(d["albedo"], f"{what}.albedo", path) if "albedo" in d else tuple(base.albedo),
        emission=_vec3(d["emission"], f"{what}.emission", path) if "emission" in d else tuple(base.emission),
        roughness=float(d.get("roughness", base.roughness)),
        specular=float(d.get("specular", base.specular)),
        two_sided_emission=bool(d.get("two_sided", base.two_sided_emission)),
        name=str(d.get("name", what)),
    )


def _mesh_candidates(spec, yaml_path: Path, assets_dir: str | None, name: str, stand_in: str | None):
    cands = spec if isinstance(spec, list) else [spec]
    out = []
    for c in cands:
        c = str(c)
        if "{assets}" in c:
            if assets_dir is None:
                hint = f"; the built-in stand-in is `{stand_in}`" if stand_in else ""
                raise SceneAssetMissing(
                    f"{name}: no assets directory (pass assets_dir or set $RESTIRJAX_ASSETS); expected "
                    f"{', '.join(str(x) for x in cands)} with {{assets}} = the assets directory{hint}")
            c = c.replace("{assets}", str(assets_dir))
        p = Path(os.path.expanduser(c))
        out.append(p if p.is_absolute() else (yaml_path.parent / p))
    return out


def _auto_camera(lo, hi) -> CameraSpec:
    """Heuristic camera: inside the bounds at 1/8 of the height, looking along the longer horizontal
    axis from one quarter of it towards the far end."""
    ext = hi - lo
    c = 0.5 * (lo + hi)
    ax = 0 if ext[0] >= ext[2] else 2
    o = c.copy()
    o[1] = lo[1] + 0.125 * ext[1]
    o[ax] = lo[ax] + 0.25 * ext[ax]
    t = o.copy()
    t[ax] = hi[ax]
    t[1] = o[1] + 0.05 * ext[ax]
    return CameraSpec(origin=tuple(o), target=tuple(t), vfov_deg=60.0)


def load_scene_file(path, assets_dir=None) -> Scene:
    """Build a ``Scene`` from a scene YAML (mesh + per-group materials + lights + camera)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    try:
        d: dict[str, Any] = yaml.safe_load(path.read_text())
    except Exception as e:
        raise SceneError(f"{path}: invalid YAML ({e})") from e
    if not isinstance(d, dict):
        raise SceneError(f"{path}: expected a mapping at the top level")
    name = str(d.get("name", path.stem))
    stand_in = d.get("stand_in")
    assets_dir = resolve_assets_dir(assets_dir)
    if "mesh" not in d:
        raise SceneError(f"{path}: missing `mesh`")
    cands = _mesh_candidates(d["mesh"], path, assets_dir, name, stand_in)
    mesh_path = next((c for c in cands if c.is_file()), None)
    if mesh_path is None:
        hint = f"; the built-in stand-in is `{stand_in}` (load_scene('{stand_in}'))" if stand_in else ""
        raise SceneAssetMissing(f"{name}: asset not found, expected {' or '.join(str(c) for c in cands)}"
                         f" (assets dir: {assets_dir}){hint}")
    md = load_mesh_data(mesh_path)
    v = md.vertices * float(d.get("scale", 1.0))
    faces = md.faces

    # materials: one per mesh group, then extra quads
    mspec = d.get("materials", {}) or {}
    default = _material(mspec.get("default", {}), path, "materials.default")
    groups = mspec.get("groups", {}) or {}
    unknown = set(groups) - set(md.group_names) - {str(i) for i in range(len(md.group_names))}
    if unknown:
        raise SceneError(f"{path}: materials.groups names {sorted(unknown)} not in the mesh groups "
                         f"{md.group_names}")
    from_file = bool(mspec.get("from_file", False))
    em_scale = float(mspec.get("emission_scale", 1.0))
    materials: list[Material] = []
    for gi, gname in enumerate(md.group_names):
        gm = md.group_materials[gi]
        base = default
        if from_file:
            base = Material(albedo=gm.base_color or tuple(default.albedo),
                            emission=tuple(em_scale * e for e in gm.emissive) if gm.emissive else
                            tuple(default.emission), name=gm.name or gname)
        g = groups.get(gname, groups.get(str(gi)))
        materials.append(_material(g, path, f"materials.groups.{gname}", base) if g is not None else
                         Material(base.albedo, base.emission, base.roughness, base.specular,
                                  base.two_sided_emission, gname))
    fgroup = md.face_group

    # extra quads (e.g. area lights): center, u, v (full edges); normal = u x v (or `facing`)
    extra_v, extra_f, extra_m = [v], [faces], [fgroup]
    nv = len(v)
    for i, q in enumerate(d.get("quads", []) or []):
        c = np.array(_vec3(q.get("center"), f"quads[{i}].center", path))
        u = np.array(_vec3(q.get("u"), f"quads[{i}].u", path))
        w = np.array(_vec3(q.get("v"), f"quads[{i}].v", path))
        if "facing" in q and np.dot(np.cross(u, w), _vec3(q["facing"], f"quads[{i}].facing", path)) < 0:
            u, w = w, u
        corners = np.stack([c - u / 2 - w / 2, c + u / 2 - w / 2, c + u / 2 + w / 2, c - u / 2 + w / 2])
        mat = _material({k: q[k] for k in ("albedo", "emission", "two_sided", "name") if k in q}, path,
                        f"quads[{i}]", Material((0.8, 0.8, 0.8)))
        materials.append(mat)
        extra_v.append(corners)
        extra_f.append(np.array([[0, 1, 2], [0, 2, 3]]) + nv)
        extra_m.append(np.full(2, len(materials) - 1))
        nv += 4
    v, faces, fgroup = np.concatenate(extra_v), np.concatenate(extra_f), np.concatenate(extra_m)

    points = [(_vec3(p["position"], f"point_lights[{i}].position", path),
               _vec3(p["intensity"], f"point_lights[{i}].intensity", path))
              for i, p in enumerate(d.get("point_lights", []) or [])]
    sun = None
    if d.get("sun"):
        s = d["sun"]
        sun = Sun(_vec3(s["direction"], "sun.direction", path), _vec3(s["radiance"], "sun.radiance", path),
                  float(s.get("angular_radius_deg", 0.27)))
    env = None
    if d.get("env"):
        e = d["env"]
        if "map" in e:
            # An equirect EXR: relative to the YAML, or to the assets directory as "{assets}/...".
            mp = str(e["map"])
            ad = resolve_assets_dir(assets_dir)
            if "{assets}" in mp:
                if ad is None:
                    raise SceneError(f"{path}: env.map {mp!r} names the assets directory, but none is set")
                mp = mp.replace("{assets}", ad)
            mpath = Path(mp) if Path(mp).is_absolute() else Path(path).parent / mp
            from ..io import read_exr
            try:
                img = read_exr(mpath)
            except (OSError, ValueError) as err:
                raise SceneError(f"{path}: env.map: {err}") from None
            env = Environment(map=img, scale=float(e.get("scale", 1.0)))
        else:
            env = Environment(_vec3(e["zenith"], "env.zenith", path),
                              _vec3(e["horizon"], "env.horizon", path) if "horizon" in e else None,
                              _vec3(e["ground"], "env.ground", path) if "ground" in e else None)
    cam = d.get("camera", "auto")
    if cam == "auto" or cam is None:
        used = v[np.unique(faces)]
        camera = _auto_camera(used.min(0), used.max(0))
    else:
        camera = CameraSpec(origin=_vec3(cam["origin"], "camera.origin", path),
                            target=_vec3(cam["target"], "camera.target", path) if "target" in cam else None,
                            direction=_vec3(cam["direction"], "camera.direction", path)
                            if "direction" in cam else None,
                            up=_vec3(cam.get("up", (0, 1, 0)), "camera.up", path),
                            vfov_deg=float(cam.get("vfov_deg", 60.0)))
    return make_scene(v, faces, fgroup, materials, camera, point_lights=points, sun=sun, env=env,
                      name=name, label=str(d.get("label", _LABELS.get(name, name))),
                      exposure=float(d.get("exposure", 1.0)))
