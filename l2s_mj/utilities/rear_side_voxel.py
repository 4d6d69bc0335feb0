"""RearSideVoxel utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = number of rays from p that end on an occupied voxel (p > 0.8) right behind an
unknown voxel (0.2 <= p <= 0.8): occupied voxels whose observed side faces away, so the
unknown space in front of them is likely to hold new surface.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import (
    UNKNOWN,
    cast,
    chunk_count,
    chunk_rays,
    classify,
    per_pose_sum,
    ray_count,
)


@njit(cache=True, parallel=True)
def _ray_gains(args, steps):
    gains = np.zeros(ray_count(args))
    for chunk in prange(chunk_count(args)):
        voxels = np.empty(steps, np.int64)
        start, stop = chunk_rays(args, chunk)
        for ray in range(start, stop):
            count, ended_on_occupied = cast(args, ray, voxels)
            if ended_on_occupied and count >= 2:
                if classify(args, voxels[count - 2]) == UNKNOWN:
                    gains[ray] = 1.0
    return gains


class RearSideVoxelUtility(RayUtility):
    """Rays ending on an occupied voxel seen right behind an unknown one."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps), rays)
