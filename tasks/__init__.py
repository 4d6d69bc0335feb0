"""A source checkout's short name for ``l2s_mj_tasks`` (the installed package): ``import tasks`` and
``tasks.explore`` are those very modules, not copies. Not part of the wheel."""

import sys

import l2s_mj_tasks
from l2s_mj_tasks import TASKS, explore, load

sys.modules[f"{__name__}.explore"] = explore

__all__ = ["TASKS", "explore", "l2s_mj_tasks", "load"]
