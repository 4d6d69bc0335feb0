"""The registry of utilities and ``make_utility(name, **context)``.

``UTILITIES`` maps each built-in name to ``"module:Class"``; the module is imported only when the
utility is made, so listing names stays cheap (``learned`` imports torch). ``name`` may also be a
plugin: an entry point of group ``l2s_mj.utilities`` or a ``package.module:Class`` path (see
``plugins``).
"""

from __future__ import annotations

from l2s_mj.errors import L2SError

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

_NAMES = {path: name for name, path in UTILITIES.items()}

CONTEXT_KEYS = (
    "camera_spec", "stride", "max_range", "free_below", "occupied_above",
    "surface_flat", "ray_source", "checkpoint", "device", "inference_dtype", "seed",
)


def utility_name(cls: type) -> str:
    """The registry key of a utility class (a class outside the registry: its ``module:Class`` path)."""
    path = f"{cls.__module__}:{cls.__qualname__}"
    return _NAMES.get(path, path)


def utility_class(name: str):
    """The class ``name`` names (built in or a plugin); an unknown name -> L2SError listing the known ones."""
    from l2s_mj.utilities.plugins import resolve_utility

    return resolve_utility(name).cls


def make_utility(name: str, **context):
    """Build utility ``name`` from the episode's context; each takes the keys it needs.

    Context keys: camera_spec, stride, max_range, free_below, occupied_above (ray-cast
    utilities); surface_flat, ray_source (oracle); checkpoint, device, inference_dtype (learned);
    seed (random). A key outside this list -> L2SError (it is most likely a typo).
    """
    unknown = sorted(set(context) - set(CONTEXT_KEYS))
    if unknown:
        raise L2SError(f"utility {name}: unknown context keys {unknown} (accepted: {', '.join(CONTEXT_KEYS)})")
    from l2s_mj.utilities.plugins import construct, resolve_utility

    return construct(resolve_utility(name), context)
