"""The hostile pass of issue 29, rerun: every case a careless or hostile user tried, one command each.

Each case runs ``python -m l2s_mj ...`` in a fresh folder with a time limit (``--timeout``, 60 s)
and records its exit code, whether it printed a traceback, died of a signal (a segfault), hung
(ran past the limit), changed or removed a file of the user's (every file under the case's protected
paths, compared byte for byte) or left what it must not (a refused folder's ledger, say) and the first line of its stderr. A case passes when its exit code is the one it
expects (2 for bad input: one error line) and none of those happened. The disk cases mount small
tmpfs file systems (root only; skipped otherwise). Prints one JSON object: the cases and the totals.

    python eval/hostile_pass.py [--only WORD] [--timeout 60] [--out eval/results/hostile_pass.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from l2s_mj.executor import cpu_model

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--steps", "1", "--width", "32", "--height", "24"]
TINY_BENCH = {"name": "tiny", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 1,
              "rerun": False, "episode": {"steps": 1, "camera": {"width": 32, "height": 24}}}
NOWHERE = "127.0.0.1:9"  # the discard port: nothing listens there


@dataclass
class Case:
    name: str
    argv: list[str]
    setup: callable = None  # setup(folder) -> None: makes the user's files; folder is the working directory
    protect: list[str] = field(default_factory=list)  # paths (relative) whose files must all stay byte for byte
    absent: list[str] = field(default_factory=list)  # paths that must not exist afterwards
    expect: int = 2
    stderr_has: str | None = None  # a text the error line (or a warning) must hold
    root_only: bool = False


def tree_bytes(path: Path) -> dict:
    if path.is_symlink() or path.is_file():
        return {"": path.read_bytes()}
    if not path.is_dir():
        return {}
    return {str(p.relative_to(path)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(path.rglob("*")) if not p.is_symlink()}


def write(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data if isinstance(data, bytes) else data.encode())


def toml_value(value) -> str:
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key} = {toml_value(item)}" for key, item in value.items()) + "}"
    return json.dumps(value)


def toml(values: dict) -> str:
    return "".join(f"{key} = {toml_value(value)}\n" for key, value in values.items())


def user_bench_folder(folder: Path) -> None:
    write(folder / "mine" / "settings.json", json.dumps({"editor.tabSize": 2}))
    write(folder / "mine" / "report.md", "# my report\n")
    write(folder / "mine" / "results.json", json.dumps({"mine": True}))
    write(folder / "tiny.toml", toml(TINY_BENCH))


def user_run_folder(folder: Path) -> None:
    write(folder / "mine" / "trace.json", '{"my": "trace"}')
    write(folder / "mine" / "run.rrd", b"my recording")


def scene_copy(folder: Path) -> Path:
    from l2s_mj.scenes import load_scene

    source = load_scene("default").dir
    target = folder / "scene"
    shutil.copytree(source, target)
    return target


def break_scene(how: str):
    def setup(folder: Path) -> None:
        scene = scene_copy(folder)
        if how == "xml_truncated":
            write(scene / "scene.xml", (scene / "scene.xml").read_bytes()[:300])
        elif how == "xml_empty":
            write(scene / "scene.xml", b"")
        elif how == "xml_garbage":
            write(scene / "scene.xml", np.random.default_rng(0).bytes(4096))
        elif how == "mesh_missing":
            (scene / "assets" / "building_000.obj").unlink()
        elif how == "texture_missing":
            (scene / "assets" / "sky.png").unlink()
        elif how == "json_truncated":
            write(scene / "scene.json", (scene / "scene.json").read_bytes()[:100])
        elif how == "npz_truncated":
            write(scene / "surface_voxels.npz", (scene / "surface_voxels.npz").read_bytes()[:1000])
        write(folder / "trace.json", TRACE.read_bytes())
    return setup


def colliding_manifest(folder: Path) -> None:
    """A copy of the default scene whose first manifest start lies inside a building."""
    from l2s_mj.scenes import read_scene

    scene = read_scene(scene_copy(folder))
    solid = np.argwhere(scene.occupied[:, :, 8:])[0] + [0, 0, 8]
    manifest = json.loads((scene.dir / "starts.json").read_text())
    manifest["poses"][0][:3] = scene.voxel_centres(solid).tolist()
    write(scene.dir / "starts.json", json.dumps(manifest))


def obj_boxes(path: Path, centres, size: float = 5.0) -> None:
    lines, offset = [], 0
    for cx, cy in centres:
        for dx in (0, size):
            for dy in (0, size):
                for dz in (0, size):
                    lines.append(f"v {cx + dx} {cy + dy} {dz}")
        for a, b, c in ((1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2), (3, 4, 8), (3, 8, 7),
                        (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4)):
            lines.append(f"f {a + offset} {b + offset} {c + offset}")
        offset += 8
    write(path, "\n".join(lines) + "\n")


def sparse_scene(folder: Path) -> None:
    """A 10 km square with a 20 m box every 1 km, imported at 4 m voxels (the grid budget's)."""
    obj_boxes(folder / "sparse.obj", [(x, y) for x in range(0, 10_001, 1000) for y in range(0, 10_001, 1000)], 20.0)
    run([sys.executable, "-m", "l2s_mj", "scenes", "import", "sparse.obj", "--name", "sparse", "--out", "s",
         "--quiet", "--voxel-size", "4"], folder, 120)


def triangle_soup(path: Path, triangles: int) -> None:
    rng = np.random.default_rng(0)
    corners = rng.uniform(0, 60, (triangles, 1, 3)) + rng.uniform(0, 0.5, (triangles, 3, 3))
    corners[:, :, 2] = np.abs(corners[:, :, 2]) + 0.1
    vertices = "\n".join(f"v {x:.3f} {y:.3f} {z:.3f}" for x, y, z in corners.reshape(-1, 3))
    faces = "\n".join(f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(triangles))
    write(path, vertices + "\n" + faces + "\n")


class Evil:
    def __reduce__(self):
        return (os.system, ("touch pwned",))


def dataset(folder: Path) -> None:
    shutil.copytree(DATASET, folder / "data")


TRACE: Path
DATASET: Path


def prepare(cache: Path) -> None:
    """A trace and a tiny dataset of the default scene, made once for the cases that read them."""
    global TRACE, DATASET
    TRACE, DATASET = cache / "run" / "trace.json", cache / "data"
    run([sys.executable, "-m", "l2s_mj", "explore", "--scene", "default", "--utility", "frontier", "--no-mesh",
         *TINY, "--out", str(cache / "run")], cache, 300)
    run([sys.executable, "-m", "l2s_mj", "datagen", "--scene", "default", "--samples", "40", "--episodes", "2",
         "--workers", "1", "--quiet", *TINY, "--out", str(DATASET)], cache, 300)


def cases() -> list[Case]:
    explore = ["explore", "--utility", "frontier", "--no-mesh", *TINY]
    datagen = ["datagen", "--samples", "5", "--episodes", "1", "--workers", "1", "--quiet", *TINY]
    listed = [
        # data loss
        Case("bench --out a user's folder with settings.json", ["bench", "--config", "tiny.toml", "--out", "mine"],
             user_bench_folder, ["mine"], ["mine/.l2s-output.json"]),
        Case("bench --out a symlink to a user's folder", ["bench", "--config", "tiny.toml", "--out", "link"],
             lambda f: (user_bench_folder(f), os.symlink("mine", f / "link")), ["mine"]),
        Case("bench --force over a user's results.json", ["bench", "--config", "tiny.toml", "--out", "mine", "--force"],
             user_bench_folder, ["mine"], stderr_has="results.json"),
        Case("bench --force with a user's .l2s-output.json", ["bench", "--config", "tiny.toml", "--out", "mine", "--force"],
             lambda f: (user_bench_folder(f), write(f / "mine" / ".l2s-output.json", '{"command": "bench"}')),
             ["mine"]),
        Case("explore --force over a user's trace.json and run.rrd", [*explore, "--scene", "default", "--out", "mine",
                                                                      "--force"],
             user_run_folder, ["mine"], stderr_has="trace.json"),
        Case("explore --out a user's folder", [*explore, "--scene", "default", "--out", "mine"], user_run_folder,
             ["mine"], ["mine/.l2s-output.json"]),
        Case("train --out over a user's model.pt", ["train", "--data", "data", "--out", "model.pt", "--epochs", "1"],
             lambda f: (dataset(f), write(f / "model.pt", b"my model")), ["model.pt"], stderr_has="model.pt"),
        Case("train --out beside a user's model.README.md", ["train", "--data", "data", "--out", "model.pt",
                                                             "--epochs", "1"],
             lambda f: (dataset(f), write(f / "model.README.md", "my notes")), ["model.README.md"]),
        Case("eval-model --json over a user's file", ["eval-model", str(ROOT / "l2s_mj/data/checkpoints/learned.pt"), "--data",
                                                      "data", "--json", "mine.json"],
             lambda f: (dataset(f), write(f / "mine.json", "{}")), ["mine.json"]),
        Case("eval-model --markdown over a user's file", ["eval-model", str(ROOT / "l2s_mj/data/checkpoints/learned.pt"),
                                                          "--data", "data", "--markdown", "mine.md"],
             lambda f: (dataset(f), write(f / "mine.md", "# mine")), ["mine.md"]),
        Case("compare --out over a user's .rrd", ["compare", "--scene", "default", "--utilities", "frontier,random",
                                                  *TINY, "--out", "mine.rrd"],
             lambda f: write(f / "mine.rrd", b"my recording"), ["mine.rrd"]),
        Case("compare --out a folder named .rrd", ["compare", "--scene", "default", "--utilities", "frontier,random",
                                                   *TINY, "--out", "dir.rrd"],
             lambda f: (f / "dir.rrd").mkdir(), ["dir.rrd"]),
        Case("datagen --force with a user's file of the temp pattern", [*datagen, "--scene", "default", "--out",
                                                                        "mine", "--force"],
             lambda f: write(f / "mine" / "shards" / ".x-000001.h5.y.tmp", b"mine"), ["mine"]),
        Case("datagen --force over a user's manifest.json", [*datagen, "--scene", "default", "--out", "mine",
                                                             "--force"],
             lambda f: write(f / "mine" / "manifest.json", '{"my": "manifest"}'), ["mine"],
             stderr_has="manifest.json"),
        Case("datagen --out a user's folder", [*datagen, "--scene", "default", "--out", "mine"],
             lambda f: write(f / "mine" / "notes.txt", "mine"), ["mine"], ["mine/manifest.json",
                                                                            "mine/.l2s-output.json"]),
        Case("datagen-cities --out with a foreign cities.json", ["datagen-cities", "--config",
                                                                 str(ROOT / "eval/configs/cities_small.toml"),
                                                                 "--out", "mine"],
             lambda f: write(f / "mine" / "cities.json", '{"config": {}}'), ["mine"]),
        Case("starts make --out over a user's file", ["starts", "make", "--scene", "default", "--out", "mine.json"],
             lambda f: write(f / "mine.json", "{}"), ["mine.json"]),
        Case("starts make --out DIR --force", ["starts", "make", "--scene", "default", "--out", "dir", "--force"],
             lambda f: (f / "dir").mkdir(), ["dir"], stderr_has="name the manifest file"),
        # broken scene folders
        *[Case(f"{command[0]} {command[1] if command[0] in ('sensor', 'starts') else ''} on a scene with {how}".replace(
            "  ", " "), command, break_scene(how), ["scene"])
          for how in ("xml_truncated", "xml_empty", "xml_garbage", "mesh_missing", "texture_missing",
                      "json_truncated", "npz_truncated")
          for command in ([*explore, "--scene", "scene", "--out", "run"],
                          ["sensor", "check", "--scene", "scene", "--poses", "1", "--resolution", "32x24",
                           "--noise", "low"],
                          [*datagen, "--scene", "scene", "--out", "data"],
                          ["starts", "show", "--scene", "scene"],
                          ["replay", "trace.json", "--scene", "scene"])],
        # tracebacks
        Case("explore --utility learned --device cuda:7", [*explore, "--scene", "default", "--utility", "learned",
                                                           "--device", "cuda:7", "--out", "run"]),
        Case("sensor check --pose 1e9 1e9 1e9", ["sensor", "check", "--pose", "1e9", "1e9", "1e9", "--resolution",
                                                 "32x24", "--noise", "low"]),
        Case("scenes build default --seed -1", ["scenes", "build", "default", "--seed", "-1", "--out", "s"]),
        Case("a binary file as a bench config", ["bench", "--config", "binary.toml", "--out", "out"],
             lambda f: write(f / "binary.toml", np.random.default_rng(1).bytes(2048))),
        Case("a bench config given to datagen-cities", ["datagen-cities", "--config",
                                                        str(ROOT / "l2s_mj/benchmark/configs/quick.toml"), "--out", "out"]),
        Case("a mesh with 1e30 coordinates", ["scenes", "import", "huge.obj", "--name", "huge", "--out", "s"],
             lambda f: write(f / "huge.obj", "v 0 0 0\nv 1e30 0 0\nv 0 1e30 0\nv 0 0 1e30\nf 1 2 3\nf 1 2 4\n"
                             "f 1 3 4\nf 2 3 4\n")),
        Case("a binary .obj", ["scenes", "import", "binary.obj", "--name", "binary", "--out", "s"],
             lambda f: write(f / "binary.obj", np.random.default_rng(2).bytes(4096)), stderr_has="binary.obj"),
        Case("a malicious pickle as a checkpoint", [*explore, "--scene", "default", "--utility", "learned",
                                                    "--checkpoint", "evil.pt", "--out", "run"],
             lambda f: write(f / "evil.pt", pickle.dumps(Evil())), absent=["pwned"], stderr_has="evil.pt"),
        Case("a truncated dataset manifest.json", ["train", "--data", "data", "--out", "m.pt", "--epochs", "1"],
             lambda f: (dataset(f), write(f / "data" / "manifest.json",
                                          (f / "data" / "manifest.json").read_bytes()[:50])),
             stderr_has="l2s datagen"),
        # bounded waits and work
        Case("bench --ray where nothing listens", ["bench", "--config", "tiny.toml", "--out", "out", "--ray", NOWHERE],
             user_bench_folder),
        Case("datagen --ray where nothing listens", [*datagen[:5], *datagen[7:], "--scene", "default", "--out", "data",
                                                     "--ray", NOWHERE]),
        Case("starts make --min-surface 100000000", ["starts", "make", "--scene", "default", "--min-surface",
                                                     "100000000", "--out", "new.json"], absent=["new.json"]),
        Case("scenes build default --size 1e9", ["scenes", "build", "default", "--size", "1e9", "--out", "s"],
             absent=["s"]),
        Case("datagen --workers 1000", [*datagen, "--scene", "default", "--out", "data", "--workers", "1000"],
             expect=0, stderr_has="--workers"),
        Case("bench --workers 1000", ["bench", "--config", "tiny.toml", "--out", "out", "--workers", "1000",
                                      "--quiet"], user_bench_folder, expect=0, stderr_has="--workers"),
        Case("first explore of a sparse 10 km imported scene", ["explore", "--scene", "s", "--utility", "frontier",
                                                                "--no-mesh", *TINY, "--out", "run"],
             sparse_scene, expect=None),
        # accepted without a word
        Case("starts show with a start inside a building", ["starts", "show", "--scene", "scene"], colliding_manifest,
             stderr_has="start 0"),
        Case("explore from a manifest start inside a building", [*explore, "--scene", "scene", "--out", "run"],
             colliding_manifest, stderr_has="start 0"),
        Case("--hull-time-limit -1", ["scenes", "build", "default", "--hull-time-limit", "-1", "--out", "s"]),
        Case("compare --utilities frontier,,random", ["compare", "--scene", "default", "--utilities",
                                                      "frontier,,random", *TINY]),
        Case("scenes build default --voxel-size -1", ["scenes", "build", "default", "--voxel-size", "-1", "--out",
                                                      "s"]),
        Case("scenes import --scale 0", ["scenes", "import", "box.obj", "--name", "box", "--scale", "0", "--out", "s"],
             lambda f: obj_boxes(f / "box.obj", [(0, 0)])),
        Case("datagen --workers 0", [*datagen, "--scene", "default", "--out", "data", "--workers", "0"]),
        Case("bench --episodes -1", ["bench", "--config", "tiny.toml", "--episodes", "-1", "--out", "out"],
             user_bench_folder),
        Case("sensor check --poses 0", ["sensor", "check", "--poses", "0"]),
        Case("starts make --count 0", ["starts", "make", "--scene", "default", "--count", "0", "--out", "n.json"]),
        Case("train --lr -1", ["train", "--data", "data", "--out", "m.pt", "--lr", "-1"], dataset),
        Case("explore --steps -1", [*explore[:-6], "--steps", "-1", "--scene", "default", "--out", "run"]),
        Case("explore --rerun-every 0", [*explore, "--scene", "default", "--rerun-every", "0", "--out", "run"]),
        Case("datagen --ray-bin-deg -1", [*datagen, "--scene", "default", "--out", "data", "--ray-bin-deg", "-1"]),
        # import warns about slow episodes
        Case("import of a 20k-triangle soup warns", ["scenes", "import", "soup.obj", "--name", "soup", "--out", "s",
                                                     "--quiet", "--hull-time-limit", "1"],
             lambda f: triangle_soup(f / "soup.obj", 20_000), expect=None, stderr_has="hulls"),
        # disk full, read-only
        Case("datagen resuming on a full disk", [*datagen, "--scene", "default", "--out", "disk/data", "--episodes",
                                                 "3", "--samples", "100"],
             lambda f: full_disk(f, with_dataset=True), ["disk/data/shards"], root_only=True),
        Case("explore onto a full disk", [*explore, "--scene", "default", "--out", "disk/run"],
             full_disk, absent=["disk/run"], root_only=True),
        Case("explore onto a disk with no space at all", [*explore, "--scene", "default", "--out", "disk/new/run"],
             lambda f: full_disk(f, spare=0), absent=["disk/new"], root_only=True),
        Case("datagen resuming with 64 KiB left", [*datagen, "--scene", "default", "--out", "disk/data", "--episodes",
                                                   "3", "--samples", "100"],
             lambda f: full_disk(f, with_dataset=True, spare=64 << 10), ["disk/data/shards"], root_only=True),
        Case("datagen resumes once the full disk has room again", [*datagen, "--scene", "default", "--out",
                                                                   "disk/data", "--episodes", "3", "--samples", "100"],
             resume_after_full_disk, ["disk/data/shards"], expect=0, root_only=True),
        Case("explore with 64 KiB left", [*explore, "--scene", "default", "--out", "disk/run"],
             lambda f: full_disk(f, spare=64 << 10), absent=["disk/run"], root_only=True),
        Case("train onto a full disk", ["train", "--data", "data", "--out", "disk/m.pt", "--epochs", "1"],
             lambda f: (dataset(f), full_disk(f, spare=16 << 10)), absent=["disk/m.pt"], root_only=True),
        Case("explore onto a read-only file system", [*explore, "--scene", "default", "--out", "ro/run"],
             read_only, absent=["ro/run"], root_only=True),
        Case("eval-model --json onto a full disk", ["eval-model", str(ROOT / "l2s_mj/data/checkpoints/learned.pt"), "--data",
                                                    "data", "--json", "disk/r.json"],
             lambda f: (dataset(f), full_disk(f)), absent=["disk/r.json"], root_only=True),
    ]
    return listed


MOUNTS: list[Path] = []


def full_disk(folder: Path, with_dataset: bool = False, spare: int = 0) -> None:
    """A 4 MiB tmpfs at ``folder/disk``, filled up (after a tiny dataset, when asked)."""
    disk = folder / "disk"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)], check=True)
    MOUNTS.append(disk)
    if with_dataset:
        shutil.copytree(DATASET, disk / "data")
    fd = os.open(disk / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError:
        pass
    finally:
        os.close(fd)
    if spare:
        os.truncate(disk / "filler", max(0, os.path.getsize(disk / "filler") - spare))


def resume_after_full_disk(folder: Path) -> None:
    """A datagen that stopped on a full disk, and the disk freed again."""
    full_disk(folder, with_dataset=True, spare=64 << 10)
    run([sys.executable, "-m", "l2s_mj", "datagen", "--scene", "default", "--samples", "100", "--episodes", "3",
         "--workers", "1", "--quiet", *TINY, "--out", "disk/data"], folder, 120)
    (folder / "disk" / "filler").unlink()


def read_only(folder: Path) -> None:
    disk = folder / "ro"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m,ro", "tmpfs", str(disk)], check=True)
    MOUNTS.append(disk)


def run(argv, cwd: Path, timeout: float) -> dict:
    started = time.perf_counter()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    process = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               start_new_session=True)
    try:
        stdout, stderr = process.communicate(timeout=timeout)
        hung = False
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, 9)
        stdout, stderr = process.communicate()
        hung = True
    return {"code": process.returncode, "stderr": stderr.decode(errors="replace"), "hung": hung,
            "seconds": round(time.perf_counter() - started, 1)}


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if ": error:" in line]


