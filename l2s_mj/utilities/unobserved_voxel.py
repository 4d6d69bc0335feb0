"""UnobservedVoxel utility (Isler et al., ICRA 2016; Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over rays of sum over the traversed *unknown* voxels x_n of V(x_n) H(x_n): the
OcclusionAware gain restricted to unknown voxels (free p < 0.2, occupied p > 0.8, unknown in
between). Visibility V(x_n) = prod_{j<n} (1 - p_occ(x_j)) over all voxels before x_n (paper's
definition, REFERENCE.md).
"""

from __future__ import annotations

import numpy as np

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import per_pose_sum, visible_entropy


class UnobservedVoxelUtility(RayUtility):
    """Visibility-weighted entropy of the traversed unknown voxels."""

    score_floor = 0.0

    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(visible_entropy(args, steps, True), rays)
