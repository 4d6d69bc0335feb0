"""Many-city datagen and the evaluation split: new layouts from randomised seeds, evaluation scenes refused."""

import json

import pytest
import torch

from l2s_mj.errors import L2SError
from l2s_mj.learning.cities import EVALUATION_SCENES, TRAINING_STYLES, CitiesConfig, check_training_scene, run_cities
from l2s_mj.learning.dataset import DatasetManifest, ShardedDataset, write_shard
from l2s_mj.learning.train import TrainConfig, train
from l2s_mj.scenes.osm import OSM_SCENES
from tests.test_learning_train import GRID, MAP_CONFIG, SMALL_NET, synthetic_episode

CITIES_TOML = """
[cities]
styles = ["washington2"]
per_style = 1
size = 60.0
catalogue = []
osm = []
[datagen]
samples = 10
steps = 1
width = 80
height = 60
"""


def scene_dataset(root, identity, episodes=3):
    manifest = DatasetManifest.open_or_create(root, MAP_CONFIG, scene=identity)
    for episode in range(episodes):
        manifest.add(write_shard(root, synthetic_episode(identity["name"], episode, 32)), input_shape=(6, *GRID))


def test_the_split_holds_out_an_osm_city_and_three_200m_procedural_cities():
    from l2s_mj.learning.cities import _generator_defaults

    assert any(name in OSM_SCENES for name in EVALUATION_SCENES)
    procedural = [name for name in EVALUATION_SCENES if name not in OSM_SCENES]
    assert len(procedural) >= 3 and all(_generator_defaults(name)[1] == 200.0 for name in procedural)
    config = CitiesConfig(samples=1000, per_style=4)
    cities = config.cities()
    names = [city["name"] for city in cities]
    assert len(set(names)) == len(names) == 4 * len(TRAINING_STYLES) + 3
    assert not set(names) & set(EVALUATION_SCENES)
    assert cities == CitiesConfig(samples=1000, per_style=4).cities()
    assert {city["seed"] for city in cities if "seed" in city} != \
        {city["seed"] for city in CitiesConfig(samples=1000, per_style=4, seed=1).cities() if "seed" in city}
    assert config.samples_per_city() * len(cities) >= 1000


def test_a_training_scene_in_the_evaluation_set_is_refused():
    check_training_scene({"name": "paris_s77", "generator": "paris", "seed": 77, "size": 200.0}, "x")
    with pytest.raises(L2SError, match="scene 'osm_munich' is the evaluation scene 'osm_munich'"):
        check_training_scene({"name": "osm_munich"}, "train: dataset d")
    with pytest.raises(L2SError, match="'renamed' has the generator, seed and size of the evaluation scene 'paris'"):
        check_training_scene({"name": "renamed", "generator": "paris", "seed": 3, "size": 200.0}, "x")
    with pytest.raises(L2SError, match="has the contents of the evaluation scene 'neighborhood'"):
        check_training_scene({"name": "copy", "fingerprint": "abc"}, "x", {"abc": "neighborhood"})
    with pytest.raises(L2SError, match="styles 'tokyo'"):
        CitiesConfig(samples=10, styles=("tokyo",))
    with pytest.raises(L2SError, match="osm 'paris'"):
        CitiesConfig(samples=10, osm=("paris",))


