"""dm_control-suite-style exploration tasks: a registry and ``load(scene, ...)``.

    import l2s_mj_tasks as tasks   # in a source checkout also ``import tasks`` (the folder tasks/)
    env = tasks.load("default", noise="none", steps=200, seed=0)   # dm_control.rl.control.Environment

Installed as ``l2s_mj_tasks`` so that the distribution claims no generic top-level name.
"""

from __future__ import annotations

import importlib
import importlib.util

from l2s_mj.errors import L2SError

GYM_ID = "l2s_mj/Explore-v0"  # the Gymnasium id of the explore task (l2s_mj_tasks.gym)
TASKS = {
    "explore": "l2s_mj_tasks.explore:make",
}


def load(scene: str, task: str = "explore", **kwargs):
    """Build task ``task`` on ``scene``; kwargs go to the task's ``make`` (noise, steps, seed, utility,
    camera, ...; each one left out keeps the task's default)."""
    if task not in TASKS:
        raise L2SError(f"task: unknown name {task!r} (known: {', '.join(TASKS)})")
    module_name, function = TASKS[task].split(":")
    make = getattr(importlib.import_module(module_name), function)
    return make(scene, **kwargs)


def _register_gymnasium() -> None:
    """Register ``GYM_ID`` (``l2s_mj_tasks.gym``) with Gymnasium when it is installed."""
    if importlib.util.find_spec("gymnasium") is None:
        return
    from gymnasium.envs.registration import register, registry  # optional: the [gym] extra

    if GYM_ID not in registry:
        register(id=GYM_ID, entry_point="l2s_mj_tasks.gym:ExploreEnv")


_register_gymnasium()
