"""Frontier utility (Yamauchi 1997; as used by Heng et al. 2015 and Bircher et al. 2016).

gain(p) = number of distinct unknown voxels that the rays from pose p traverse, each ray
stopping at the first occupied voxel: the unobserved volume visible from p (the paper's
"Frontier" baseline, section 5). Unknown / occupied use the IG-metric classes of REFERENCE.md
(unknown: 0.2 <= p <= 0.8 or never measured; occupied: p > 0.8), like the other baselines;
pass ``free_below`` / ``occupied_above`` in the context to use other thresholds.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import UNKNOWN, count_distinct


class FrontierUtility(RayUtility):
    """Distinct unknown voxels visible from the pose."""

    score_floor = 0.0

    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        counts = count_distinct(arrays, rays, max_range, self.free_below, self.occupied_above, UNKNOWN)
        return counts.astype(np.float64)
