"""Oracle utility (Hepp et al., ECCV 2018, "Learn-to-Score", section 4.2, eq. 3).

s(M, p) = ObsSurf(M after measuring at p) - ObsSurf(M)
        = sum over ground-truth surface voxels v observed from p of (1 - exp(-eta)) u(v),
computed exactly by the mapping room (``l2s_mj.mapping.oracle_gains``) on the ground-truth depth
rays that ``ray_source(pose)`` renders, without changing the map. It needs ground truth
(``surface_flat``: flat indices of the surface voxels) and is submodular.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose
from l2s_mj.mapping import oracle_gains, surface_mask
from l2s_mj.utilities.base import Utility


class OracleUtility(Utility):
    """Ground-truth ObsSurf gain of each pose's measurement."""

    score_floor = 0.0
    uses_ground_truth = True

    def __init__(self, surface_flat=None, ray_source=None):
        if surface_flat is None or ray_source is None:
            raise L2SError("utility oracle: needs the ground truth: context keys surface_flat and ray_source")
        if not callable(ray_source):
            raise L2SError(
                f"utility oracle: ray_source must be a callable Pose -> Rays, got {type(ray_source).__name__}")
        surface_flat = np.asarray(surface_flat)
        if surface_flat.ndim != 1 or not np.issubdtype(surface_flat.dtype, np.integer):
            raise L2SError(f"utility oracle: surface_flat must be 1-D integer flat indices, "
                           f"got {surface_flat.dtype} {surface_flat.shape}")
        self.surface_flat = surface_flat
        self.ray_source = ray_source

    def _score(self, voxel_map, poses: np.ndarray) -> np.ndarray:
        rays = [self.ray_source(Pose(*pose)) for pose in poses]
        return oracle_gains(voxel_map, surface_mask(voxel_map, self.surface_flat), rays)
