"""Scenes import on hostile input: a fuzz corpus of degenerate parts mixed into a good scene, name
collisions, the MuJoCo check removing a bad folder, deterministic hulls, and folder safety."""

import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.scenes import build, import_scene, load_scene
from l2s_mj.scenes.build import BuildOptions
from l2s_mj.starts import start_poses


def _obj(path, vertices, faces):
    lines = [f"v {x} {y} {z}" for x, y, z in np.asarray(vertices, float)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, int)]
    path.write_text("\n".join(lines) + "\n")


def _box(size, centre):
    box = trimesh.creation.box(size)
    box.apply_translation(centre)
    return np.asarray(box.vertices), np.asarray(box.faces)


def _good_scene(folder):
    folder.mkdir()
    for k in range(3):
        _obj(folder / f"house{k}.obj", *_box([6.0, 5.0, 6.0 + 2 * k], [10.0 * k, 0.0, 3.0 + k]))


def _lying_l():
    a = trimesh.creation.box([10.0, 4.0, 6.0])
    a.apply_translation([5.0, 2.0, 3.0])
    b = trimesh.creation.box([4.0, 10.0, 6.0])
    b.apply_translation([2.0, 5.0, 3.0])
    shape = trimesh.boolean.union([a, b], engine="manifold")
    shape.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    shape.apply_translation([0.0, 0.0, 10.0])
    return np.asarray(shape.vertices), np.asarray(shape.faces)


def _degenerate(kind):
    """(file name, vertices, faces) of one degenerate part, placed beside the good houses."""
    square = np.array([[0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 0]], float) + [0, 10, 2]
    v, f = _box([3.0, 3.0, 3.0], [5.0, 12.0, 1.5])
    if kind == "triangle":
        return "tri.obj", [[0, 10, 0], [3, 10, 0], [0, 13, 4]], [[0, 1, 2]]
    if kind == "flat":
        return "flat.obj", square, [[0, 1, 2], [0, 2, 3]]
    if kind == "sliver":
        return "sliver.obj", *_box([8.0, 1e-5, 5.0], [5.0, 12.0, 2.5])
    if kind == "needle":
        return "needle.obj", *_box([1e-4, 1e-4, 6.0], [5.0, 12.0, 3.0])
    if kind == "speck":
        return "speck.obj", *_box([1e-3, 1e-3, 1e-3], [5.0, 12.0, 1.0])
    if kind == "duplicates":
        return "dup.obj", np.concatenate([v, v]), np.concatenate([f, f + len(v), f])
    if kind == "nan":
        return "nan.obj", np.concatenate([v, [[np.nan, 0, 0]]]), np.concatenate([f, [[0, 1, len(v)]]])
    if kind == "zero_area":
        return "zero.obj", np.concatenate([v, [[1, 1, 1], [2, 2, 2], [3, 3, 3]]]), np.concatenate([f, [[8, 9, 10], [0, 0, 1]]])
    if kind == "inverted":
        return "inverted.obj", v, f[:, ::-1]
    if kind == "open":
        return "open.obj", v, f[2:]
    if kind == "far":
        return "far.obj", *_box([3.0, 3.0, 3.0], [20000.0, 5000.0, 1.5])
    if kind == "deep":
        return "deep.obj", *_box([3.0, 3.0, 3.0], [5.0, 12.0, -3000.0])
    if kind == "ground_name":
        return "ground.obj", v, f
    if kind == "rig_name":
        return "rig_box.obj", v, f
    if kind == "hull_name":
        return "house0_hull0.obj", v, f
    if kind == "quotes":
        return "we'i<r>d \"&.obj", v, f
    if kind == "long_name":
        return "p" * 200 + ".obj", v, f
    if kind == "nan_only":
        return "nan_only.obj", np.full((4, 3), np.nan), [[0, 1, 2], [0, 2, 3]]
    if kind == "coacd":
        return "lying.obj", *_lying_l()
    raise AssertionError(kind)


FUZZ = ["triangle", "flat", "sliver", "needle", "speck", "duplicates", "nan", "zero_area", "inverted", "open", "far",
        "deep", "ground_name", "rig_name", "hull_name", "quotes", "long_name", "nan_only", "coacd"]


