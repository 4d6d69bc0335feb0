"""Scenes: procedural and OpenStreetMap cities and imported meshes as MJCF scenes with a
free-floating camera rig, collision hulls and ground-truth surface voxels."""

from l2s_mj.scenes.catalogue import SCENE_NAMES
from l2s_mj.scenes.folders import SCENES_ROOT
from l2s_mj.scenes.importer import import_scene
from l2s_mj.scenes.scene import (
    Scene,
    build_scene,
    imported_names,
    load_scene,
    read_scene,
    resolve_scene,
    scene_directory,
    scene_model,
)

__all__ = ["SCENE_NAMES", "SCENES_ROOT", "Scene", "build_scene", "import_scene", "imported_names", "load_scene", "read_scene",
           "resolve_scene", "scene_directory", "scene_model"]

