"""Scenes from the sionna-rt OpenStreetMap data: crop, terrain, licence."""

import mujoco
import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.scenes import load_scene
from l2s_mj.scenes.build import BuildOptions, build_recipe
from l2s_mj.scenes.osm import osm_recipe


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
