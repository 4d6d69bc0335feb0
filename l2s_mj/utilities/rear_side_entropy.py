"""RearSideEntropy utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over the rays from p that end on an occupied voxel (p > 0.8) of the
visibility-weighted entropy V(x) H(x) of the run of unknown voxels directly in front of that
voxel (the unknown voxels after the last free one). V(x_n) = prod_{j<n} (1 - p_occ(x_j)) (paper's
definition, REFERENCE.md). Rays that end in free space or at the range contribute nothing.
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
    entropy_along,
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
            count, ended_on_occupied = cast(args, ray, voxels)
            if not ended_on_occupied:
                continue
            visibility = 1.0
            run = 0.0
            last, p, h = np.nan, 0.0, 0.0
            for i in range(count - 1):
                last, p, h = entropy_along(logodds[voxels[i]], last, p, h)
                if classify(args, voxels[i]) == UNKNOWN:
                    run += visibility * h
                else:
                    run = 0.0
                visibility *= 1.0 - p
            gains[ray] = run
    return gains


class RearSideEntropyUtility(RayUtility):
    """Entropy of the unknown run in front of each occupied ray end."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(_ray_gains(args, steps), rays)
