"""Depth by MuJoCo ray casting (``mj_multiRay``): no GL needed, the ground truth of the tests.

``mj_multiRay`` culls whole bodies with a bounding sphere taken from the body's collision BVH,
which MuJoCo builds from colliding geoms only. A building whose visual mesh (contype =
conaffinity = 0) sticks out of its collision hulls would be missed where it sticks out. The ray
caster therefore works on its own copy of the model whose body bounding volumes are widened to
enclose every geom of the body; the per-geom culling of MuJoCo stays as it is.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from l2s_mj.scenes.rig import GROUND_GROUP, VISUAL_GROUP

# Geom groups the sensor sees: the ground and the visual meshes (hulls and the rig are not seen).
SENSED_GEOM_GROUPS = np.array([group in (GROUND_GROUP, VISUAL_GROUP) for group in range(6)], dtype=np.uint8)
_UNBOUNDED_RADIUS = 1e10


def _widen_body_bounds(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Make each body's root bounding box a sphere around ``xipos`` holding all its geoms."""
    for body in range(model.nbody):
        root = model.body_bvhadr[body]
        if root < 0 or model.body_geomnum[body] == 0:
            continue
        geoms = np.arange(model.body_geomadr[body], model.body_geomadr[body] + model.body_geomnum[body])
        rbound = model.geom_rbound[geoms]
        if np.any(rbound <= 0.0):
            radius = _UNBOUNDED_RADIUS
        else:
            offsets = np.linalg.norm(data.geom_xpos[geoms] - data.xipos[body], axis=1)
            radius = float(np.max(offsets + rbound)) * (1.0 + 1e-9)
        model.bvh_aabb[root, :3] = 0.0
        model.bvh_aabb[root, 3:] = radius / np.sqrt(3.0)


class RayCaster:
    """Casts bundles of rays from one point against the geoms the sensor sees."""

    def __init__(self, model: mujoco.MjModel, exclude_body: int, cutoff: float):
        self._model = copy.deepcopy(model)
        self._data = mujoco.MjData(self._model)
        mujoco.mj_kinematics(self._model, self._data)
        _widen_body_bounds(self._model, self._data)
        self._exclude_body = int(exclude_body)
        self.cutoff = float(cutoff)

    def cast(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances along unit ``directions`` [N, 3] from ``origin`` and the geom ids hit.

        A ray that hits nothing gets distance NaN and geom id -1.
        """
        directions = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
        count = len(directions)
        geom_ids = np.empty(count, dtype=np.int32)
        distances = np.empty(count, dtype=np.float64)
        mujoco.mj_multiRay(self._model, self._data, np.asarray(origin, np.float64).reshape(3),
                           directions.reshape(-1), SENSED_GEOM_GROUPS, 1, self._exclude_body,
                           geom_ids, distances, None, count, self.cutoff)
        distances[geom_ids < 0] = np.nan
        return distances, geom_ids
