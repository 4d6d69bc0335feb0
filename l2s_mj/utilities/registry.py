"""The registry of utilities and ``make_utility(name, **context)``.

``UTILITIES`` maps each name to ``"module:Class"``; the module is imported only when the
utility is made, so listing names stays cheap (``learned`` imports torch).
"""

from __future__ import annotations

import importlib
import inspect

from l2s_mj.errors import L2SError

UTILITIES: dict[str, str] = {
    "oracle": "l2s_mj.utilities.oracle:OracleUtility",
    "frontier": "l2s_mj.utilities.frontier:FrontierUtility",
    "proximity_count": "l2s_mj.utilities.proximity_count:ProximityCountUtility",
    "average_entropy": "l2s_mj.utilities.average_entropy:AverageEntropyUtility",
    "occlusion_aware": "l2s_mj.utilities.occlusion_aware:OcclusionAwareUtility",
    "unobserved_voxel": "l2s_mj.utilities.unobserved_voxel:UnobservedVoxelUtility",
    "rear_side_voxel": "l2s_mj.utilities.rear_side_voxel:RearSideVoxelUtility",
    "rear_side_entropy": "l2s_mj.utilities.rear_side_entropy:RearSideEntropyUtility",
    "vasquez_gomez_area_factor": "l2s_mj.utilities.vasquez_gomez_area_factor:VasquezGomezAreaFactorUtility",
    "random": "l2s_mj.utilities.random_baseline:RandomUtility",
    "learned": "l2s_mj.utilities.learned:LearnedUtility",
}

CONTEXT_KEYS = (
    "camera_spec", "stride", "max_range", "free_below", "occupied_above",
    "surface_flat", "ray_source", "checkpoint", "device", "bfloat16", "seed",
)


def utility_class(name: str):
    """The class registered under ``name``; an unknown name -> L2SError listing the known ones."""
    if name not in UTILITIES:
        raise L2SError(f"utility: unknown name '{name}' (known: {', '.join(UTILITIES)})")
    module_name, class_name = UTILITIES[name].split(":")
    return getattr(importlib.import_module(module_name), class_name)


def make_utility(name: str, **context):
    """Build utility ``name`` from the episode's context; each takes the keys it needs.

    Context keys: camera_spec, stride, max_range, free_below, occupied_above (ray-cast
    utilities); surface_flat, ray_source (oracle); checkpoint, device, bfloat16 (learned);
    seed (random). A key outside this list -> L2SError (it is most likely a typo).
    """
    unknown = sorted(set(context) - set(CONTEXT_KEYS))
    if unknown:
        raise L2SError(f"utility {name}: unknown context keys {unknown} (accepted: {', '.join(CONTEXT_KEYS)})")
    cls = utility_class(name)
    accepted = inspect.signature(cls.__init__).parameters
    return cls(**{key: value for key, value in context.items() if key in accepted})
