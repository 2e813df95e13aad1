"""Mesh loading through trimesh (glTF/GLB/OBJ/PLY...) with validation.

``load_mesh(path)`` flattens the file's scene graph (node transforms applied, e.g. Sponza's node scale
0.008) into one indexed mesh whose faces keep a group id: one group per (geometry, material) pair, so a
multi-material file keeps its materials.  Every failure is a ``SceneError`` naming the file and the
problem; nothing here runs under jit.  Degenerate triangles are kept here and removed (and counted) by
``make_scene``.
"""
from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path

import numpy as np

from .scene import SceneError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".gltf", ".glb", ".obj", ".ply", ".stl", ".off")


@dataclasses.dataclass
class GroupMaterial:
    """What the file itself says about a group's material (all optional)."""

    name: str = ""
    base_color: tuple[float, float, float] | None = None  # linear RGB in [0, 1]
    emissive: tuple[float, float, float] | None = None  # emissive factor (glTF: [0, 1] x strength)


@dataclasses.dataclass
class MeshData:
    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    face_group: np.ndarray  # (F,) int64
    group_names: list[str]
    group_materials: list[GroupMaterial]
    path: str = ""


def _material_info(geom) -> GroupMaterial:
    vis = getattr(geom, "visual", None)
    mat = getattr(vis, "material", None)
    if mat is None:
        return GroupMaterial()
    name = str(getattr(mat, "name", "") or "")
    base = emissive = None
    try:
        bc = getattr(mat, "baseColorFactor", None)
        if bc is None:
            bc = getattr(mat, "diffuse", None)
        if bc is not None:
            bc = np.asarray(bc, np.float64).reshape(-1)[:3]
            if bc.max() > 1.0:  # trimesh stores colours as uint8
                bc = bc / 255.0
            base = tuple(float(x) for x in np.clip(bc, 0.0, 1.0))
        em = getattr(mat, "emissiveFactor", None)
        if em is None:
            em = getattr(mat, "emissive", None)
        if em is not None:
            em = np.asarray(em, np.float64).reshape(-1)[:3]
            if em.size == 3 and np.all(np.isfinite(em)) and em.max() > 0:
                if em.max() > 1.0 and np.issubdtype(np.asarray(getattr(mat, "emissive", em)).dtype, np.integer):
                    em = em / 255.0
                emissive = tuple(float(x) for x in em)
    except Exception as e:  # a strange material never fails the load
        log.warning("material %r: ignoring unreadable colour info (%s)", name, e)
    return GroupMaterial(name=name, base_color=base, emissive=emissive)


def load_mesh_data(path) -> MeshData:
    """Load and flatten a mesh file; see the module docstring."""
    import trimesh

    p = Path(os.fspath(path))
    if not p.is_file():
        raise SceneError(f"mesh file not found: {p}")
    if p.stat().st_size == 0:
        raise SceneError(f"{p}: file is empty")
    try:
        sc = trimesh.load(str(p), force="scene", process=False)
    except SceneError:
        raise
    except Exception as e:  # trimesh raises many kinds on malformed input
        raise SceneError(f"{p}: cannot parse mesh file ({type(e).__name__}: {e})") from e

    verts, faces, groups, names, mats = [], [], [], [], []
    key_to_group: dict[tuple[str, str], int] = {}
    offset = 0
    try:
        node_names = list(sc.graph.nodes_geometry)
    except Exception as e:
        raise SceneError(f"{p}: cannot read the scene graph ({e})") from e
    for node in node_names:
        transform, geom_name = sc.graph[node]
        geom = sc.geometry.get(geom_name)
        if geom is None or not hasattr(geom, "faces") or getattr(geom, "faces", None) is None:
            continue  # point clouds, paths
        f = np.asarray(geom.faces, np.int64)
        v = np.asarray(geom.vertices, np.float64)
        if f.ndim != 2 or f.shape[0] == 0 or f.shape[1] != 3:
            continue
        if f.min() < 0 or f.max() >= len(v):
            raise SceneError(f"{p}: geometry {geom_name!r} has face indices outside its {len(v)} vertices")
        used = np.unique(f)
        bad = ~np.isfinite(v[used]).all(1)
        if bad.any():
            raise SceneError(f"{p}: geometry {geom_name!r} has {int(bad.sum())} NaN/Inf vertices")
        t = np.asarray(transform, np.float64)
        v = v @ t[:3, :3].T + t[:3, 3]
        if np.linalg.det(t[:3, :3]) < 0:  # mirroring transform: keep right-hand winding outward
            f = f[:, [0, 2, 1]]
        info = _material_info(geom)
        key = (str(geom_name), info.name)
        if key not in key_to_group:
            key_to_group[key] = len(names)
            names.append(str(geom_name) if not info.name else f"{geom_name}/{info.name}")
            mats.append(info)
        verts.append(v)
        faces.append(f + offset)
        groups.append(np.full(len(f), key_to_group[key], np.int64))
        offset += len(v)
    if not faces:
        raise SceneError(f"{p}: no triangles found (empty or unsupported mesh file)")
    v = np.concatenate(verts)
    if not np.isfinite(v).all():
        raise SceneError(f"{p}: NaN/Inf vertex positions after applying node transforms")
    return MeshData(v, np.concatenate(faces), np.concatenate(groups), names, mats, str(p))


def load_mesh(path):
    """``(vertices (V, 3), faces (F, 3), face_group (F,), group_names)`` of a mesh file."""
    m = load_mesh_data(path)
    return m.vertices, m.faces, m.face_group, m.group_names