def run_case(case: Case, timeout: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="hostile-") as name:
        folder = Path(name)
        try:
            if case.setup is not None:
                case.setup(folder)
            before = {path: tree_bytes(folder / path) for path in case.protect}
            outcome = run([sys.executable, "-m", "l2s_mj", *case.argv], folder, timeout)
            after = {path: tree_bytes(folder / path) for path in case.protect}
            lost = [path for path in case.protect
                    if any(after[path].get(name, "gone") != data for name, data in before[path].items())]
            lost += [path for path in case.absent if (folder / path).exists()]
        finally:
            while MOUNTS:
                subprocess.run(["umount", "-l", str(MOUNTS.pop())], check=False)
    stderr = outcome["stderr"]
    errors = error_lines(stderr)
    first = (errors or [line for line in stderr.splitlines() if line.strip()] or [""])[0]
    traceback = "Traceback (most recent call last)" in stderr
    crashed = outcome["code"] is not None and (outcome["code"] < 0 or outcome["code"] >= 128)
    problems = []
    if traceback:
        problems.append("traceback")
    if crashed and not outcome["hung"]:
        problems.append("crash")
    if outcome["hung"]:
        problems.append("hang")
    if lost:
        problems.append("data loss: " + ", ".join(lost))
    if case.expect is not None and outcome["code"] != case.expect and not outcome["hung"]:
        problems.append(f"exit {outcome['code']}, expected {case.expect}")
    if case.expect == 2 and len(errors) != 1:
        problems.append(f"{len(errors)} error lines")
    if case.stderr_has and case.stderr_has not in stderr:
        problems.append(f"stderr lacks {case.stderr_has!r}")
    return {"case": case.name, "command": repo_relative("l2s " + " ".join(case.argv)), "exit": outcome["code"],
            "seconds": outcome["seconds"], "traceback": traceback, "segfault": crashed and not outcome["hung"],
            "hang": outcome["hung"], "data_loss": bool(lost), "first_stderr": repo_relative(first[:300]),
            "ok": not problems, "problems": problems}