@pytest.mark.parametrize("kind", FUZZ)
def test_degenerate_part_in_a_good_scene_loads_or_fails_cleanly(tmp_path, kind):
    folder = tmp_path / "parts"
    _good_scene(folder)
    name, vertices, faces = _degenerate(kind)
    _obj(folder / name, vertices, faces)
    out = tmp_path / "scenes" / "fuzz"
    try:
        scene = load_scene(import_scene(folder, "fuzz", out_dir=out, cache_dir=tmp_path / "c"))
    except L2SError as error:
        assert "\n" not in str(error) and not out.exists() and not list(out.parent.glob(".fuzz*"))
        return
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    names = [model.geom(i).name for i in range(model.ngeom)]
    assert len(names) == len(set(names)) and names.count("ground") == 1 and names.count("rig_box") == 1
    assert start_poses(scene, 3, seed=0).shape == (3, 6)
    assert np.all(scene.grid_shape <= [200, 200, 80])
    assert scene.meta["counts"]["parts"] >= 3


def test_repairs_are_listed_in_the_readme(tmp_path):
    folder = tmp_path / "parts"
    _good_scene(folder)
    for kind in ("inverted", "nan", "far", "sliver", "open"):
        name, vertices, faces = _degenerate(kind)
        _obj(folder / name, vertices, faces)
    scene = load_scene(import_scene(folder, "mixed", out_dir=tmp_path / "o", cache_dir=tmp_path / "c"))
    readme = (scene.dir / "README.md").read_text()
    assert "## Repairs" in readme
    for text in ("re-wound outward", "NaN or inf", "far from the rest dropped", "thickened", "double-sided"):
        assert text in readme, text
    assert [p["name"] for p in scene.meta["parts"]] == ["house0", "house1", "house2", "inverted", "nan", "open", "sliver"]


def test_a_single_wall_gets_collision_free_starts(tmp_path):
    path = tmp_path / "wall.obj"
    _obj(path, [[0, 0, 0], [0, 12, 0], [0, 12, 8], [0, 0, 8]], [[0, 1, 2], [0, 2, 3]])
    scene = load_scene(import_scene(path, "wall", out_dir=tmp_path / "o", cache_dir=tmp_path / "c"))
    model = mujoco.MjModel.from_xml_path(str(scene.xml_path))
    assert scene.meta["counts"]["hulls"] == 1 and scene.meta["counts"]["thickened_hulls"] == 1
    assert model.ngeom >= 3 and start_poses(scene, 2, seed=0).shape == (2, 6)


