"""Scenes from the sionna-rt OpenStreetMap data: crop, terrain, licence."""

import re

import mujoco
import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.scenes import SCENES_ROOT, load_scene
from l2s_mj.scenes.build import BuildOptions, build_recipe
from l2s_mj.scenes.hulls import collision_hulls
from l2s_mj.scenes.osm import OSM_SCENES, osm_recipe


def test_osm_paris_crop_selects_buildings_around_the_centre():
    recipe = osm_recipe("osm_paris", size=120.0)
    assert recipe.parts and recipe.terrain is None
    centres = np.array([p.bounds.mean(axis=0)[:2] for p in recipe.parts])
    assert np.all(np.abs(centres) <= 60.0 + 1e-6)
    assert "ODbL" in recipe.licence and "OpenStreetMap" in recipe.source
    with pytest.raises(L2SError, match="size must be at least"):
        osm_recipe("osm_paris", size=-5.0)


def test_small_osm_scene_builds(tmp_path):
    recipe = osm_recipe("osm_paris", size=60.0)
    options = BuildOptions()
    scene = load_scene(build_recipe(recipe, tmp_path / "osm", options, tmp_path / "c"))
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    counts = scene.meta["counts"]
    assert counts["parts"] == len(recipe.parts) and counts["hulls"] >= counts["parts"]
    assert model.ngeom >= counts["parts"] + counts["hulls"]
    assert "ODbL" in (scene.dir / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(OSM_SCENES))
def test_osm_hulls_count_what_the_committed_readme_says(tmp_path, name):
    """The hulls alone (seconds; eval/check_scene_readmes.py rebuilds the whole scene): a library
    release that splits footprints otherwise (manifold3d 4.0.0: osm_munich 324, not 313) fails here."""
    readme = (SCENES_ROOT / name / "README.md").read_text()
    committed = int(re.search(r"^\| collision hulls \| ([\d,]+) \|$", readme, re.MULTILINE)[1].replace(",", ""))
    report = collision_hulls(osm_recipe(name).parts, tmp_path)
    assert sum(map(len, report.hulls)) == committed, f"{name}: hull count differs from its README"
