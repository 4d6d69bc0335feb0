"""ProximityCount utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

Unknown voxels close behind observed surfaces count more. At integration the map extends each
ray with a return by ``occlusion_extent`` = d_occl behind its hit, and every unknown voxel there
records its distance d behind the hit (``VoxelMap.occlusion_distance``, +inf where none).
gain(p) = sum over rays of sum over the traversed unknown voxels x with a recorded d(x) of
(d_max - d(x)), d_max = 2 d_occl (the public code's 0.3 m scaled to the map: d_occl defaults to
2 voxels). Unknown voxels without a record add nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import UNKNOWN, classify, occlusion_distances, per_pose_sum, ray_count, ray_values


@njit(inline="always")  # compiled into the kernel below
def _ray_gain(args, voxels, count, ended_on_occupied, gains, ray, extra):
    occlusion_distance, max_distance = extra
    gain = 0.0
    for i in range(count):
        distance = occlusion_distance[voxels[i]]
        if math.isfinite(distance) and classify(args, voxels[i]) == UNKNOWN:
            gain += max(0.0, max_distance - distance)
    gains[ray] = gain


@njit(cache=True, parallel=True)
def _ray_gains(args, steps, occlusion_distance, max_distance):
    return ray_values(args, steps, _ray_gain, np.zeros(ray_count(args)), (occlusion_distance, max_distance))


class ProximityCountUtility(RayUtility):
    """Unknown voxels weighted by their closeness behind observed surfaces."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        distance = occlusion_distances(voxel_map, arrays)
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps, distance, 2.0 * float(voxel_map.occlusion_extent)), rays)
