"""Rerun recordings: ``rerun rrd verify`` accepts them; the blueprint, the name, the entities and
what hovering shows are in the file; ``--log-oracle`` never changes the chosen poses; compare."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from l2s_mj.cli import main
from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.episode_log import arrow_strips, legend_markdown, ranks, score_colours, spearman_rho, view_directions
from l2s_mj.geometry import CameraSpec, Rays
from l2s_mj.mapping import Grid, VoxelMap
from l2s_mj.mapping.rerun_log import MapTileLogger

RERUN = Path(sys.executable).with_name("rerun")
CAMERA = CameraSpec(80, 60)
RUN_VIEWS = ("3D: scene, map, candidates, chosen", "depth", "legend", "this step", "ObsSurf", "coverage (%)",
             "candidates", "chosen score")
ORACLE_VIEWS = ("oracle score of the chosen view", "Spearman rho vs oracle")


def printed(path: Path, *flags: str) -> str:
    """``rerun rrd print``: a line per chunk; with ``-vvv`` also its data (recording and blueprint stores)."""
    done = subprocess.run([str(RERUN), "rrd", "print", *flags, str(path)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def entity_columns(path: Path) -> dict[str, set[str]]:
    """Entity path -> archetype:component columns."""
    columns: dict[str, set[str]] = {}
    for entity, names in re.findall(r" - (/\S*) - data columns: \[([^\]]*)\]", printed(path)):
        columns.setdefault(entity, set()).update(names.split())
    return columns


@pytest.fixture(scope="module")
def oracle_logged(tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "run.rrd"
    config = EpisodeConfig(scene="default", utility="frontier", steps=4, seed=1, camera=CAMERA,
                           rerun_path=str(path), rerun_oracle=True)
    return path, run_episode(config)


def test_run_rrd_verifies_and_explains_itself(oracle_logged):
    path, trace = oracle_logged
    assert trace.poses.shape == (5, 6)
    assert path.is_file() and not list(path.parent.glob(".*"))
    verified = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verified.returncode == 0, verified.stderr
    text = printed(path, "-vvv")
    assert "Blueprint" in text and "default-frontier-s1-i0" in text
    for view in RUN_VIEWS + ORACLE_VIEWS:
        assert view in text, view
    columns = entity_columns(path)
    assert {"Transform3D:translation", "Pinhole:image_from_camera"} <= columns["/world/camera"]
    assert {"DepthImage:colormap", "DepthImage:depth_range"} <= columns["/world/camera/depth"]
    assert {"LineStrips3D:strips", "LineStrips3D:colors", "LineStrips3D:labels"} <= columns["/world/candidates"]
    assert {"score", "rank", "yaw_deg", "scored_at_step", "oracle_score", "oracle_rank"} <= columns[
        "/world/candidates/values"]
    assert re.search(r"[0-9.e+-]+ #1 \d+° t\d+ oracle [0-9.e+-]+ #\d+", text)
    assert "Arrows3D:vectors" in columns["/world/chosen"]
    assert "LineStrips3D:strips" in columns["/world/trajectory"]
    for plot in ("obs_surf", "coverage_percent", "candidates", "chosen_score", "oracle/chosen", "oracle/best"):
        assert "Scalars:scalars" in columns[f"/plots/{plot}"], plot
    assert any(entity.startswith("/world/map/tile_") for entity in columns)
    assert "Mesh3D:vertex_positions" in columns["/world/scene"] and "Mesh3D:vertex_positions" in columns["/world/ground"]
    assert "TextDocument:text" in columns["/legend"] and "TextDocument:text" in columns["/step_info"]


def test_log_oracle_does_not_change_the_chosen_poses(oracle_logged, tmp_path):
    _, logged = oracle_logged
    plain = run_episode(EpisodeConfig(scene="default", utility="frontier", steps=4, seed=1, camera=CAMERA,
                                      rerun_path=str(tmp_path / "plain.rrd")))
    assert np.array_equal(plain.poses, logged.poses) and np.array_equal(plain.obs_surf, logged.obs_surf)


def test_log_oracle_for_the_oracle_itself_is_refused(tmp_path, capsys):
    code = main(["explore", "--scene", "default", "--utility", "oracle", "--steps", "1", "--width", "80",
                 "--height", "60", "--log-oracle", "--out", str(tmp_path / "run")])
    assert code == 2 and "the utility is the oracle already" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_compare_writes_both_runs_into_one_recording(tmp_path, capsys):
    out = tmp_path / "both.rrd"
    assert main(["compare", "--scene", "default", "--utilities", "frontier,random", "--start-index", "1",
                 "--steps", "2", "--width", "80", "--height", "60", "--no-mesh", "--out", str(out)]) == 0
    text = printed(out, "-vvv")
    columns = entity_columns(out)
    for prefix in ("frontier", "random"):
        assert "LineStrips3D:labels" in columns[f"/{prefix}/world/candidates"]
        assert {"Scalars:scalars", "SeriesLines:colors"} <= columns[f"/{prefix}/plots/obs_surf"]
        assert f"3D: {prefix}" in text
    assert "compare-default-frontier-vs-random-s0-i1" in text
    assert main(["compare", "--scene", "default", "--utilities", "frontier", "--out", str(tmp_path / "x.rrd")]) == 2
    assert main(["compare", "--scene", "default", "--utilities", "frontier,nope", "--out", str(tmp_path / "y.rrd")]) == 2
    assert "unknown name 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "y.rrd").exists()


def test_the_map_logger_relogs_only_the_tiles_that_changed(tmp_path):
    import rerun as rr

    voxel_map = VoxelMap(Grid((0.0, 0.0, 0.0), (40, 8, 8), 0.4))
    stream = rr.RecordingStream("test")
    stream.save(str(tmp_path / "map.rrd"))
    logger = MapTileLogger(voxel_map.grid, "map", tile=8)

    def hit(x: float) -> Rays:
        return Rays(np.array([0.2, 1.6, 1.6]), np.array([[1.0, 0.0, 0.0]]), np.array([x - 0.2]), np.zeros(1, bool))

    assert logger.log(stream, voxel_map) == 0
    for _ in range(4):
        voxel_map.integrate(hit(2.6))
    first = logger.log(stream, voxel_map)
    assert first >= 1 and logger.log(stream, voxel_map) == 0
    for _ in range(4):
        voxel_map.integrate(hit(14.6))
    assert logger.log(stream, voxel_map) >= 1
    stream.flush()
    columns = entity_columns(tmp_path / "map.rrd")
    assert "Boxes3D:centers" in columns["/map/tile_0_0_0"] and "Boxes3D:centers" in columns["/map/tile_4_0_0"]


def test_candidate_ranks_colours_and_directions():
    scores = np.array([0.0, 1.0, np.nan, 0.5])
    assert ranks(scores).tolist() == [3, 1, 0, 2]
    colours = score_colours(scores)
    assert colours.shape == (4, 3) and colours.dtype == np.uint8
    assert np.all(colours[2] == 128) and not np.array_equal(colours[0], colours[1])
    directions = view_directions(np.array([[0, 0, 0, 0.0, 0, 0], [0, 0, 0, 90.0, 0, 0]]))
    assert np.allclose(directions, [[1, 0, 0], [0, 1, 0]])
    strips = arrow_strips(np.array([[1.0, 2, 3, 90.0, 0, 0]]), length=1.0)
    assert np.allclose(strips[0, :2], [[1, 2, 3], [1, 3, 3]]) and strips[0, 2, 0] < 1.0
    assert spearman_rho(np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 9.0])) == pytest.approx(1.0)
    assert spearman_rho(np.array([1.0, 1.0]), np.array([1.0, 2.0])) is None
    legend = legend_markdown(20.0, oracle=True)
    for scale in ("viridis", "blue (u = 0, certain) to red (u = 1, unobserved)", "0 m (dark blue) to 60 m", "up to 20 m", "Oracle"):
        assert scale in legend
    assert "Oracle" not in legend_markdown(20.0, oracle=False)
