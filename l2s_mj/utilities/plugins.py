"""Finding a utility: a registry name, an entry point of ``l2s_mj.utilities``, or ``package.module:Class``.

``make_utility(name, **context)`` builds a utility; ``resolve_utility(spec)`` tries, in this order: the built-in registry (``UTILITIES``), the entry
points that installed distributions declare in group ``ENTRY_POINT_GROUP``, and a
``package.module:Class`` path on ``sys.path``. Anything that is not built in is a plugin: it is
made into a ``PluginUtility``, which checks every call (one score per pose, all finite) and turns
whatever the plugin raises into one ``L2SError`` line naming it. ``provenance`` says where a
utility's code came from (distribution, version, module file and its SHA-256) for the results.
"""

from __future__ import annotations

import functools
import importlib
import importlib.metadata
import inspect
from pathlib import Path

import numpy as np

from l2s_mj.errors import L2SError
from l2s_mj.io import file_sha256
from l2s_mj.plugin_classes import ClassRegistry, ResolvedClass, entry_point_distribution, entry_points_of, resolve_class
from l2s_mj.plugin_classes import is_plugin_spec as is_plugin_class_spec
from l2s_mj.plugin_classes import known_names as known_class_names
from l2s_mj.utilities.base import Utility
from l2s_mj.utilities.raycast import check_poses
from l2s_mj.utilities.registry import CONTEXT_KEYS, UTILITIES

ENTRY_POINT_GROUP = "l2s_mj.utilities"


ResolvedUtility = ResolvedClass


def _registry() -> ClassRegistry:
    return ClassRegistry("utility", UTILITIES, ENTRY_POINT_GROUP, Utility, "l2s_mj.utilities.Utility", "implement _score")


def utility_entry_points() -> dict[str, list[importlib.metadata.EntryPoint]]:
    """Entry-point name -> the entry points of group ``l2s_mj.utilities`` with that name."""
    return entry_points_of(ENTRY_POINT_GROUP)


def known_names() -> list[str]:
    """Registry names, then the entry-point names of installed plugins."""
    return known_class_names(_registry())


def is_plugin_spec(spec: str) -> bool:
    """Whether ``spec`` names a plugin: a ``module:Class`` path, or an entry point that no built-in
    name shadows."""
    return is_plugin_class_spec(spec, _registry())


def resolve_utility(spec: str) -> ResolvedUtility:
    """The class ``spec`` names: a registry name, an entry-point name or ``package.module:Class``."""
    return resolve_class(spec, _registry())


@functools.lru_cache(maxsize=1)
def _packages_distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


@functools.lru_cache(maxsize=64)
def _file_sha256(path: str, mtime_ns: int) -> str:
    return file_sha256(path)


def provenance(resolved: ResolvedUtility) -> dict:
    """Where the utility's code comes from: distribution name and version (None for a module that
    no installed distribution provides), module, module file (relative to the folder its top-level
    package lies in, as a distribution lists its files: no machine's path) and the file's SHA-256."""
    path = Path(inspect.getfile(resolved.cls)).resolve()
    if resolved.entry_point is not None:
        distribution, version = entry_point_distribution(resolved.entry_point)
    else:
        names = _packages_distributions().get(resolved.cls.__module__.split(".")[0], [])
        distribution = names[0] if names else None
        version = importlib.metadata.version(distribution) if distribution else None
    return {
        "spec": resolved.spec,
        "plugin": resolved.plugin,
        "class": f"{resolved.cls.__module__}:{resolved.cls.__qualname__}",
        "distribution": distribution,
        "version": version,
        "module_file": module_file(resolved.cls.__module__, path),
        "module_sha256": _file_sha256(str(path), path.stat().st_mtime_ns),
    }


def module_file(module: str, path: Path) -> str:
    """``path`` of ``module`` relative to the folder its top-level package lies in (``pkg/mod.py``)."""
    depth = module.count(".") + (path.stem == "__init__")
    return path.relative_to(path.parents[depth]).as_posix() if depth < len(path.parents) else path.name


class PluginUtility:
    """A plugin's utility behind checks: one finite score per pose, errors as one line naming it."""

    def __init__(self, spec: str, inner: Utility):
        self.name = spec
        self.inner = inner
        batch = getattr(inner, "rescore_batch", 1)
        if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
            raise L2SError(f"utility plugin {spec!r}: rescore_batch must be an integer >= 1, got {batch!r}")
        self.rescore_batch = int(batch)
        floor = getattr(inner, "score_floor", None)
        if floor is not None and (isinstance(floor, bool) or not isinstance(floor, (int, float, np.number))
                                  or not np.isfinite(floor)):
            raise L2SError(f"utility plugin {spec!r}: score_floor must be a finite number or None, got {floor!r}")
        self.score_floor = None if floor is None else float(floor)

    def score(self, voxel_map, poses) -> np.ndarray:
        poses = check_poses(poses)
        if len(poses) == 0:
            return np.zeros(0, dtype=np.float64)
        try:
            scores = np.asarray(self.inner.score(voxel_map, poses.copy()), dtype=np.float64)
        except L2SError as error:
            raise L2SError(f"utility plugin {self.name!r}: {error}") from None
        except Exception as error:  # anything a plugin raises becomes one line naming it
            raise L2SError(f"utility plugin {self.name!r}: score raised {type(error).__name__}: {error}") from None
        if scores.shape != (len(poses),):
            raise L2SError(f"utility plugin {self.name!r}: returned scores of shape {list(scores.shape)} "
                           f"for {len(poses)} poses (expected [{len(poses)}])")
        bad = int(np.count_nonzero(~np.isfinite(scores)))
        if bad:
            raise L2SError(f"utility plugin {self.name!r}: returned {bad} NaN or infinite scores "
                           f"of {len(poses)}")
        return scores


def construct(resolved: ResolvedUtility, context: dict):
    """An instance of the resolved class from the context keys its ``__init__`` names; a plugin's
    comes wrapped in ``PluginUtility``."""
    accepted = inspect.signature(resolved.cls.__init__).parameters
    arguments = {key: value for key, value in context.items() if key in accepted}
    if not resolved.plugin:
        return resolved.cls(**arguments)
    try:
        inner = resolved.cls(**arguments)
    except L2SError as error:
        raise L2SError(f"utility plugin {resolved.spec!r}: {error}") from None
    except Exception as error:  # a plugin's constructor may raise anything
        raise L2SError(f"utility plugin {resolved.spec!r}: construction raised {type(error).__name__}: {error}") from None
    return PluginUtility(resolved.spec, inner)


def utility_class(name: str):
    """The class ``name`` names (built in or a plugin); an unknown name -> L2SError listing the known ones."""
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
    return construct(resolve_utility(name), context)
