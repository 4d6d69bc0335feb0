"""OcclusionAware utility (Isler et al., ICRA 2016, "An Information Gain Formulation for Active
Volumetric 3D Reconstruction"; compared in Delmerico et al., Autonomous Robots 2017).

gain(p) = sum over rays r of sum over the voxels x_n traversed by r of V(x_n) H(x_n), with the
binary entropy H(x) = H(p_occ(x)) and the visibility V(x_n) = prod_{j<n} (1 - p_occ(x_j)),
the probability that the ray reaches x_n (the paper's definition; the public code multiplies
by p_occ instead, REFERENCE.md).
"""

from __future__ import annotations

import numpy as np

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import per_pose_sum, visible_entropy


class OcclusionAwareUtility(RayUtility):
    """Visibility-weighted entropy of every traversed voxel."""

    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        return per_pose_sum(visible_entropy(args, steps, False), rays)
