"""The committed scene READMEs and recipes are what a build of the scene writes (the cheap
procedural scenes here, the OSM scenes' hull counts in test_scenes_osm.py; every catalogue scene
in eval/check_scene_readmes.py)."""

import pytest

from l2s_mj.scenes import SCENES_ROOT, build_scene

CHEAP_SCENES = ["default", "paris_small", "terrain_small"]


@pytest.mark.parametrize("name", CHEAP_SCENES)
def test_committed_readme_matches_a_build(tmp_path, name):
    built = build_scene(name, tmp_path / name, cache_dir=tmp_path / "cache")
    for file in ("README.md", "recipe.json"):
        assert (built / file).read_text() == (SCENES_ROOT / name / file).read_text(), f"{name}/{file}: rebuild and commit it"
