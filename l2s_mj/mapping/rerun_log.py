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
    import rerun  # rerun: only when a recording is written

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
    import rerun  # rerun: only when a recording is written

    _log(rr, entity_path, rerun.Transform3D(translation=pose.position, mat3x3=pose.rotation()))
    _log(rr, entity_path, rerun.Pinhole(
        image_from_camera=spec.intrinsics(), width=spec.width, height=spec.height,
        camera_xyz=rerun.ViewCoordinates.RDF, image_plane_distance=image_plane_distance,
    ))


MAP_TILE_VOXELS = 32
UNCERTAINTY_LEVELS = 8


class MapTileLogger:
    """Logs the occupied voxels of a map every time they change, at a cost bounded by what changed.

    The grid is cut into tiles of ``tile``^3 voxels, each its own entity ``PATH/tile_i_j_k``
    (boxes coloured by uncertainty in ``levels`` steps, blue certain to red uncertain). ``log``
    re-logs only the tiles where a voxel became or stopped being occupied or moved to another
    uncertainty step since the last call, so a step costs what the sensor changed within its
    range, never the whole map; a tile left with no occupied voxel is cleared.
    """

    def __init__(self, grid, entity_path: str, tile: int = MAP_TILE_VOXELS, levels: int = UNCERTAINTY_LEVELS):
        self.grid = grid
        self.entity_path = entity_path
        self.tile = int(tile)
        self.levels = int(levels)
        self._shown: np.ndarray | None = None
        self._key_table: np.ndarray | None = None

    def _display_keys(self, voxel_map: VoxelMap) -> np.ndarray:
        """uint8 [nx, ny, nz]: 0 not occupied, else 1 + the voxel's uncertainty step."""
        if self._key_table is None:  # observation count -> 1 + uncertainty step, once per map
            u = voxel_map._u_table
            self._key_table = (1 + np.minimum(np.floor(u * self.levels), self.levels - 1)).astype(np.uint8)
        keys = self._key_table[voxel_map.obs_count]
        keys *= voxel_map.states() == OCCUPIED
        return keys

    def log(self, rr, voxel_map: VoxelMap) -> int:
        """Log the changed tiles to ``rr`` (the module or a RecordingStream); returns voxels logged."""
        import rerun  # rerun: only when a recording is written

        keys = self._display_keys(voxel_map)
        changed = keys != 0 if self._shown is None else keys != self._shown
        self._shown = keys
        changed_ijk = np.stack(np.unravel_index(np.flatnonzero(changed), changed.shape), axis=1)
        tiles = np.unique(changed_ijk // self.tile, axis=0)
        half = 0.5 * voxel_map.grid.resolution
        logged = 0
        for tile in tiles:
            low = tile * self.tile
            block = keys[low[0]:low[0] + self.tile, low[1]:low[1] + self.tile, low[2]:low[2] + self.tile]
            ijk = np.argwhere(block)
            path = f"{self.entity_path}/tile_{tile[0]}_{tile[1]}_{tile[2]}"
            if len(ijk) == 0:
                _log(rr, path, rerun.Clear(recursive=False))
                continue
            centers = (voxel_map.grid.origin_array + (ijk + low + 0.5) * voxel_map.grid.resolution).astype(np.float32)
            u = (block[tuple(ijk.T)].astype(np.float64) - 0.5) / self.levels
            _log(rr, path, rerun.Boxes3D(centers=centers, half_sizes=[[half, half, half]],
                                         colors=uncertainty_colors(u), fill_mode="solid"))
            logged += len(ijk)
        return logged