def test_train_refuses_an_evaluation_scene_dataset(tmp_path, capsys):
    from l2s_mj.cli import main

    torch.set_num_threads(1)
    scene_dataset(tmp_path / "city", {"name": "washington2_s5", "generator": "washington2", "seed": 5, "size": 200.0})
    scene_dataset(tmp_path / "munich", {"name": "osm_munich"})
    out = tmp_path / "model.pt"
    assert main(["train", "--data", str(tmp_path / "city"), str(tmp_path / "munich"), "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "osm_munich" in err and "never enter training data" in err and len(err.splitlines()) == 1
    assert not out.exists()
    config = TrainConfig(batch_size=16, max_epochs=1, net=SMALL_NET, allow_evaluation_scenes=True)
    train([tmp_path / "city", tmp_path / "munich"], out, config, progress=False)
    from l2s_mj.scorenet import load_checkpoint

    assert load_checkpoint(out)[1].extra["evaluation_split"]["enforced"] is False


def test_datagen_cities_builds_new_layouts_and_records_their_identity(tmp_path):
    (tmp_path / "cities.toml").write_text(CITIES_TOML)
    config = CitiesConfig.from_toml(tmp_path / "cities.toml")
    (city,) = config.cities()
    result = run_cities(config, tmp_path / "out", workers=1, progress=False)
    assert result["samples"] >= 10
    manifest = DatasetManifest.load(tmp_path / "out" / "data" / city["name"])
    assert manifest.scene["generator"] == "washington2" and manifest.scene["seed"] == city["seed"]
    assert manifest.scene["size"] == 60.0 and len(manifest.scene["fingerprint"]) == 16
    assert (tmp_path / "out" / "scenes" / city["name"] / "scene.xml").is_file()
    assert len(ShardedDataset(tmp_path / "out" / "data" / city["name"])) == manifest.samples
    again = run_cities(config, tmp_path / "out", workers=1, progress=False)
    assert again["samples"] == result["samples"]
    recorded = json.loads((tmp_path / "out" / "cities.json").read_text())
    assert recorded["cities"] == [city]
    with pytest.raises(L2SError, match="other cities settings"):
        run_cities(CitiesConfig.from_toml(tmp_path / "cities.toml", seed=3), tmp_path / "out", workers=1,
                   progress=False)
    (tmp_path / "bad.toml").write_text("[cities]\nstyle = ['paris']\n")
    with pytest.raises(L2SError, match="unknown key"):
        CitiesConfig.from_toml(tmp_path / "bad.toml", samples=5)


def test_the_checkpoint_readme_regenerates_a_cities_run(tmp_path):
    from l2s_mj.learning.cities import cities_command

    (tmp_path / "cities.toml").write_text(CITIES_TOML)
    config = CitiesConfig.from_toml(tmp_path / "cities.toml", samples=40)
    run_cities(config, tmp_path / "out", workers=1, progress=False)
    torch.set_num_threads(1)
    folders = sorted((tmp_path / "out" / "data").iterdir())
    train(folders, tmp_path / "model.pt", TrainConfig(batch_size=8, max_epochs=1), progress=False)
    readme = (tmp_path / "model.README.md").read_text()
    command = cities_command(tmp_path / "out")
    assert command in readme and "l2s datagen --scene" not in readme
    toml_text = command.split("<<'EOF'\n", 1)[1].split("\nEOF", 1)[0]
    (tmp_path / "again.toml").write_text(toml_text)
    assert CitiesConfig.from_toml(tmp_path / "again.toml").to_dict() == config.to_dict()


def test_natural_terrain_is_a_style_new_layouts_are_drawn_of(tmp_path):
    from l2s_mj.learning.campaign import CampaignConfig, CitiesSection, episode_plan
    from l2s_mj.learning.cities import STYLES, build_city, city_seed
    from l2s_mj.scenes import read_scene

    assert STYLES[:len(TRAINING_STYLES)] == TRAINING_STYLES and "terrain_medium" in STYLES
    assert city_seed(0, "terrain_medium", 0) not in {city_seed(0, style, 0) for style in TRAINING_STYLES}
    config = CampaignConfig(cities=CitiesSection(styles=("washington2", "terrain_medium"), fixed=(), size=40.0,
                                                 episodes_per_layout=1))
    city = episode_plan(config, 1)["city"]
    assert city == {"name": f"terrain_medium_s{city_seed(0, 'terrain_medium', 0)}", "style": "terrain_medium",
                    "seed": city_seed(0, "terrain_medium", 0)}
    scene = read_scene(build_city(city, 40.0, tmp_path))
    assert scene.name == city["name"] and len(scene.surface_flat) > 0
    assert CitiesConfig(samples=10, styles=("terrain_medium",), per_style=1, catalogue=(), osm=()).cities()[0]["style"] \
        == "terrain_medium"
    with pytest.raises(L2SError, match="style 'forest' is not one of"):
        CampaignConfig(cities=CitiesSection(styles=("forest",)))
