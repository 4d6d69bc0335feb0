"""View utilities: score candidate poses against the current map.

Every utility has ``score(map, poses [K, 6] (x, y, z, yaw, pitch, roll deg)) -> float64 [K]``;
``make_utility(name, **context)`` builds one from the episode's context.
"""

from l2s_mj.utilities.base import RayUtility, Utility
from l2s_mj.utilities.plugins import make_utility
from l2s_mj.utilities.registry import UTILITIES

__all__ = ["UTILITIES", "RayUtility", "Utility", "make_utility"]
