"""RearSideVoxel utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = number of rays from p that end on an occupied voxel (p > 0.8) right behind an
unknown voxel (0.2 <= p <= 0.8): occupied voxels whose observed side faces away, so the
unknown space in front of them is likely to hold new surface.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import UNKNOWN, classify, per_pose_sum, ray_count, ray_values


@njit(inline="always")  # compiled into the kernel below
def _ray_gain(args, voxels, count, ended_on_occupied, gains, ray, extra):
    if ended_on_occupied and count >= 2 and classify(args, voxels[count - 2]) == UNKNOWN:
        gains[ray] = 1.0


@njit(cache=True, parallel=True)
def _ray_gains(args, steps):
    return ray_values(args, steps, _ray_gain, np.zeros(ray_count(args)), ())


class RearSideVoxelUtility(RayUtility):
    """Rays ending on an occupied voxel seen right behind an unknown one."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps), rays)