def repo_relative(text: str) -> str:
    """``text`` with this checkout's absolute path made relative (the record names no machine path)."""
    return text.replace(str(ROOT) + os.sep, "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=None, help="run the cases whose name holds this text")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds a case may run (default 60)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()
    selected = [c for c in cases() if args.only is None or args.only in c.name]
    if os.geteuid() != 0:
        selected = [c for c in selected if not c.root_only]
    with tempfile.TemporaryDirectory(prefix="hostile-cache-") as cache:
        prepare(Path(cache))
        rows = []
        for case in selected:
            rows.append(run_case(case, args.timeout))
            print(json.dumps({k: rows[-1][k] for k in ("case", "exit", "seconds", "ok", "problems")}), file=sys.stderr)
    totals = {"cases": len(rows), "passed": sum(r["ok"] for r in rows),
              **{key: sum(r[key] for r in rows) for key in ("traceback", "segfault", "hang", "data_loss")},
              "wrong_exit_or_message": sum(any(p.startswith(("exit", "stderr", "0 error", "2 error")) or
                                               "error lines" in p for p in r["problems"]) for r in rows),
              "cpu": cpu_model(),
              "timeout_s": args.timeout}
    report = {"command": "python eval/hostile_pass.py" + (f" --only {args.only!r}" if args.only else ""),
              "totals": totals, "cases": rows}
    text = json.dumps(report, indent=1)
    if args.out is not None:
        args.out.write_text(text + "\n")
    print(text)
    return 0 if totals["passed"] == totals["cases"] else 1


if __name__ == "__main__":
    sys.exit(main())
