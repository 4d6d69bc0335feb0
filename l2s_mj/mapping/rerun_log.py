"""Logging the map to rerun: occupied voxels coloured by uncertainty, optional layers, a frustum."""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.mapping.voxel_map import FREE, OCCUPIED, UNKNOWN, VoxelMap

LAYERS = {"occupied": OCCUPIED, "free": FREE, "unknown": UNKNOWN}


def uncertainty_colors(u: np.ndarray) -> np.ndarray:
    """uint8 RGB [N, 3]: certain voxels blue, uncertain ones red."""
    u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)[:, None]
    certain = np.array([40.0, 90.0, 230.0])
    uncertain = np.array([230.0, 60.0, 40.0])
    return (certain * (1.0 - u) + uncertain * u).astype(np.uint8)


def _log(rr, entity_path, archetype):
    rr.log(entity_path, archetype)


def log_map(rr, voxel_map: VoxelMap, entity_path: str = "map", layers=("occupied",),
            as_boxes: bool = True, observed_only: bool = True) -> dict:
    """Log one entity per layer (``occupied``, ``free``, ``unknown``) under ``entity_path``.

    ``rr`` is the ``rerun`` module or a ``rerun.RecordingStream``. Voxels are boxes (or points)
    at their centres coloured by uncertainty; ``observed_only`` skips never-observed voxels of
    the unknown layer. Returns the number of voxels logged per layer.
    """
    import rerun

    unknown_layers = [name for name in layers if name not in LAYERS]
    if unknown_layers:
        raise L2SError(f"log_map: unknown layers {unknown_layers}, expected some of {sorted(LAYERS)}")
    states = voxel_map.states().reshape(-1)
    counts = voxel_map.obs_count.reshape(-1)
    logged = {}
    half = 0.5 * voxel_map.grid.resolution
    for name in layers:
        selected = states == LAYERS[name]
        if name == "unknown" and observed_only:
            selected &= counts > 0
        flat = np.flatnonzero(selected)
        centers = voxel_map.grid.centers(flat).astype(np.float32)
        colors = uncertainty_colors(voxel_map._u_table[counts[flat]])
        if as_boxes:
            archetype = rerun.Boxes3D(centers=centers, half_sizes=np.full_like(centers, half),
                                      colors=colors, fill_mode="solid")
        else:
            archetype = rerun.Points3D(centers, colors=colors, radii=half)
        _log(rr, f"{entity_path}/{name}", archetype)
        logged[name] = int(len(flat))
    return logged


def log_camera_frustum(rr, pose: Pose, spec: CameraSpec = CameraSpec(), entity_path: str = "camera",
                       image_plane_distance: float = 1.0) -> None:
    """Log the camera pose (RDF frame) and a pinhole frustum of ``spec``."""
    import rerun

    _log(rr, entity_path, rerun.Transform3D(translation=pose.position, mat3x3=pose.rotation()))
    _log(rr, entity_path, rerun.Pinhole(
        image_from_camera=spec.intrinsics(), width=spec.width, height=spec.height,
        camera_xyz=rerun.ViewCoordinates.RDF, image_plane_distance=image_plane_distance,
    ))
