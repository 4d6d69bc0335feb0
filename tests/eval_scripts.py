"""Load an ``eval/`` script as a module (the scripts are files, not a package)."""

import importlib.util
from pathlib import Path

EVAL = Path(__file__).resolve().parents[1] / "eval"


def load_eval_script(name: str):
    """``eval/NAME.py`` as a module."""
    spec = importlib.util.spec_from_file_location(name, EVAL / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
