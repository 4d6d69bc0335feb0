"""``l2s bench --add``: stored episodes whose key matches are reused, only the added utility runs,
its paired differences against each utility are printed; a key that moved is named with why."""

import json

import pytest
from bench_toml import config_toml

from l2s_mj.benchmark.digests import KEY_VERSION
from l2s_mj.cli import main

TINY = {"name": "tiny_add", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 2, "rerun": False,
        "episode": {"steps": 2, "camera": {"width": 80, "height": 60}}}


@pytest.fixture(scope="module")
def baselines(tmp_path_factory):
    home = tmp_path_factory.mktemp("add")
    (home / "tiny.toml").write_text(config_toml(TINY))
    assert main(["bench", "--config", str(home / "tiny.toml"), "--out", str(home / "base"), "--workers", "1",
                 "--quiet"]) == 0
    return home


def test_only_the_added_utility_runs_and_is_paired_with_each_baseline(baselines, tmp_path, capsys):
    capsys.readouterr()
    code = main(["bench", "--config", str(baselines / "tiny.toml"), "--add", "random", "--baselines",
                 str(baselines / "base"), "--out", str(tmp_path / "added"), "--workers", "1", "--quiet"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "4 stored episodes of" in err and "no longer matches" not in err
    assert "random minus each utility" in out and out.count("(n=2)") == 4  # vs frontier and oracle, two metrics
    results = json.loads((tmp_path / "added" / "results.json").read_text())
    stored = json.loads((baselines / "base" / "results.json").read_text())
    assert results["episodes_run"] == 2 and set(results["against"]["random"]["pooled"]) == {"frontier", "oracle"}
    reused = [row for row in results["episodes"] if row["utility"] != "random"]
    assert reused == stored["episodes"]
    assert "## Added utility `random` against each utility" in (tmp_path / "added" / "report.md").read_text()


def test_a_stored_key_that_moved_is_named_with_its_reason_and_runs_again(baselines, tmp_path, capsys):
    stored = json.loads((baselines / "base" / "results.json").read_text())
    stored["key_inputs"]["scenes"]["default"]["scene_xml_sha256"] = "0" * 64
    for row in stored["episodes"]:
        if row["utility"] == "frontier" and row["start_index"] == 1:
            row["key"] = "0" * 16
    (tmp_path / "results.json").write_text(json.dumps(stored))
    capsys.readouterr()
    code = main(["bench", "--config", str(baselines / "tiny.toml"), "--add", "random", "--baselines",
                 str(tmp_path / "results.json"), "--out", str(tmp_path / "added"), "--workers", "1", "--quiet"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "3 stored episodes" in err
    assert "default/frontier starts 1: key no longer matches: scene.xml 000000000000 -> " in err
    assert json.loads((tmp_path / "added" / "results.json").read_text())["episodes_run"] == 3


@pytest.mark.parametrize("recorded", [None, 1])
def test_stored_results_of_another_key_version_are_refused_in_one_line(baselines, tmp_path, capsys, recorded):
    stored = json.loads((baselines / "base" / "results.json").read_text())
    if recorded is None:  # results written before the key version was recorded
        del stored["key_inputs"]
    else:
        stored["key_inputs"]["key_version"] = recorded
    (tmp_path / "results.json").write_text(json.dumps(stored))
    code = main(["bench", "--config", str(baselines / "tiny.toml"), "--add", "random", "--baselines",
                 str(tmp_path / "results.json"), "--out", str(tmp_path / "added"), "--workers", "1", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert f"made with job key version 1 and this l2s_mj makes version {KEY_VERSION}" in err
    assert "l2s bench --config tiny_add --out DIR" in err
    assert not (tmp_path / "added").exists()


@pytest.mark.parametrize("argv, message", [
    (["--add", "frontier"], "already in config"),
    (["--add", "no_such_utility"], "no_such_utility"),
    (["--baselines", "{base}"], "--baselines needs --add"),
    (["--add", "random", "--baselines", "{missing}"], "no stored results"),
])
def test_bad_add_arguments_are_one_line_and_exit_2(baselines, tmp_path, capsys, argv, message):
    argv = [a.format(base=baselines / "base", missing=tmp_path / "missing") for a in argv]
    if "--baselines" not in argv:
        argv += ["--baselines", str(baselines / "base")]
    code = main(["bench", "--config", str(baselines / "tiny.toml"), *argv, "--out", str(tmp_path / "added")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "added").exists()


def test_the_named_configs_are_package_data():
    from l2s_mj.benchmark.config import CONFIG_DIR, config_names, load_config

    assert CONFIG_DIR.parent.name == "benchmark" and {"quick", "catalogue", "paper"} <= set(config_names())
    assert "cities_1m" not in config_names()  # a datagen-cities config, not a bench config
    assert load_config("catalogue").scenes[-1] == "osm_sanfrancisco"
