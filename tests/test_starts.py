"""Start policies and manifests on the small ``default`` scene: admissibility, round trip, digest, CLI."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from l2s_mj.errors import L2SError
from l2s_mj.starts import (
    FirstView,
    StartManifest,
    collision_free_draws,
    informative_starts,
    make_manifest,
    read_manifest,
    start_pose,
)


@pytest.fixture(scope="module")
def scene():
    from l2s_mj.scenes import load_scene

    return load_scene("default")


@pytest.fixture(scope="module")
def manifest(scene):
    return make_manifest(scene, count=4, seed=1, min_surface=300)


def test_informative_starts_are_the_draws_whose_first_view_sees_enough_surface(scene):
    view = FirstView(scene)
    try:
        draws = []
        for pose in collision_free_draws(scene, seed=1):
            draws.append((pose, view.surface_voxels(pose)))
            if len(draws) == 40:
                break
    finally:
        view.close()
    counts = np.array([count for _, count in draws])
    assert (counts == 0).any(), "some uniform starts of this scene see no surface at all"
    kept = [pose for pose, count in draws if count >= 300][:5]
    draw = informative_starts(scene, 5, seed=1, min_surface=300)
    np.testing.assert_array_equal(draw.poses, np.stack(kept))
    assert np.all(draw.first_view >= 300)
    assert draw.uninformative > 0


def test_a_scene_where_no_start_sees_a_surface_has_no_informative_start(scene):
    with pytest.raises(L2SError, match="found 0 of 1 informative start poses"):
        informative_starts(scene, 1, seed=1, min_surface=10**9, max_samples=2048)


def test_manifest_round_trip_and_digest_check(scene, manifest, tmp_path):
    path = tmp_path / "starts.json"
    path.write_text(manifest.to_json())
    loaded = read_manifest(path)
    np.testing.assert_array_equal(loaded.poses, manifest.poses)
    assert loaded.scene_digest == manifest.scene_digest and loaded.seed == 1 and len(loaded) == 4
    loaded.check_scene(scene, str(path))
    other = replace(scene, surface_voxels=scene.surface_voxels[1:])
    with pytest.raises(L2SError, match="made for another version of scene 'default'"):
        loaded.check_scene(other, str(path))
    np.testing.assert_array_equal(manifest.pose(3), informative_starts(scene, 4, 1, 300).poses[3])
    with pytest.raises(L2SError, match="start index 4 is past its end"):
        manifest.pose(4)


@pytest.mark.parametrize("text, message", [
    ("{", "corrupt"),
    ('{"version": 1, "scene": "default"}', "corrupt"),
    ('{"version": 99}', "corrupt"),
])
def test_a_corrupt_manifest_is_one_clear_error(tmp_path, text, message):
    path = tmp_path / "starts.json"
    path.write_text(text)
    with pytest.raises(L2SError, match=message):
        read_manifest(path)


def test_a_manifest_with_bad_poses_is_refused(manifest):
    data = json.loads(manifest.to_json())
    data["poses"][0][2] = None
    with pytest.raises(L2SError, match="corrupt"):
        StartManifest.from_json(json.dumps(data), "edited")


def test_policies(scene):
    with pytest.raises(L2SError, match="unknown"):
        start_pose(scene, "anywhere", 0, 0)
    from l2s_mj.starts import start_poses

    np.testing.assert_array_equal(start_pose(scene, "uniform", 2, 5), start_poses(scene, 3, 5)[2])
    np.testing.assert_array_equal(start_pose(scene, "informative", 1, 5), informative_starts(scene, 2, 5).poses[1])


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "l2s_mj", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_cli_make_refuses_to_overwrite_and_explore_checks_the_index(tmp_path, scene):
    out = tmp_path / "mine.json"
    made = run_cli("starts", "make", "--scene", "default", "--count", "2", "--seed", "3", "--out", str(out))
    assert made.returncode == 0, made.stderr
    assert json.loads(made.stdout)["starts"] == 2 and read_manifest(out).seed == 3
    before = out.read_bytes()
    again = run_cli("starts", "make", "--scene", "default", "--count", "2", "--out", str(out))
    assert again.returncode == 2 and "exists; pass --force" in again.stderr
    assert again.stderr.count("\n") == 1 and out.read_bytes() == before
    past = run_cli("explore", "--scene", "default", "--utility", "random", "--steps", "1", "--start-index", "50",
                   "--width", "64", "--height", "48", "--out", str(tmp_path / "run"))
    assert past.returncode == 2 and "past its end" in past.stderr and "Traceback" not in past.stderr
    policy = run_cli("explore", "--scene", "default", "--utility", "random", "--steps", "1", "--starts", "somewhere",
                     "--width", "64", "--height", "48", "--out", str(tmp_path / "run"))
    assert policy.returncode == 2 and "start policy 'somewhere'" in policy.stderr


def test_every_utility_starts_from_the_manifest_pose(scene):
    from l2s_mj.episode import EpisodeConfig, Explorer
    from l2s_mj.geometry import CameraSpec
    from l2s_mj.starts import scene_manifest

    expected = scene_manifest(scene).pose(2)
    for utility in ("frontier", "random"):
        explorer = Explorer(EpisodeConfig(scene="default", utility=utility, steps=1, start_index=2,
                                          camera=CameraSpec(64, 48)))
        try:
            np.testing.assert_array_equal(explorer.start_pose, expected)
        finally:
            explorer.close()


def test_a_rebuilt_scene_keeps_its_start_manifest(tmp_path):
    from l2s_mj.scenes import build_scene, read_scene
    from l2s_mj.starts import manifest_path, scene_manifest

    folder = build_scene("default", tmp_path / "small", size=40.0, cache_dir=tmp_path / "hulls")
    made = scene_manifest(read_scene(folder))
    before = manifest_path(read_scene(folder)).read_bytes()
    build_scene("default", folder, size=40.0, cache_dir=tmp_path / "hulls")
    assert manifest_path(read_scene(folder)).read_bytes() == before
    np.testing.assert_array_equal(scene_manifest(read_scene(folder)).poses, made.poses)
    assert sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) == []


def test_the_manifest_check_is_kept_until_the_manifest_or_the_scene_files_change(tmp_path, monkeypatch):
    import l2s_mj.starts as starts
    from l2s_mj.scenes import build_scene, read_scene

    folder = build_scene("default", tmp_path / "small", size=40.0, cache_dir=tmp_path / "hulls")
    made = starts.scene_manifest(read_scene(folder))
    digests = []
    real_digest = starts.scene_contents_digest
    monkeypatch.setattr(starts, "scene_contents_digest", lambda scene: digests.append(1) or real_digest(scene))
    np.testing.assert_array_equal(starts.scene_manifest(read_scene(folder)).poses, made.poses)
    assert digests == [], "the same manifest on the same scene files is not hashed again"
    path = starts.manifest_path(read_scene(folder))
    data = json.loads(path.read_text())
    data["scene_digest"] = "0" * 16
    path.write_text(json.dumps(data))
    with pytest.raises(L2SError, match="made for another version of scene"):
        starts.scene_manifest(read_scene(folder))
    assert digests == [1], "a changed manifest is checked again"
    path.write_text(made.to_json())
    starts.scene_manifest(read_scene(folder))
    assert len(digests) == 1, "the original manifest text is still known to be checked"
    npz = folder / "surface_voxels.npz"
    npz.write_bytes(npz.read_bytes())
    starts.scene_manifest(read_scene(folder))
    assert len(digests) == 2, "rewritten scene files are checked again"