@pytest.mark.parametrize("text, message", [
    ("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n", "zero volume"),
    ("v nan nan nan\nv nan 1 0\nv 1 nan 0\nf 1 2 3\n", "NaN or inf"),
    ("not a mesh at all \x00\x01", ""),
])
def test_unusable_input_is_one_line_exit_2_nothing_left(tmp_path, capsys, text, message):
    path = tmp_path / "in.obj"
    path.write_text(text)
    out = tmp_path / "scenes" / "bad"
    assert main(["scenes", "import", str(path), "--name", "bad", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.rglob(".bad*"))


def test_mujoco_check_failure_names_the_part_and_leaves_nothing(tmp_path, monkeypatch):
    folder = tmp_path / "parts"
    _good_scene(folder)
    real = build._visual_mesh

    def three_vertices(part):
        vertices, faces, uv, split = real(part)
        if part.name != "house1":
            return vertices, faces, uv, split
        return vertices[faces[0]], np.array([[0, 1, 2]]), uv[faces[0]], False

    monkeypatch.setattr(build, "_visual_mesh", three_vertices)
    out = tmp_path / "scenes" / "broken"
    with pytest.raises(L2SError, match=r"MuJoCo cannot load part 'house1': at least 4 vertices") as error:
        import_scene(folder, "broken", out_dir=out, cache_dir=tmp_path / "c")
    assert "\n" not in str(error.value)
    assert not out.exists() and not list(out.parent.iterdir())


def test_coacd_hulls_do_not_depend_on_its_thread_count(tmp_path):
    """coacd runs one OpenMP thread per core unless OMP_NUM_THREADS says otherwise."""
    np.savez(tmp_path / "lying.npz", *_lying_l())
    code = ("import sys, coacd, numpy as np; from l2s_mj.scenes.hulls import COACD_PARAMS; "
            "coacd.set_log_level('off'); mesh = np.load(sys.argv[1]); "
            "parts = coacd.run_coacd(coacd.Mesh(mesh['arr_0'], mesh['arr_1']), **COACD_PARAMS); "
            "np.savez(sys.argv[2], *[np.asarray(v, dtype=np.float64) for v, _ in parts])")
    hulls = []
    for threads in ("1", "4"):
        out = tmp_path / f"hulls{threads}.npz"
        subprocess.run([sys.executable, "-c", code, str(tmp_path / "lying.npz"), str(out)], check=True,
                       env={**os.environ, "OMP_NUM_THREADS": threads})
        with np.load(out) as data:
            hulls.append([data[f"arr_{k}"] for k in range(len(data.files))])
    assert len(hulls[0]) >= 2 and len(hulls[0]) == len(hulls[1])
    assert all(np.array_equal(a, b) for a, b in zip(*hulls))


def test_same_hulls_and_digest_with_any_time_budget(tmp_path):
    path = tmp_path / "lying.obj"
    _obj(path, *_lying_l())
    xml = []
    for k, limit in enumerate((None, 600.0)):
        options = BuildOptions(hull_time_limit=limit)
        scene = load_scene(import_scene(path, "lying", out_dir=tmp_path / f"s{k}", options=options, cache_dir=tmp_path / f"c{k}"))
        assert scene.meta["counts"]["coacd_parts"] == 1 and scene.meta["counts"]["cached_hull_parts"] == 0
        xml.append(scene.xml_path.read_bytes())
    cached = load_scene(import_scene(path, "lying", out_dir=tmp_path / "s2", cache_dir=tmp_path / "c0"))
    assert cached.meta["counts"]["cached_hull_parts"] == 1
    assert xml[0] == xml[1] == cached.xml_path.read_bytes()
    with pytest.raises(L2SError, match="time limit"):
        import_scene(path, "lying", out_dir=tmp_path / "s3", options=BuildOptions(hull_time_limit=1e-6),
                     cache_dir=tmp_path / "c3")
    assert not (tmp_path / "s3").exists()


def test_out_folder_safety(tmp_path, capsys):
    path = tmp_path / "box.obj"
    _obj(path, *_box([4.0, 4.0, 4.0], [0.0, 0.0, 2.0]))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    for command in (["scenes", "import", str(path), "--name", "x", "--out", str(mine)],
                    ["scenes", "build", "default", "--size", "30", "--out", str(mine)]):
        assert main(command + ["--quiet"]) == 2
        err = capsys.readouterr().err
        assert "not a scene folder made by l2s" in err and "--force" in err and err.count("\n") == 1
    assert (mine / "notes.txt").read_text() == "keep me"
    afile = tmp_path / "afile"
    afile.write_text("data")
    assert main(["scenes", "import", str(path), "--name", "x", "--out", str(afile), "--force", "--quiet"]) == 2
    assert "is not a folder" in capsys.readouterr().err and afile.read_text() == "data"
    scene = tmp_path / "scene"
    assert main(["scenes", "import", str(path), "--name", "first", "--out", str(scene), "--quiet"]) == 0
    assert main(["scenes", "import", str(path), "--name", "second", "--out", str(scene), "--quiet"]) == 2
    assert "scene 'first' already exists" in capsys.readouterr().err
    assert json.loads((scene / "scene.json").read_text())["name"] == "first"
    assert main(["scenes", "import", str(path), "--name", "second", "--out", str(scene), "--force", "--quiet"]) == 0
    assert json.loads((scene / "scene.json").read_text())["name"] == "second"
    assert main(["scenes", "import", str(path), "--name", "x", "--out", str(mine), "--force", "--quiet"]) == 0
    assert not (mine / "notes.txt").exists()
    built = tmp_path / "built"
    for _ in range(2):
        assert main(["scenes", "build", "default", "--size", "30", "--out", str(built), "--quiet"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_names_are_refused_in_one_line(tmp_path, capsys, monkeypatch):
    from l2s_mj.scenes import folders

    monkeypatch.setattr(folders, "SCENES_ROOT", tmp_path / "root")
    path = tmp_path / "box.obj"
    _obj(path, *_box([4.0, 4.0, 4.0], [0.0, 0.0, 2.0]))
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "taken").write_text("a file")
    for name, message in (("n" * 300, "at most 100"), ("../escape", "use letters"), ('a"b', "use letters"),
                          ("<x>", "use letters"), ("taken", "is not a folder"), ("default", "catalogue scene")):
        assert main(["scenes", "import", str(path), "--name", name, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err, name
    assert sorted(p.name for p in (tmp_path / "root").iterdir()) == ["taken"]
    assert main(["scenes", "import", str(path), "--name", "kept", "--quiet"]) == 0
    first = (tmp_path / "root" / "kept" / "scene.json").read_bytes()
    assert main(["scenes", "import", str(path), "--name", "kept", "--scale", "2", "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "root" / "kept" / "scene.json").read_bytes() == first
    long_out = tmp_path / ("o" * 300)
    assert main(["scenes", "import", str(path), "--name", "x", "--out", str(long_out), "--quiet"]) == 2
    assert "longer than" in capsys.readouterr().err


def _hold_lock(folder, ready, release):
    from l2s_mj.scenes.folders import folder_lock

    with folder_lock(folder, wait=False):
        ready.set()
        release.wait(30)


def test_a_concurrent_build_of_the_same_folder_gets_one_line(tmp_path, capsys):
    path = tmp_path / "box.obj"
    _obj(path, *_box([4.0, 4.0, 4.0], [0.0, 0.0, 2.0]))
    out = tmp_path / "busy"
    context = multiprocessing.get_context("fork")
    ready, release = context.Event(), context.Event()
    holder = context.Process(target=_hold_lock, args=(out, ready, release))
    holder.start()
    try:
        assert ready.wait(30)
        assert main(["scenes", "import", str(path), "--name", "busy", "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "another process is building it" in err and err.count("\n") == 1
    finally:
        release.set()
        holder.join()
    started = time.monotonic()
    assert main(["scenes", "import", str(path), "--name", "busy", "--out", str(out), "--quiet"]) == 0
    assert time.monotonic() - started < 120


def test_a_lone_triangle_with_texture_coordinates_is_split_for_mujoco(tmp_path):
    from l2s_mj.scenes.build import SceneRecipe, build_recipe
    from l2s_mj.scenes.mesh import Part

    triangle = Part("sail", "part", [[0, 0, 0], [5, 0, 0], [0, 0, 6]], [[0, 1, 2]], uv=[[0, 0], [1, 0], [0, 1]])
    recipe = SceneRecipe("sail", [triangle], np.array([-10.0, -10.0]), np.array([10.0, 10.0]))
    scene = load_scene(build_recipe(recipe, tmp_path / "sail", cache_dir=tmp_path / "c"))
    assert scene.meta["counts"]["split_single_triangles"] == 1
    assert "split in four" in (scene.dir / "README.md").read_text()
    assert mujoco.MjModel.from_xml_path(str(scene.xml_path)).nmesh == 2


def test_a_catalogue_scene_whose_generator_has_another_name_rebuilds_over_its_committed_files(tmp_path):
    from l2s_mj.scenes import build_scene

    folder = tmp_path / "paris_small"
    folder.mkdir()
    committed = Path(__file__).resolve().parents[1] / "scenes_mjcf" / "paris_small"
    for name in ("README.md", "recipe.json", "starts.json"):
        (folder / name).write_bytes((committed / name).read_bytes())
    build_scene("paris_small", folder, size=60.0, cache_dir=tmp_path / "hulls")
    assert (folder / "scene.json").is_file() and (folder / "starts.json").read_bytes() == (committed / "starts.json").read_bytes()
    build_scene("paris_small", folder, size=60.0, cache_dir=tmp_path / "hulls")


def test_a_part_of_walls_only_gets_hulls_that_follow_its_concave_outline():
    import shapely

    from l2s_mj.scenes.hulls import extrusion_pieces

    outline = np.array([[0, 0], [20, 0], [20, 8], [8, 8], [8, 20], [0, 20]], dtype=float)  # an L, no roof
    vertices, faces = [], []
    for a, b in zip(outline, np.roll(outline, -1, axis=0)):
        base = len(vertices)
        vertices += [[*a, 0.0], [*b, 0.0], [*b, 12.0], [*a, 12.0]]
        faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    pieces = extrusion_pieces(np.asarray(vertices), np.asarray(faces))
    footprints = [shapely.MultiPoint(piece[:, :2]).convex_hull for piece in pieces]
    assert any(f.contains(shapely.Point(4, 16)) for f in footprints) and any(f.contains(shapely.Point(16, 4)) for f in footprints)
    assert not any(f.contains(shapely.Point(15, 15)) for f in footprints), "the notch of the L stays free"
    assert all(np.isclose(piece[:, 2].max(), 12.0) for piece in pieces)


def test_a_build_made_with_other_hull_library_versions_is_not_current(tmp_path):
    """Such a catalogue build is rebuilt on load: other versions may give other collision hulls."""
    import json

    from l2s_mj.scenes.build import BUILDER_VERSION
    from l2s_mj.scenes.hulls import hull_library_versions
    from l2s_mj.scenes.scene import _is_current

    meta = {"builder_version": BUILDER_VERSION, "hull_libraries": hull_library_versions()}
    (tmp_path / "scene.json").write_text(json.dumps(meta))
    assert _is_current(tmp_path)
    for stale in ({**meta, "hull_libraries": {**meta["hull_libraries"], "manifold3d": "4.0.0"}},
                  {"builder_version": BUILDER_VERSION}):
        (tmp_path / "scene.json").write_text(json.dumps(stale))
        assert not _is_current(tmp_path)
