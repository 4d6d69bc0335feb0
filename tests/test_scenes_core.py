"""Scenes: MJCF contract, free rig, hull contacts, exact surface voxels, determinism."""

import mujoco
import numpy as np
import pytest
import shapely

from l2s_mj.geometry import CameraSpec, Pose
from l2s_mj.scenes import build_scene, load_scene
from l2s_mj.scenes.build import BuildOptions, SceneRecipe, build_recipe
from l2s_mj.scenes.rig import rig_quaternion
from l2s_mj.scenes.shapes import make_part, prism


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scenes")
    path = build_scene("default", root / "small", size=40.0, cache_dir=root / "cache")
    return load_scene(path)


def _model(scene):
    return mujoco.MjModel.from_xml_path(str(scene.xml_path))


def _place_rig(model, data, pose):
    adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "rig_joint")]
    data.qpos[adr : adr + 3] = pose.position
    data.qpos[adr + 3 : adr + 7] = rig_quaternion(pose)
    mujoco.mj_forward(model, data)


def test_mjcf_contract(small_scene):
    model = _model(small_scene)
    assert np.allclose(model.opt.gravity, 0.0)
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "rig_joint")
    assert model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE
    assert model.body(model.jnt_bodyid[joint]).name == "rig"
    for name, x in (("depth_cam", 0.0), ("left_cam", -0.25), ("right_cam", 0.25)):
        cam = model.camera(name)
        assert np.allclose(cam.pos, [x, 0, 0]) and np.allclose(cam.quat, [0, 1, 0, 0])
        assert np.isclose(cam.fovy[0], CameraSpec().vfov_deg, atol=1e-4)
    box = model.geom("rig_box")
    assert box.group[0] == 4 and box.contype[0] == 2 and box.conaffinity[0] == 1
    assert np.allclose(box.size, 0.5)
    extent = model.stat.extent
    assert model.vis.map.znear * extent == pytest.approx(0.1, rel=1e-3)
    assert model.vis.map.zfar * extent >= 300.0
    assert model.vis.global_.offwidth >= 640 and model.vis.global_.offheight >= 480
    assert model.vis.quality.shadowsize == 0
    groups = {model.geom(i).name: (model.geom_group[i], model.geom_contype[i], model.geom_conaffinity[i]) for i in range(model.ngeom)}
    assert groups["ground"] == (0, 1, 2)
    assert any(g == (1, 0, 0) for g in groups.values()) and any(g == (3, 1, 2) for g in groups.values())


def test_rig_is_free(small_scene):
    model = _model(small_scene)
    data = mujoco.MjData(model)
    pose = Pose(3.0, -2.0, 8.0, yaw=30.0, pitch=-10.0)
    _place_rig(model, data, pose)
    cam = data.cam("depth_cam")
    assert np.allclose(cam.xpos, pose.position, atol=1e-9)
    assert np.allclose(-cam.xmat.reshape(3, 3)[:, 2], pose.rotation()[:, 2], atol=1e-9)
    assert np.allclose(data.cam("right_cam").xpos - data.cam("left_cam").xpos, 0.5 * pose.rotation()[:, 0], atol=1e-9)


