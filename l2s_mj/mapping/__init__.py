"""The world model (paper sections 4.1-4.3): occupancy + uncertainty voxel map, ObsSurf, oracle,
multi-scale input.

Modules: ``grid`` (Grid), ``sensor_model`` (SensorModel), ``traversal`` (the exact 3D DDA
kernel, reusable: ``walk``/``traverse_ray``/``dda_init``/``dda_next_axes``), ``kernels`` (map
update kernels), ``voxel_map`` (VoxelMap), ``reduction`` (reduce_rays, stride_rays,
rays_from_depth, binned_depth_rays, frame_rays), ``surface`` (obs_surf, ObsSurfTracker, oracle_gain, oracle_gains, SurfaceCounter), ``multiscale``
(multiscale_input), ``rerun_log`` (log_map, log_camera_frustum).

Stable ``VoxelMap`` attributes for other rooms (arrays shaped ``grid.shape`` = [nx, ny, nz],
C order, flat index ``(i * ny + j) * nz + k``):
- ``grid``: ``origin`` (world min corner of voxel 0), ``shape``, ``resolution``;
- ``states()`` int8: 0 unknown, 1 free (p < 0.25), 2 occupied (p > 0.75); never observed = unknown;
- ``logodds`` float32 and ``occupancy()`` float32 p = sigmoid(logodds) (0.5 when never observed);
- ``obs_count`` uint16 n and ``uncertainty()`` float32 u = exp(-eta n);
- ``occlusion_distance`` float32: for ProximityCount, the minimum distance (m) behind a hit at
  which a ray extended by ``occlusion_extent`` (default 2 voxels) passed the voxel while it was
  unknown; +inf where none was recorded;
- ``level(l)`` -> (occupancy, uncertainty) of the coarse level l (cells of 2^l voxels).
"""

from l2s_mj.mapping.grid import Grid
from l2s_mj.mapping.multiscale import MultiScaleConfig, multiscale_input
from l2s_mj.mapping.reduction import (
    DEFAULT_RAY_BIN_DEG,
    DEFAULT_RAY_BIN_STATISTIC,
    RAY_BIN_STATISTICS,
    binned_depth_rays,
    frame_rays,
    rays_from_depth,
    reduce_rays,
    resolve_ray_bin_statistic,
    stride_rays,
)
from l2s_mj.mapping.rerun_log import log_camera_frustum, log_map
from l2s_mj.mapping.sensor_model import SensorModel
from l2s_mj.mapping.surface import ObsSurfTracker, SurfaceCounter, obs_surf, oracle_gain, oracle_gains, surface_mask
from l2s_mj.mapping.traversal import max_voxels_per_ray, traverse_ray, walk
from l2s_mj.mapping.voxel_map import FREE, OCCUPIED, UNKNOWN, IntegrationResult, VoxelMap, map_nbytes

__all__ = [
    "DEFAULT_RAY_BIN_DEG", "DEFAULT_RAY_BIN_STATISTIC", "RAY_BIN_STATISTICS", "FREE", "OCCUPIED", "UNKNOWN", "Grid",
    "IntegrationResult", "MultiScaleConfig", "ObsSurfTracker", "SensorModel", "SurfaceCounter",
    "VoxelMap", "log_camera_frustum", "log_map", "map_nbytes", "max_voxels_per_ray",
    "multiscale_input", "obs_surf", "oracle_gain", "oracle_gains", "rays_from_depth",
    "reduce_rays", "resolve_ray_bin_statistic", "stride_rays", "binned_depth_rays", "frame_rays", "surface_mask", "traverse_ray", "walk",
]
