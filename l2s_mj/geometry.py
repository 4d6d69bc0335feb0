"""Poses, camera frame convention and ray bundles shared by every room.

Conventions (all rooms follow them):
- World frame: metres, Z up.
- A pose is a camera position plus yaw/pitch/roll in degrees. Yaw turns about world +Z;
  yaw = 0 looks along world +X, yaw = 90 along +Y. Pitch > 0 tilts the view up, roll turns
  about the viewing axis. The paper keeps pitch and roll at 0.
- Camera frame: RDF (OpenCV): x right, y down, z forward (the viewing axis). ``camera_rotation``
  returns R whose columns are the camera's x, y, z axes in world coordinates, so
  ``p_world = R @ p_cam + position``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from l2s_mj.errors import L2SError

YAW_STEP_DEG = 5  # the yaw grid of every planned or sampled pose (the paper's lattice)
YAW_STEPS = 360 // YAW_STEP_DEG


@dataclass(frozen=True)
class Pose:
    """Camera pose: position (m) and yaw, pitch, roll (degrees)."""

    x: float
    y: float
    z: float
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z], dtype=np.float64)

    def rotation(self) -> np.ndarray:
        return camera_rotation(self.yaw, self.pitch, self.roll)

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z, self.yaw, self.pitch, self.roll], dtype=np.float64)

    @classmethod
    def from_array(cls, values) -> "Pose":
        values = [float(v) for v in values]
        if len(values) not in (3, 4, 6) or not np.all(np.isfinite(values)):
            raise L2SError(f"pose: expected 3, 4 or 6 finite numbers, got {values}")
        return cls(*values)


def camera_rotation(yaw_deg: float, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """World-from-camera rotation (columns: camera right, down, forward in world coordinates).

    The lattice's few headings recur: the last rotations are kept by their angles' bytes (so that
    -0.0 and 0.0 stay apart), and each call returns a copy.
    """
    return _camera_rotation(np.array([yaw_deg, pitch_deg, roll_deg], dtype=np.float64).tobytes()).copy()


@functools.lru_cache(maxsize=4096)
def _camera_rotation(angles: bytes) -> np.ndarray:
    yaw, pitch, roll = np.radians(np.frombuffer(angles, dtype=np.float64))
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    right0 = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down0 = np.cross(forward, right0)
    right = np.cos(roll) * right0 + np.sin(roll) * down0
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def camera_rotations(yaw_deg: np.ndarray, pitch_deg=None, roll_deg=None) -> np.ndarray:
    """Batched ``camera_rotation``: arrays of shape [K] -> [K, 3, 3]."""
    yaw_deg = np.asarray(yaw_deg, dtype=np.float64)
    pitch_deg = np.zeros_like(yaw_deg) if pitch_deg is None else np.asarray(pitch_deg, np.float64)
    roll_deg = np.zeros_like(yaw_deg) if roll_deg is None else np.asarray(roll_deg, np.float64)
    return np.stack([camera_rotation(y, p, r) for y, p, r in zip(yaw_deg, pitch_deg, roll_deg)])


@dataclass
class Rays:
    """A bundle of rays from one sensor origin, as the map consumes them.

    origin: [3] world position. directions: [N, 3] unit vectors in world frame.
    ranges: [N] distance along each ray to the measured surface (m); NaN marks a dropped ray
    (skipped entirely). no_return: [N] bool, True where the ray saw nothing within range (sky,
    or beyond the maximum range): it clears free space up to the map's maximum range, no hit.
    """

    origin: np.ndarray
    directions: np.ndarray
    ranges: np.ndarray
    no_return: np.ndarray

    def __post_init__(self):
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.directions = np.asarray(self.directions, dtype=np.float32).reshape(-1, 3)
        self.ranges = np.asarray(self.ranges, dtype=np.float32).reshape(-1)
        self.no_return = np.asarray(self.no_return, dtype=bool).reshape(-1)
        n = len(self.directions)
        if len(self.ranges) != n or len(self.no_return) != n:
            raise L2SError(
                f"rays: directions ({n}), ranges ({len(self.ranges)}) and no_return "
                f"({len(self.no_return)}) differ in length"
            )

    def __len__(self) -> int:
        return len(self.directions)


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole depth camera: resolution and horizontal field of view (square pixels).

    The paper's camera is 640 x 480 with a 90 deg horizontal FOV (focal length 320 px).
    Pixel (u, v) = (column, row); its centre is at (u + 0.5, v + 0.5) in image coordinates.
    """

    width: int = 640
    height: int = 480
    hfov_deg: float = 90.0

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise L2SError(f"camera: resolution must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise L2SError(f"camera: horizontal FOV must be in (0, 180) degrees, got {self.hfov_deg}")

    @property
    def fx(self) -> float:
        return 0.5 * self.width / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return 0.5 * self.width

    @property
    def cy(self) -> float:
        return 0.5 * self.height

    @property
    def vfov_deg(self) -> float:
        return float(np.degrees(2.0 * np.arctan(self.cy / self.fy)))

    def intrinsics(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def pixel_grid(self, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres (u, v) of a strided grid, each of shape [H', W']."""
        u = np.arange(stride // 2, self.width, stride) + 0.5
        v = np.arange(stride // 2, self.height, stride) + 0.5
        return np.meshgrid(u, v)

    def pixel_directions(self, stride: int = 1) -> np.ndarray:
        """Unnormalised camera-frame directions (x, y, 1) per pixel of the strided grid: [H', W', 3].

        Planar depth d along pixel direction (x, y, 1) is the point d * (x, y, 1); the range
        along the ray is d * |(x, y, 1)|.
        """
        u, v = self.pixel_grid(stride)
        x = (u - self.cx) / self.fx
        y = (v - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)
