"""The rerun recording of a run: ``rerun rrd verify`` accepts it and it holds the entities."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np

from l2s_mj.episode import EpisodeConfig, run_episode
from l2s_mj.episode_log import score_colours
from l2s_mj.geometry import CameraSpec

RERUN = Path(sys.executable).with_name("rerun")


def entity_columns(path: Path) -> dict[str, set[str]]:
    """Entity path -> archetype:component columns, from ``rerun rrd print``."""
    printed = subprocess.run([str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=120)
    assert printed.returncode == 0, printed.stderr
    columns: dict[str, set[str]] = {}
    for entity, names in re.findall(r" - (/\S*) - data columns: \[([^\]]*)\]", printed.stdout):
        columns.setdefault(entity, set()).update(names.split())
    return columns


def test_run_rrd_verifies_and_holds_the_entities(tmp_path):
    path = tmp_path / "run.rrd"
    trace = run_episode(EpisodeConfig(scene="default", utility="frontier", steps=4, seed=1,
                                      camera=CameraSpec(160, 120), rerun_path=str(path), rerun_every=2))
    assert trace.poses.shape == (5, 6)
    assert path.is_file() and not list(tmp_path.glob(".*"))
    verified = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verified.returncode == 0, verified.stderr
    columns = entity_columns(path)
    assert {"Transform3D:translation", "Transform3D:mat3x3"} <= columns["/world/camera"]
    assert {"Pinhole:image_from_camera", "Pinhole:camera_xyz"} <= columns["/world/camera"]
    assert any(name.startswith("DepthImage:") for name in columns["/world/camera/depth"])
    assert {"Points3D:positions", "Points3D:colors"} <= columns["/world/candidates"]
    assert "Points3D:positions" in columns["/world/chosen"]
    assert "LineStrips3D:strips" in columns["/world/trajectory"]
    assert "Scalars:scalars" in columns["/obs_surf"]
    assert any(entity.startswith("/world/map") for entity in columns)
    assert any(name.startswith("Mesh3D:") for name in columns.get("/world/scene", ()))


def test_score_colours_map_scores_to_a_colour_ramp():
    colours = score_colours(np.array([0.0, 1.0, np.nan, 0.5]))
    assert colours.shape == (4, 3) and colours.dtype == np.uint8
    assert np.all(colours[2] == 128)
    assert not np.array_equal(colours[0], colours[1])
