"""The package's structure: no import circles between files, no import from a lower room into a
higher one, and imports inside functions only for the heavy optional modules (read from the code)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "l2s_mj"
# The rooms from the bottom up: a room imports only rooms on its floor's left or on lower floors
# (rooms on one floor import each other not at all). "l2s_mj" is the package's face (its version).
FLOORS = (
    ("l2s_mj", "errors"),
    ("geometry", "io", "plugin_classes"),
    ("executor",),
    ("scenes",),
    ("sensor", "mapping"),
    ("scorenet",),
    ("utilities", "planning"),
    ("starts", "episode_log"),
    ("episode",),
    ("learning",),
    ("benchmark",),
    ("cli",),
    ("__main__",),
)
# What an import inside a function may load: modules that are slow to import or needed on few paths.
HEAVY = ("torch", "ray", "rerun", "h5py", "matplotlib", "coacd", "mujoco.rendering",
         "l2s_mj.scorenet", "l2s_mj.learning.evaluate", "l2s_mj.learning.train", "l2s_mj.learning.campaign")


def _modules() -> dict[str, tuple[Path, ast.Module]]:
    """Module name -> (file, syntax tree) for every file of the package."""
    modules = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules[".".join(parts)] = (path, ast.parse(path.read_text()))
    return modules


def _imports(tree: ast.Module, modules) -> set[str]:
    """The package's modules a file imports (``from package import submodule`` names the submodule)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for alias in node.names:
                submodule = f"{node.module}.{alias.name}"
                found.add(submodule if submodule in modules else node.module)
    return found & set(modules)


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _graph():
    modules = _modules()
    return {name: _imports(tree, modules) for name, (_, tree) in modules.items()}


def test_no_import_circle_between_files():
    graph = _graph()
    state, circles = {}, []

    def visit(module, path):
        state[module] = "open"
        for target in sorted(graph[module]):
            if state.get(target) == "open":
                circles.append(path[path.index(target):] + [target])
            elif target not in state:
                visit(target, path + [target])
        state[module] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert circles == []


def test_no_room_imports_a_higher_room():
    graph = _graph()
    floor = {room: level for level, rooms in enumerate(FLOORS) for room in rooms}
    assert {_room(module) for module in graph} == set(floor), "a new room: give it a floor in FLOORS"
    upward = sorted(f"{module} -> {target}" for module, targets in graph.items() for target in targets
                    if _room(module) != _room(target) and floor[_room(target)] >= floor[_room(module)])
    assert upward == []


def test_imports_inside_functions_are_heavy_modules_with_a_reason():
    found = {}
    for name, (path, tree) in _modules().items():
        text = path.read_text().splitlines()
        for function in ast.walk(tree):
            if not isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(function):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    target = node.module if isinstance(node, ast.ImportFrom) else node.names[0].name
                    heavy = any(target == module or target.startswith(module + ".") for module in HEAVY)
                    reason = any("#" in line for line in text[node.lineno - 1:node.end_lineno])
                    found[f"{name}:{node.lineno} {target}"] = heavy and reason
    assert [place for place, fine in found.items() if not fine] == []
    assert len(found) <= 40
