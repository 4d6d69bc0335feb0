"""A World's moving actors (``l2s_mj.scenes.actors``): the model with them, their poses at each
exploration step in the camera's and the collision test's MuJoCo data, the ``mask_dynamic``
option's masking of their pixels, and the map voxels they leave wrongly occupied."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.geometry import Pose
from l2s_mj.scenes.actors import ActorSet, actor_geom_ids, actor_mocap_ids, with_actors


class Dynamics:
    """The actors of one World. ``model`` is the scene's model with the actors' mocap bodies;
    ``bind`` names the MuJoCo data the actors are moved in (the camera's and the rig test's)."""

    def __init__(self, scene, settings, model=None):
        if model is not None:
            raise L2SError("episode: actors are added to the scene's own model; do not pass a model with actors set")
        self.actors = ActorSet(scene, settings)
        try:
            self.model = with_actors(scene.xml_path, self.actors)
        except ValueError as error:
            raise L2SError(f"scene {scene.name!r}: MuJoCo cannot add the actors ({str(error).splitlines()[0]})") from None
        self.mocap = actor_mocap_ids(self.model, len(self.actors))
        self.geoms = actor_geom_ids(self.model, len(self.actors))
        self.datas = ()

    @classmethod
    def of(cls, scene, settings, model=None) -> "Dynamics | None":
        """The actors configured by ``settings`` (None when there are none)."""
        return cls(scene, settings, model) if settings is not None and settings.count else None

    def bind(self, *datas) -> None:
        self.datas = datas
        self.set_step(0)

    def set_step(self, step: int) -> None:
        """Every actor where it is at exploration step ``step`` (scene time step x step span)."""
        positions, quats = self.actors.poses(self.actors.time_of_step(step))
        for data in self.datas:
            data.mocap_pos[self.mocap] = positions
            data.mocap_quat[self.mocap] = quats

    def actor_pixels(self, camera, pose) -> np.ndarray:
        """bool [H, W]: the pixels where the segmentation render at ``pose`` sees an actor."""
        return np.isin(camera.render_geom_ids(Pose.from_array(pose)), self.geoms)

    def mask(self, frame, camera, pose):
        """``frame`` with the actors' pixels dropped, so nothing of them reaches the map."""
        mask = self.actor_pixels(camera, pose)
        planar = frame.planar.copy()
        planar[mask] = np.nan
        return replace(frame, planar=planar, no_return=frame.no_return & ~mask, dropped=frame.dropped | mask)


def wrongly_occupied(scene, voxel_map) -> dict:
    """Map voxels with more evidence of being occupied than free (p > 0.5: the planner does not
    pass them) where the ground-truth solid occupancy, grown by one voxel (the discretisation's
    slack), has nothing: their count, their share of such voxels, and the count among the voxels
    the map calls occupied (p above its ``occupied_above``)."""
    truth = np.asarray(scene.occupied, dtype=bool)
    cells = voxel_map.occupied_beyond_half()
    near = np.zeros(len(cells), dtype=bool)
    high = np.asarray(truth.shape) - 1
    for offset in np.indices((3, 3, 3)).reshape(3, -1).T - 1:
        near |= truth[tuple(np.clip(cells + offset, 0, high).T)]
    wrong = cells[~near]
    confident = int(np.count_nonzero(voxel_map.states()[tuple(wrong.T)] == 2))
    return {"voxels": len(wrong), "occupied_voxels": len(cells), "fraction": len(wrong) / len(cells) if len(cells) else 0.0,
            "confident_voxels": confident}
