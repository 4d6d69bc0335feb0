"""Replay: a trace's viewpoints re-integrated with noise-free depth (the paper's noise protocol)."""

from __future__ import annotations

import numpy as np

from l2s_mj.episode.config import EpisodeConfig
from l2s_mj.episode.trace import Trace
from l2s_mj.episode.world import World
from l2s_mj.errors import L2SError
from l2s_mj.sensor.noises import NOISE_FREE
from l2s_mj.starts import scene_fingerprint


def replay(trace: Trace, scene: str | None = None) -> np.ndarray:
    """ObsSurf(M_t) of the trace's viewpoints re-integrated with noise-free depth."""
    config_values = dict(trace.config)
    config_values.update(noise=NOISE_FREE, rerun_path=None)
    if scene is not None:
        config_values["scene"] = scene
    try:
        config = EpisodeConfig(**config_values)
    except TypeError as error:
        raise L2SError(f"trace: its config does not fit this version ({error})") from None
    world = World(config)
    try:
        if world.scene.name != trace.scene or scene_fingerprint(world.scene) != trace.scene_fingerprint:
            raise L2SError(f"trace of scene {trace.scene!r} does not match scene {world.scene.name!r} "
                           "(different name or contents)")
        world.reset_map(trace.poses[0])
        curve = []
        for step, pose in enumerate(trace.poses):
            world.set_step(step)
            _, rays, _ = world.measure(pose, step)
            world.integrate(rays)
            curve.append(world.obs_surf())
        return np.asarray(curve)
    finally:
        world.close()


def replay_efficiency(trace: Trace, scene: str | None = None) -> float:
    """Efficiency (sum_t ObsSurf) of the trace's viewpoints under noise-free depth."""
    return float(np.sum(replay(trace, scene)))
