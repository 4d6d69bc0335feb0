"""One exploration episode (paper section 4.4), the loop shared by ``l2s explore``, datagen, the
dm_control task and the benchmark.

``World`` holds a scene, its depth camera, the map and the rig collision check; ``Explorer`` adds
the candidate set and greedy selection and advances one step at a time (``reset``,
``candidates``, ``select``, ``step``); ``run_episode`` drives an ``Explorer`` greedily for
t = 0..steps and returns a ``Trace``; ``replay`` re-integrates a trace's viewpoints with
noise-free depth (the paper's noise protocol).

The package's files say what they hold: ``config`` (``EpisodeConfig``), ``trace`` (``Trace``),
``world`` (``World``, ``RigCollision``), ``explorer`` (``Explorer``, ``StepState``,
``run_episode``) and ``replay``.
"""

from l2s_mj.episode.config import MAX_IMAGE_SIDE, MAX_SEED, MAX_START_INDEX, MAX_STEPS, EpisodeConfig
from l2s_mj.episode.explorer import PHASES, Explorer, Observer, StepState, run_episode
from l2s_mj.episode.replay import replay, replay_efficiency
from l2s_mj.episode.trace import TRACE_VERSION, Trace
from l2s_mj.episode.world import RigCollision, World

__all__ = [
    "MAX_IMAGE_SIDE", "MAX_SEED", "MAX_START_INDEX", "MAX_STEPS", "PHASES", "TRACE_VERSION", "EpisodeConfig",
    "Explorer", "Observer", "RigCollision", "StepState", "Trace", "World", "replay", "replay_efficiency",
    "run_episode",
]
