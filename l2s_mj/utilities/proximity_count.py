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
from numba import njit, prange

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import (
    UNKNOWN,
    cast,
    chunk_count,
    chunk_rays,
    classify,
    occlusion_distances,
    per_pose_sum,
    ray_count,
)


@njit(cache=True, parallel=True)
def _ray_gains(args, steps, occlusion_distance, max_distance):
    gains = np.zeros(ray_count(args))
    for chunk in prange(chunk_count(args)):
        voxels = np.empty(steps, np.int64)
        start, stop = chunk_rays(args, chunk)
        for ray in range(start, stop):
            count, _ = cast(args, ray, voxels)
            gain = 0.0
            for i in range(count):
                distance = occlusion_distance[voxels[i]]
                if math.isfinite(distance) and classify(args, voxels[i]) == UNKNOWN:
                    gain += max(0.0, max_distance - distance)
            gains[ray] = gain
    return gains


class ProximityCountUtility(RayUtility):
    """Unknown voxels weighted by their closeness behind observed surfaces."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        distance = occlusion_distances(voxel_map, arrays)
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps, distance, 2.0 * float(voxel_map.occlusion_extent)), rays)
