"""Scenes: the ``Scene`` pytree, the builder ``make_scene`` and the scene registry."""
from .loaders import load_mesh, load_mesh_data
from .registry import SCENE_NAMES, load_scene, load_scene_file, scene_label
from .scene import (Camera, CameraSpec, Environment, Material, Scene, SceneAssetMissing, SceneError, SceneFeatures,
                    Sun, check_renderable, luminance, make_scene)

__all__ = ["SCENE_NAMES", "Camera", "CameraSpec", "Environment", "Material", "Scene", "SceneAssetMissing", "SceneError",
           "SceneFeatures", "Sun", "check_renderable", "load_mesh", "load_mesh_data", "load_scene", "load_scene_file",
           "luminance", "make_scene", "scene_label"]
