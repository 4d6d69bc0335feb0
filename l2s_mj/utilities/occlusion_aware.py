"""OcclusionAware utility (Isler et al., ICRA 2016, "An Information Gain Formulation for Active
Volumetric 3D Reconstruction"; compared in Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over rays r of sum over the voxels x_n traversed by r of V(x_n) H(x_n), with the
binary entropy H(x) = H(p_occ(x)) and the visibility V(x_n) = prod_{j<n} (1 - p_occ(x_j)),
the probability that the ray reaches x_n (the paper's definition; the public code multiplies
by p_occ instead, REFERENCE.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import (
    cast,
    chunk_count,
    chunk_rays,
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
                gain += visibility * h
                visibility *= 1.0 - p
            gains[ray] = gain
    return gains


class OcclusionAwareUtility(RayUtility):
    """Visibility-weighted entropy of every traversed voxel."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        return per_pose_sum(_ray_gains(*self._kernel_inputs(arrays, rays, max_range)), rays)
