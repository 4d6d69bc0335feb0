"""A wheel also carries the committed files of the catalogue scenes (``scenes_mjcf/NAME/``: README.md,
recipe.json, starts.json; not the imported ones) as package data in ``l2s_mj/data/catalogue/``,
where an installed ``l2s_mj.scenes`` finds them (``catalogue_source``). Everything else is in
pyproject.toml."""

import json
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

COMMITTED = ("README.md", "recipe.json", "starts.json")


class BuildPyWithCatalogue(build_py):
    def run(self):
        super().run()
        target = Path(self.build_lib) / "l2s_mj" / "data" / "catalogue"
        for recipe in sorted(Path("scenes_mjcf").glob("*/recipe.json")):
            if json.loads(recipe.read_text()).get("generator") == "import":
                continue
            folder = target / recipe.parent.name
            folder.mkdir(parents=True, exist_ok=True)
            for name in COMMITTED:
                if (recipe.parent / name).is_file():
                    shutil.copyfile(recipe.parent / name, folder / name)


setup(cmdclass={"build_py": BuildPyWithCatalogue})
