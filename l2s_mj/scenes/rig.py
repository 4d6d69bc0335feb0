"""The camera rig contract: what ``mjcf`` writes into every scene and the sensor, the episode and
the dm_control task read (names, stereo baseline, geom groups, the rig's free-joint pose).

The rig body's frame is the RDF camera frame (x right, y down, z forward), so its world
quaternion is the one of ``Pose.rotation()``. Geom groups: ``GROUND_GROUP`` (rendered, collides),
``VISUAL_GROUP`` (rendered, no contacts), ``HULL_GROUP`` (collision hulls, not rendered) and
``RIG_GROUP`` (the rig's box).
"""

from __future__ import annotations

import mujoco
import numpy as np

from l2s_mj.geometry import Pose

RIG_BODY = "rig"
RIG_JOINT = "rig_joint"
RIG_GEOM = "rig_box"
DEPTH_CAMERA = "depth_cam"
LEFT_CAMERA = "left_cam"
RIGHT_CAMERA = "right_cam"
STEREO_BASELINE = 0.5  # m between left_cam and right_cam, the depth camera halfway
RIG_BOX_HALF_SIZE = 0.5
GROUND_GROUP, VISUAL_GROUP, HULL_GROUP, RIG_GROUP = 0, 1, 3, 4


def rig_quaternion(pose: Pose) -> np.ndarray:
    """World quaternion (w, x, y, z) of the rig body for ``pose``; its matrix is ``pose.rotation()``."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, pose.rotation().reshape(-1))
    return quat


def place_rig(qpos: np.ndarray, address: int, pose: Pose) -> None:
    """Write ``pose`` into the rig's free joint, whose coordinates start at ``qpos[address]``."""
    qpos[address:address + 3] = pose.position
    qpos[address + 3:address + 7] = rig_quaternion(pose)
