"""The registry of utilities: name -> class path, and the context keys a utility may ask for.

``UTILITIES`` maps each built-in name to ``"module:Class"``; the module is imported only when the
utility is made, so listing names stays cheap (``learned`` imports torch). ``name`` may also be a
plugin: an entry point of group ``l2s_mj.utilities`` or a ``package.module:Class`` path;
``plugins.make_utility(name, **context)`` builds one.
"""

from __future__ import annotations

ORACLE, LEARNED, RANDOM = "oracle", "learned", "random"  # the keys other rooms single out
UTILITIES: dict[str, str] = {
    ORACLE: "l2s_mj.utilities.oracle:OracleUtility",
    "frontier": "l2s_mj.utilities.frontier:FrontierUtility",
    "proximity_count": "l2s_mj.utilities.proximity_count:ProximityCountUtility",
    "average_entropy": "l2s_mj.utilities.average_entropy:AverageEntropyUtility",
    "occlusion_aware": "l2s_mj.utilities.occlusion_aware:OcclusionAwareUtility",
    "unobserved_voxel": "l2s_mj.utilities.unobserved_voxel:UnobservedVoxelUtility",
    "rear_side_voxel": "l2s_mj.utilities.rear_side_voxel:RearSideVoxelUtility",
    "rear_side_entropy": "l2s_mj.utilities.rear_side_entropy:RearSideEntropyUtility",
    "vasquez_gomez_area_factor": "l2s_mj.utilities.vasquez_gomez_area_factor:VasquezGomezAreaFactorUtility",
    RANDOM: "l2s_mj.utilities.random_baseline:RandomUtility",
    LEARNED: "l2s_mj.utilities.learned:LearnedUtility",
}

CONTEXT_KEYS = (
    "camera_spec", "stride", "max_range", "free_below", "occupied_above",
    "surface_flat", "ray_source", "checkpoint", "device", "inference_dtype", "seed",
)


def utility_name(cls: type) -> str:
    """The registry key of a utility class (a class outside the registry: its ``module:Class`` path)."""
    path = f"{cls.__module__}:{cls.__qualname__}"
    return next((name for name, target in UTILITIES.items() if target == path), path)
