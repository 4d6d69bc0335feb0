"""RearSideEntropy utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over the rays from p that end on an occupied voxel (p > 0.8) of the
visibility-weighted entropy V(x) H(x) of the run of unknown voxels directly in front of that
voxel (the unknown voxels after the last free one). V(x_n) = prod_{j<n} (1 - p_occ(x_j)) (paper's
definition, REFERENCE.md). Rays that end in free space or at the range contribute nothing.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import UNKNOWN, classify, entropy_along, per_pose_sum, ray_count, ray_values


@njit(inline="always")  # compiled into the kernel below
def _ray_gain(args, voxels, count, ended_on_occupied, gains, ray, extra):
    if not ended_on_occupied:
        return
    visibility = 1.0
    run = 0.0
    last, p, h = np.nan, 0.0, 0.0
    for i in range(count - 1):
        last, p, h = entropy_along(args.logodds[voxels[i]], last, p, h)
        if classify(args, voxels[i]) == UNKNOWN:
            run += visibility * h
        else:
            run = 0.0
        visibility *= 1.0 - p
    gains[ray] = run


@njit(cache=True, parallel=True)
def _ray_gains(args, steps):
    return ray_values(args, steps, _ray_gain, np.zeros(ray_count(args)), ())


class RearSideEntropyUtility(RayUtility):
    """Entropy of the unknown run in front of each occupied ray end."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps), rays)
