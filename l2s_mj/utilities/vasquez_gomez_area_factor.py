"""VasquezGomezAreaFactor utility (Vasquez-Gomez et al. 2014, "Volumetric next-best-view
planning for 3D object reconstruction with positioning error"; as implemented by Delmerico et
al., Autonomous Robots 2017).

Each ray gets one class from the first voxel that decides it:
- occplane: an unknown voxel on an occlusion plane, i.e. with a recorded occlusion distance
  (``VoxelMap.occlusion_distance``: it lies just behind an observed surface);
- occupied: the ray ends on an occupied voxel seen from the front (the voxel before it is free,
  or the ray starts in it); an occupied end right behind an unknown voxel counts in no class;
- unobserved: every other ray (it ends in unknown space, free space or at the range).
With the fractions x_occ and x_occplane of the counted rays,
gain(p) = f(x_occ; alpha_occ = 0.2) + f(x_occplane; alpha_occplane = 0.8), where the cubic
f(x; a) rises from f(0) = 0 to its maximum f(a) = 1 and falls back to f(1) = 0 (flat at both
ends): -2 x^3 / a^3 + 3 x^2 / a^2 for x <= a, else
(-2 x^3 + 3 (a + 1) x^2 - 6 a x + 3 a - 1) / (a - 1)^3.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from l2s_mj.utilities.base import RayUtility
from l2s_mj.utilities.raycast import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    classify,
    occlusion_distances,
    per_pose_sum,
    ray_count,
    ray_values,
)

ALPHA_OCCUPIED = 0.2
ALPHA_OCCPLANE = 0.8
UNCOUNTED, RAY_OCCUPIED, RAY_OCCPLANE, RAY_UNOBSERVED = 0, 1, 2, 3


@njit(inline="always")  # compiled into the kernel below
def _ray_class(args, voxels, count, ended_on_occupied, classes, ray, extra):
    (occlusion_distance,) = extra
    result = RAY_UNOBSERVED
    previous = FREE
    for i in range(count):
        state = classify(args, voxels[i])
        if state == UNKNOWN and math.isfinite(occlusion_distance[voxels[i]]):
            result = RAY_OCCPLANE
            break
        if state == OCCUPIED:
            result = RAY_OCCUPIED if previous != UNKNOWN else UNCOUNTED
            break
        previous = state
    if result != UNCOUNTED:
        classes[ray, result - 1] = 1.0


@njit(cache=True, parallel=True)
def _ray_classes(args, steps, occlusion_distance):
    """One-hot ray classes [rays, 3]: occupied, occplane, unobserved (all 0: not counted)."""
    return ray_values(args, steps, _ray_class, np.zeros((ray_count(args), 3)), (occlusion_distance,))


def area_factor(x: np.ndarray, alpha: float) -> np.ndarray:
    """Vasquez-Gomez's cubic: 0 at x = 0 and x = 1, 1 at x = alpha, zero slope at all three."""
    x = np.asarray(x, dtype=np.float64)
    rising = -2.0 * x**3 / alpha**3 + 3.0 * x**2 / alpha**2
    falling = (-2.0 * x**3 + 3.0 * (alpha + 1.0) * x**2 - 6.0 * alpha * x + 3.0 * alpha - 1.0) / (alpha - 1.0) ** 3
    return np.where(x <= alpha, rising, falling)


class VasquezGomezAreaFactorUtility(RayUtility):
    """Area factor of the occupied and occlusion-plane ray fractions."""


    def _reduce(self, voxel_map, arrays, rays, max_range) -> np.ndarray:
        distance = occlusion_distances(voxel_map, arrays)
        args, steps = self._kernel_inputs(arrays, rays, max_range)
        counts = per_pose_sum(_ray_classes(args, steps, distance), rays)
        total = counts.sum(axis=1)
        fractions = np.divide(counts, total[:, None], out=np.zeros_like(counts), where=total[:, None] > 0)
        gain = area_factor(fractions[:, 0], ALPHA_OCCUPIED) + area_factor(fractions[:, 1], ALPHA_OCCPLANE)
        return np.where(total > 0, gain, 0.0)
