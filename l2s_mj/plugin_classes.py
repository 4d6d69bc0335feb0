"""Finding a class by name: a built-in registry entry, an entry point of a group, or ``package.module:Class``.

The utility registry (``l2s_mj.utilities.plugins``) and the planner registry
(``l2s_mj.planning.registry``) both resolve their names here, in this order: the built-in
registry (name -> ``"module:Class"``), the entry points installed distributions declare in the
registry's group, and a ``package.module:Class`` path on ``sys.path``. Anything not built in is a
plugin. Every failure is one ``L2SError`` line naming the spec.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
from dataclasses import dataclass

from l2s_mj.errors import L2SError


@dataclass(frozen=True)
class ClassRegistry:
    """What a kind of plugin is: its word in messages, built-in names, entry-point group, base class."""

    kind: str
    builtin: dict
    group: str
    base: type
    base_name: str
    abstract_hint: str


@dataclass(frozen=True)
class ResolvedClass:
    """A spec and the class it names; ``plugin`` is False for the built-in registry."""

    spec: str
    cls: type
    plugin: bool
    entry_point: importlib.metadata.EntryPoint | None = None


def entry_points_of(group: str) -> dict[str, list[importlib.metadata.EntryPoint]]:
    """Entry-point name -> the entry points of ``group`` with that name."""
    found: dict[str, list] = {}
    for entry_point in importlib.metadata.entry_points(group=group):
        found.setdefault(entry_point.name, []).append(entry_point)
    return found


def known_names(registry: ClassRegistry) -> list[str]:
    """Registry names, then the entry-point names of installed plugins."""
    return list(registry.builtin) + [name for name in entry_points_of(registry.group) if name not in registry.builtin]


def is_plugin_spec(spec: str, registry: ClassRegistry) -> bool:
    """Whether ``spec`` names a plugin: a ``module:Class`` path, or an entry point no built-in name shadows."""
    return spec not in registry.builtin and (":" in spec or spec in entry_points_of(registry.group))


def entry_point_distribution(entry_point) -> tuple[str | None, str | None]:
    dist = getattr(entry_point, "dist", None)
    return (dist.metadata["Name"], dist.version) if dist is not None else (None, None)


def import_class(spec: str, target: str, registry: ClassRegistry) -> type:
    """The class ``module:attribute`` (``target``) names; must be a concrete subclass of the registry's base."""
    kind = registry.kind
    module_name, _, attribute = target.partition(":")
    if not module_name or not attribute:
        raise L2SError(f"{kind} plugin {spec!r}: expected 'package.module:Class', got {target!r}")
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # a plugin may fail to import in any way; report it as one line
        raise L2SError(f"{kind} plugin {spec!r}: cannot import module {module_name!r} "
                       f"({type(error).__name__}: {error})") from None
    obj = module
    for part in attribute.split("."):
        if not hasattr(obj, part):
            raise L2SError(f"{kind} plugin {spec!r}: module {module_name!r} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    if not (inspect.isclass(obj) and issubclass(obj, registry.base)):
        raise L2SError(f"{kind} plugin {spec!r}: {target} is not a subclass of {registry.base_name} "
                       f"(got {type(obj).__name__} {obj!r:.60})")
    if inspect.isabstract(obj):
        raise L2SError(f"{kind} plugin {spec!r}: {target} is abstract ({registry.abstract_hint})")
    return obj


def resolve_class(spec: str, registry: ClassRegistry) -> ResolvedClass:
    """The class ``spec`` names: a registry name, an entry-point name or ``package.module:Class``."""
    kind, group = registry.kind, registry.group
    if not isinstance(spec, str) or not spec:
        raise L2SError(f"{kind}: expected a name or 'package.module:Class', got {spec!r}")
    if spec in registry.builtin:
        return ResolvedClass(spec, import_class(spec, registry.builtin[spec], registry), plugin=False)
    if ":" in spec:
        return ResolvedClass(spec, import_class(spec, spec, registry), plugin=True)
    entry_points = entry_points_of(group).get(spec, [])
    if len(entry_points) > 1:
        owners = ", ".join(sorted(str(entry_point_distribution(ep)[0]) for ep in entry_points))
        raise L2SError(f"{kind} plugin {spec!r}: entry point of group {group!r} declared by "
                       f"several distributions ({owners}); name one by 'package.module:Class'")
    if not entry_points:
        raise L2SError(f"{kind}: unknown name {spec!r} (known: {', '.join(known_names(registry))}; or a plugin "
                       f"'package.module:Class', or an entry point of group {group!r})")
    entry_point = entry_points[0]
    return ResolvedClass(spec, import_class(spec, entry_point.value, registry), plugin=True, entry_point=entry_point)
