"""AverageEntropy utility (Kriegel et al. 2015; as implemented by Isler et al., ICRA 2016 and
Delmerico et al., Autonomous Robots 2017).

gain(p) = (sum of H(x) over every voxel x traversed by the rays from p that end on an
occupied voxel, that voxel included) / (number of those voxels); 0 when no ray ends on an
occupied voxel. H is the binary entropy of p_occ in nats.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import entropy_along, per_pose_sum, ray_count, ray_values


@njit(inline="always")  # compiled into the kernel below
def _ray_sum(args, voxels, count, ended_on_occupied, sums, ray, extra):
    if not ended_on_occupied:
        return
    total = 0.0
    last, p, h = np.nan, 0.0, 0.0
    for i in range(count):
        last, p, h = entropy_along(args.logodds[voxels[i]], last, p, h)
        total += h
    sums[ray, 0] = total
    sums[ray, 1] = count


@njit(cache=True, parallel=True)
def _ray_sums(args, steps):
    """Per ray: (entropy sum, voxel count) of rays ending on an occupied voxel, else (0, 0)."""
    return ray_values(args, steps, _ray_sum, np.zeros((ray_count(args), 2)), ())


class AverageEntropyUtility(RayUtility):
    """Mean entropy of the voxels on rays that end on an occupied voxel."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        sums = per_pose_sum(_ray_sums(*self._kernel_inputs(arrays, rays, max_range)), rays)
        return np.divide(sums[:, 0], sums[:, 1], out=np.zeros(len(sums)), where=sums[:, 1] > 0)