def test_rig_box_contacts_hulls_inside_building_not_in_street(small_scene):
    model = _model(small_scene)
    data = mujoco.MjData(model)
    hull_ids = [i for i in range(model.ngeom) if model.geom(i).name.startswith("building_000_hull")]
    part = small_scene.meta["parts"][0]
    assert part["name"] == "building_000" and hull_ids
    mujoco.mj_forward(model, data)
    centre = data.geom_xpos[hull_ids[0]]
    _place_rig(model, data, Pose(centre[0], centre[1], 4.0))
    touched = {data.contact.geom[k, 0] for k in range(data.ncon)} | {data.contact.geom[k, 1] for k in range(data.ncon)}
    assert touched & set(hull_ids)
    occupied = small_scene.occupied
    free_columns = ~occupied[:, :, 5:25].any(axis=2)
    i, j = np.argwhere(free_columns)[len(np.argwhere(free_columns)) // 2]
    street = small_scene.voxel_centres([[i, j, 0]])[0]
    _place_rig(model, data, Pose(street[0], street[1], 4.0))
    assert data.ncon == 0


def _box_recipe(x0, y0, x1, y1, height, name="box"):
    piece = prism(shapely.box(x0, y0, x1, y1), 0.0, height)
    part = make_part("block", "building", "facade_0", piece)
    return SceneRecipe(name, [part], np.array([-10.0, -10.0]), np.array([20.0, 20.0]))


def test_surface_voxels_of_a_box_match_the_analytic_count(tmp_path):
    x0, y0, x1, y1, h = 1.1, 2.3, 9.3, 7.9, 10.1
    scene = load_scene(build_recipe(_box_recipe(x0, y0, x1, y1, h), tmp_path / "box", cache_dir=tmp_path / "c"))
    r = scene.voxel_size
    span = lambda a, b, o: int(np.ceil((b - o) / r - 1e-9) - np.floor((a - o) / r))
    ox, oy, oz = scene.grid_origin
    nx, ny, nz = span(x0, x1, ox), span(y0, y1, oy), span(0.0, h, oz)
    # walls and roof, no bottom face: every voxel of the box except the strict interior above the base layer
    assert len(scene.surface_voxels) == nx * ny * nz - (nx - 2) * (ny - 2) * (nz - 1)
    inside = scene.voxel_centres(np.argwhere(scene.occupied))
    box_solid = (inside[:, 2] > 0) & (inside[:, 0] > x0) & (inside[:, 0] < x1) & (inside[:, 1] > y0) & (inside[:, 1] < y1)
    assert box_solid.sum() >= (nx - 2) * (ny - 2) * (nz - 1)
    assert scene.occupied[:, :, : int(round(-oz / r))].all()
    again, _, _ = scene.surface_voxels_at(r)
    assert np.array_equal(again, scene.surface_voxels)


def test_surface_can_include_the_ground(tmp_path):
    options = BuildOptions(include_ground=True)
    scene = load_scene(build_recipe(_box_recipe(1.1, 2.3, 9.3, 7.9, 10.1), tmp_path / "g", options, tmp_path / "c"))
    plain = load_scene(build_recipe(_box_recipe(1.1, 2.3, 9.3, 7.9, 10.1), tmp_path / "p", cache_dir=tmp_path / "c"))
    assert len(scene.surface_voxels) > len(plain.surface_voxels) + 0.8 * plain.grid_shape[0] * plain.grid_shape[1]
    assert scene.meta["surface_includes_ground"] and not plain.meta["surface_includes_ground"]


def test_same_seed_gives_byte_identical_scene(tmp_path):
    a = build_scene("washington2", tmp_path / "a", seed=7, size=60.0, cache_dir=tmp_path / "c")
    b = build_scene("washington2", tmp_path / "b", seed=7, size=60.0, cache_dir=tmp_path / "c")
    for name in ("scene.xml", "surface_voxels.npz", "README.md"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert sorted(p.name for p in (a / "assets").iterdir()) == sorted(p.name for p in (b / "assets").iterdir())
    c = build_scene("washington2", tmp_path / "c2", seed=8, size=60.0, cache_dir=tmp_path / "c")
    assert (a / "scene.xml").read_bytes() != (c / "scene.xml").read_bytes()


@pytest.mark.parametrize("name", ["washington1", "paris", "sanfrancisco", "neighborhood"])
def test_procedural_cities_build_small(tmp_path, name):
    scene = load_scene(build_scene(name, tmp_path / name, size=70.0, cache_dir=tmp_path / "c"))
    model = _model(scene)
    assert scene.meta["counts"]["parts"] > 0 and len(scene.surface_voxels) > 0
    assert model.ngeom >= scene.meta["counts"]["parts"] + scene.meta["counts"]["hulls"]
    assert np.all(scene.bounds_min >= scene.grid_origin)
    assert np.all(scene.bounds_max <= scene.grid_origin + scene.grid_shape * scene.voxel_size)


def test_cli_build_and_list(tmp_path, capsys):
    from l2s_mj.cli import main

    out = tmp_path / "cli_scene"
    assert main(["scenes", "build", "default", "--size", "30", "--out", str(out)]) == 0
    assert "default:" in capsys.readouterr().out and (out / "scene.xml").is_file()
    assert main(["scenes", "build", "--all", "--out", str(out)]) == 2
    assert "--out needs a single scene" in capsys.readouterr().err
    assert main(["scenes", "build"]) == 2
    assert main(["scenes", "list"]) == 0
    assert "osm_munich" in capsys.readouterr().out


def test_sanfrancisco_tower_whose_setback_leaves_nothing_rises_to_its_top():
    """Seed 841592869 (a campaign layout) shrinks one tower's setback to an empty footprint; the level
    below then carries the tower to its full height instead of the generator failing."""
    from l2s_mj.scenes.procedural import sanfrancisco

    recipe = sanfrancisco(seed=841592869, size=200.0)
    towers = [part for part in recipe.parts if part.name.startswith("tower_")]
    assert towers and all(part.vertices[:, 2].max() == pytest.approx(part.meta["height"], abs=0.01) for part in towers)
