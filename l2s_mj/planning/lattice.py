"""Exact pose keys on the motion lattice of the paper's 9 neighbours.

Positions live on an integer grid of ``tolerance`` metres and yaw is an integer multiple of
``YAW_STEP_DEG``. Every move's displacement is rounded to that grid once per yaw, so a sum of
moves is exact integer arithmetic: two paths to the same pose give the same key, forward then
backward returns exactly, and no float drift accumulates over an episode.
"""

from __future__ import annotations

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import YAW_STEP_DEG, YAW_STEPS, camera_rotation

NEIGHBOUR_NAMES = (
    "right", "left", "down", "up", "forward", "backward", "yaw_left", "yaw_right", "turn_around",
)


class PoseLattice:
    """Keys ``[K, 4]`` int64 (x, y, z in units of ``tolerance``, yaw index) <-> poses ``[K, 6]``.

    Pitch and roll are fixed for a whole episode (the paper keeps them at 0), so they are not
    part of the key.
    """

    def __init__(self, tolerance: float = 1e-3, move_m: float = 2.5, yaw_turn_deg: int = 25,
                 pitch_deg: float = 0.0, roll_deg: float = 0.0):
        if tolerance <= 0.0 or move_m <= 0.0:
            raise L2SError(f"pose lattice: tolerance ({tolerance}) and move ({move_m}) must be > 0")
        if yaw_turn_deg % YAW_STEP_DEG:
            raise L2SError(f"pose lattice: yaw turn {yaw_turn_deg} deg is not a multiple of {YAW_STEP_DEG}")
        self.tolerance = float(tolerance)
        self.move_m = float(move_m)
        self.pitch_deg = float(pitch_deg)
        self.roll_deg = float(roll_deg)
        turn = yaw_turn_deg // YAW_STEP_DEG
        self._yaw_moves = np.array([turn, -turn, YAW_STEPS // 2], dtype=np.int64)
        self._translations = self._translation_table()

    def _translation_table(self) -> np.ndarray:
        """[YAW_STEPS, 6, 3] int64: +-move along camera right, down, forward for each yaw index."""
        table = np.zeros((YAW_STEPS, 6, 3), dtype=np.int64)
        for index in range(YAW_STEPS):
            axes = camera_rotation(index * YAW_STEP_DEG, self.pitch_deg, self.roll_deg).T
            steps = np.rint(axes * self.move_m / self.tolerance).astype(np.int64)
            table[index, 0::2] = steps
            table[index, 1::2] = -steps
        return table

    def keys(self, poses) -> np.ndarray:
        """Snap poses ``[K, 6]`` (or ``[6]``) to lattice keys ``[K, 4]``."""
        poses = np.atleast_2d(np.asarray(poses, dtype=np.float64))
        if poses.shape[1] < 4 or not np.all(np.isfinite(poses[:, :4])):
            raise L2SError(f"pose lattice: expected finite poses [K, 6], got shape {poses.shape}")
        keys = np.empty((len(poses), 4), dtype=np.int64)
        keys[:, :3] = np.rint(poses[:, :3] / self.tolerance)
        keys[:, 3] = np.rint(poses[:, 3] / YAW_STEP_DEG).astype(np.int64) % YAW_STEPS
        return keys

    def poses(self, keys) -> np.ndarray:
        """Lattice keys ``[K, 4]`` -> poses ``[K, 6]`` (x, y, z, yaw, pitch, roll)."""
        keys = np.atleast_2d(np.asarray(keys, dtype=np.int64))
        poses = np.empty((len(keys), 6), dtype=np.float64)
        poses[:, :3] = keys[:, :3] * self.tolerance
        poses[:, 3] = (keys[:, 3] % YAW_STEPS) * YAW_STEP_DEG
        poses[:, 4] = self.pitch_deg
        poses[:, 5] = self.roll_deg
        return poses

    def snap(self, poses) -> np.ndarray:
        """Poses moved onto the lattice (pitch and roll set to the lattice's)."""
        return self.poses(self.keys(poses))

    def neighbours(self, keys) -> np.ndarray:
        """The 9 neighbour keys of each key: ``[K, 9, 4]`` in ``NEIGHBOUR_NAMES`` order."""
        keys = np.atleast_2d(np.asarray(keys, dtype=np.int64))
        yaw = keys[:, 3] % YAW_STEPS
        out = np.repeat(keys[:, None, :], 9, axis=1)
        out[:, :6, :3] += self._translations[yaw]
        out[:, 6:, 3] = (yaw[:, None] + self._yaw_moves[None, :]) % YAW_STEPS
        return out


def within_bounds(poses, bounds_min, bounds_max) -> np.ndarray:
    """bool ``[K]``: camera position inside the explorable box (inclusive)."""
    positions = np.atleast_2d(np.asarray(poses, dtype=np.float64))[:, :3]
    return np.all((positions >= np.asarray(bounds_min)) & (positions <= np.asarray(bounds_max)), axis=1)
