"""UnobservedVoxel utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over rays of sum over the traversed *unknown* voxels x_n of V(x_n) H(x_n): the
OcclusionAware gain restricted to unknown voxels (free p < 0.2, occupied p > 0.8, unknown in
between). Visibility V(x_n) = prod_{j<n} (1 - p_occ(x_j)) over all voxels before x_n (paper's
definition, REFERENCE.md).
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
    occupancy_entropy,
    per_pose_sum,
    ray_count,
)


@njit(cache=True, parallel=True)
def _ray_gains(args, steps):
    logodds = args.logodds
    gains = np.zeros(ray_count(args))
    for chunk in prange(chunk_count(args)):
        voxels = np.empty(steps, np.int64)
        start, stop = chunk_rays(args, chunk)
        for ray in range(start, stop):
            count, _ = cast(args, ray, voxels)
            visibility = 1.0
            gain = 0.0
            for i in range(count):
                p, h = occupancy_entropy(logodds[voxels[i]])
                if classify(args, voxels[i]) == UNKNOWN:
                    gain += visibility * h
                visibility *= 1.0 - p
            gains[ray] = gain
    return gains


class UnobservedVoxelUtility(RayUtility):
    """Visibility-weighted entropy of the traversed unknown voxels."""

    score_floor = 0.0

    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps), rays)
