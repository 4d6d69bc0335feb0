"""Scenes: procedural and OpenStreetMap cities and imported meshes as MJCF scenes with a
free-floating camera rig, collision hulls and ground-truth surface voxels."""

from l2s_mj.scenes.scene import (
    SCENE_NAMES,
    SCENES_ROOT,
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


def import_scene(path, name: str, **kwargs):
    """Import a mesh file or folder as a scene (see ``l2s_mj.scenes.importer.import_scene``)."""
    from l2s_mj.scenes.importer import import_scene as _import

    return _import(path, name, **kwargs)
