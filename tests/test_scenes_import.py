"""Scenes importer: every format, multi-part scenes, and each bad input (one line, exit 2, nothing written)."""

import mujoco
import numpy as np
import pytest
import trimesh

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.scenes import import_scene, load_scene
from l2s_mj.scenes.build import BuildOptions


def _l_shape():
    a = trimesh.creation.box([10.0, 4.0, 6.0])
    a.apply_translation([5.0, 2.0, 3.0])
    b = trimesh.creation.box([4.0, 10.0, 6.0])
    b.apply_translation([2.0, 5.0, 3.0])
    return trimesh.boolean.union([a, b], engine="manifold")


@pytest.mark.parametrize("suffix", ["obj", "ply", "stl", "off", "glb", "gltf", "dae"])
def test_import_each_format(tmp_path, suffix):
    box = trimesh.creation.box([6.0, 4.0, 8.0])
    box.apply_translation([0.0, 0.0, 4.0])
    path = tmp_path / f"model.{suffix}"
    box.export(str(path))
    scene = load_scene(import_scene(path, "imported", out_dir=tmp_path / "out", cache_dir=tmp_path / "c"))
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    assert scene.meta["counts"]["parts"] == 1 and scene.meta["counts"]["hulls"] == 1
    assert model.geom("rig_box").group[0] == 4
    assert len(scene.surface_voxels) > 0


def test_import_extruded_footprint_is_decomposed_exactly(tmp_path):
    path = tmp_path / "l_shape.obj"
    _l_shape().export(str(path))
    scene = load_scene(import_scene(path, "l_shape", out_dir=tmp_path / "a", cache_dir=tmp_path / "c"))
    counts = scene.meta["counts"]
    assert counts["prism_parts"] == 1 and counts["coacd_parts"] == 0 and counts["hulls"] == 2


def test_import_non_convex_part_uses_coacd_and_caches(tmp_path):
    lying = _l_shape()
    lying.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    path = tmp_path / "lying_l.obj"
    lying.export(str(path))
    first = load_scene(import_scene(path, "lying", out_dir=tmp_path / "a", cache_dir=tmp_path / "c"))
    assert first.meta["counts"]["coacd_parts"] + first.meta["counts"]["fallback_hull_parts"] == 1
    second = load_scene(import_scene(path, "lying", out_dir=tmp_path / "b", cache_dir=tmp_path / "c"))
    assert second.meta["counts"]["cached_hull_parts"] == 1
    assert second.meta["counts"]["hulls"] == first.meta["counts"]["hulls"] >= 2


def test_import_y_up_scale_and_crop(tmp_path):
    box = trimesh.creation.box([2.0, 8.0, 2.0])
    box.apply_translation([0.0, 4.0, 0.0])
    path = tmp_path / "y_up.stl"
    box.export(str(path))
    scene = load_scene(import_scene(path, "yup", up="y", scale=2.0, out_dir=tmp_path / "o", cache_dir=tmp_path / "c"))
    assert scene.meta["ground_z"] == pytest.approx(0.0, abs=1e-6)
    top = scene.voxel_centres(scene.surface_voxels)[:, 2].max()
    assert 15.0 < top < 16.5
    with pytest.raises(L2SError, match="no part has its centre inside"):
        import_scene(path, "yup", crop=(100, 100, 200, 200), out_dir=tmp_path / "x")


def test_import_multi_part_scene_of_hundreds_of_parts(tmp_path):
    rng = np.random.default_rng(0)
    scene_graph = trimesh.Scene()
    for k in range(300):
        box = trimesh.creation.box(rng.uniform(1.0, 3.0, 3))
        box.apply_translation([(k % 20) * 4.0, (k // 20) * 4.0, 2.0])
        scene_graph.add_geometry(box, node_name=f"part{k:03d}")
    path = tmp_path / "city.glb"
    scene_graph.export(str(path))
    scene = load_scene(import_scene(path, "many", out_dir=tmp_path / "o", cache_dir=tmp_path / "c"))
    assert scene.meta["counts"]["parts"] == 300 and scene.meta["counts"]["hulls"] == 300
    folder = tmp_path / "parts"
    folder.mkdir()
    for k in range(3):
        trimesh.creation.box([1.0, 1.0, 1.0 + k]).apply_translation([3.0 * k, 0, 1]).export(str(folder / f"p{k}.ply"))
    assert load_scene(import_scene(folder, "folder", out_dir=tmp_path / "f", cache_dir=tmp_path / "c")).meta["counts"]["parts"] == 3


def _write(path, text):
    path.write_text(text)
    return path


BAD_INPUTS = {
    "missing": (lambda d: d / "nope.obj", "no such file"),
    "format": (lambda d: _write(d / "mesh.xyz", "1 2 3\n"), "unknown mesh format"),
    "empty": (lambda d: _write(d / "empty.obj", "# nothing\n"), "empty mesh"),
    "nan": (lambda d: _write(d / "nan.obj", "v nan 0 0\nv 1 nan 0\nv nan 1 0\nv 0 0 inf\nf 1 2 3\nf 1 2 4\n"), "NaN or inf"),
    "degenerate": (lambda d: _write(d / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 3 2\n"), "degenerate"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, case):
    make, message = BAD_INPUTS[case]
    path = make(tmp_path)
    out = tmp_path / "scenes" / "bad"
    code = main(["scenes", "import", str(path), "--name", "bad", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()
    assert not list(tmp_path.rglob(".bad*"))


def test_voxel_budget_and_unknown_scene_are_clear_errors(tmp_path, capsys):
    path = tmp_path / "box.stl"
    trimesh.creation.box([4.0, 4.0, 4.0]).export(str(path))
    with pytest.raises(L2SError, match="exceeds the voxel budget"):
        import_scene(path, "big", out_dir=tmp_path / "big", options=BuildOptions(voxel_budget=1000))
    assert not (tmp_path / "big").exists()
    assert main(["scenes", "build", "atlantis"]) == 2
    assert "unknown scene 'atlantis'" in capsys.readouterr().err
    with pytest.raises(L2SError, match="unknown scene"):
        load_scene("atlantis")
    assert main(["scenes", "build", "default", "--size", "60", "--voxel-budget", "100", "--out", str(tmp_path / "d")]) == 2
    assert "exceeds the voxel budget" in capsys.readouterr().err and not (tmp_path / "d").exists()
