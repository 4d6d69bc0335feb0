"""Ownership that cannot be faked (issue 29): a command writes over a file only when its ledger says it
wrote those very bytes; a user's file of a common name is refused, --force or not, and a refused
folder receives nothing. Full and read-only disks: one line, exit 2, nothing half-written."""

import errno
import json
import os
from pathlib import Path

import pytest

from l2s_mj import io
from l2s_mj.cli import main
from l2s_mj.errors import L2SError
from l2s_mj.utilities.learned import DEFAULT_CHECKPOINT

TINY_BENCH = {"name": "tiny", "scenes": ["default"], "utilities": ["oracle", "frontier"], "episodes": 1,
              "rerun": False, "episode": {"steps": 1, "camera": {"width": 32, "height": 24}}}
EXPLORE = ["explore", "--utility", "frontier", "--no-mesh", "--scene", "default", "--steps", "1", "--width", "32",
           "--height", "24"]


def tree(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None for p in sorted(root.rglob("*"))}


def run_cli(argv, capsys) -> tuple[int, str]:
    code = main([str(arg) for arg in argv])
    return code, capsys.readouterr().err


@pytest.fixture
def user(tmp_path, monkeypatch):
    """A user's folder holding files with the names the commands write, and a tiny bench config."""
    folder = tmp_path / "mine"
    for name, text in (("settings.json", '{"editor.tabSize": 2}'), ("results.json", '{"mine": 1}'),
                       ("report.md", "# mine"), ("trace.json", '{"my": "trace"}'), ("run.rrd", "my recording"),
                       ("manifest.json", '{"my": "manifest"}')):
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)
    episode = "episode = {steps = 1, camera = {width = 32, height = 24}}\n"
    (tmp_path / "tiny.toml").write_text("".join(f"{k} = {json.dumps(v)}\n" for k, v in TINY_BENCH.items()
                                                if k != "episode") + episode)
    monkeypatch.chdir(tmp_path)
    return folder


@pytest.mark.parametrize("argv", [
    ["bench", "--config", "tiny.toml", "--out", "mine"],
    ["bench", "--config", "tiny.toml", "--out", "link"],
    ["bench", "--config", "tiny.toml", "--out", "mine", "--force"],
    [*EXPLORE, "--out", "mine"],
    [*EXPLORE, "--out", "mine", "--force"],
    ["datagen", "--scene", "default", "--samples", "5", "--episodes", "1", "--workers", "1", "--quiet", "--steps", "1",
     "--width", "32", "--height", "24", "--out", "mine", "--force"],
], ids=["bench", "bench via a symlink", "bench --force", "explore", "explore --force", "datagen --force"])
def test_a_users_files_of_common_names_are_refused_and_the_folder_receives_nothing(argv, user, capsys):
    (user.parent / "link").symlink_to(user)
    before = tree(user)
    code, stderr = run_cli(argv, capsys)
    assert code == 2 and "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    assert tree(user) == before
    if "--force" in argv:
        assert "was not written by l2s" in stderr and "never replaces it" in stderr


def test_a_forged_or_old_mark_does_not_make_a_folder_the_commands(user, capsys):
    for mark, says in (('{"command": "bench"}', "the marker of an older l2s"), ("not json", "not an l2s output ledger")):
        (user / io.OUTPUT_MARK).write_text(mark)
        before = tree(user)
        code, stderr = run_cli(["bench", "--config", "tiny.toml", "--out", "mine", "--force"], capsys)
        assert code == 2 and tree(user) == before and says in stderr and len(stderr.strip().splitlines()) == 1, stderr


def test_an_output_changed_by_the_user_is_no_longer_the_commands_own(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*EXPLORE, "--out", str(out)]) == 0
    ledger = json.loads((out / io.OUTPUT_MARK).read_text())
    assert set(ledger["outputs"]["explore"]["files"]) == {"trace.json", "run.rrd"}
    assert main([*EXPLORE, "--out", str(out)]) == 0  # its own output: replaced
    (out / "trace.json").write_text('{"edited": "by hand"}')
    code, stderr = run_cli([*EXPLORE, "--out", out], capsys)
    assert code == 2 and "trace.json: exists and was not written by l2s explore (or was changed since)" in stderr
    assert (out / "trace.json").read_text() == '{"edited": "by hand"}'


def test_a_write_that_began_and_did_not_finish_stays_the_commands(tmp_path):
    folder = tmp_path / "out"
    with io.output_dir(folder, "explore", files=("trace.json",)):
        io.atomic_write_text(folder / "trace.json", "one")
    io._record(folder, "explore", files={"trace.json": None})  # a kill between the write and its record
    (folder / "trace.json").write_text("half")
    with io.output_dir(folder, "explore", files=("trace.json",)):
        io.atomic_write_text(folder / "trace.json", "two")
    assert (folder / "trace.json").read_text() == "two" and io.owns_file(folder / "trace.json", "explore")


@pytest.mark.parametrize("argv, name", [
    (["train", "--data", "nowhere", "--out", "model.pt"], "model.pt"),
    (["train", "--data", "nowhere", "--out", "notes.pt"], "notes.README.md"),
    (["eval-model", DEFAULT_CHECKPOINT, "--data", "nowhere", "--json", "mine.json"], "mine.json"),
    (["eval-model", DEFAULT_CHECKPOINT, "--data", "nowhere", "--markdown", "mine.md"], "mine.md"),
    (["compare", "--scene", "default", "--utilities", "frontier,random", "--out", "mine.rrd"], "mine.rrd"),
], ids=["train --out", "train's README beside --out", "eval-model --json", "eval-model --markdown", "compare --out"])
def test_an_existing_explicit_output_file_is_refused_before_any_work(argv, name, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / name).write_text("the user's")
    code, stderr = run_cli(argv, capsys)
    assert code == 2 and f"{name}: exists and is not an earlier output of l2s" in stderr and "--force" in stderr
    assert (tmp_path / name).read_text() == "the user's"


def test_an_explicit_output_file_is_replaced_when_it_is_the_commands_own_or_forced(tmp_path):
    path = tmp_path / "table.json"
    io.output_file(path, "--json", "eval-model")
    io.atomic_write_text(path, "first")
    io._CLAIMED.clear()  # a later run
    io.output_file(path, "--json", "eval-model")
    path.write_text("the user's now")
    io._CLAIMED.clear()
    with pytest.raises(L2SError, match="exists and is not an earlier output of l2s eval-model"):
        io.output_file(path, "--json", "eval-model")
    io.output_file(path, "--json", "eval-model", force=True)
    io.atomic_write_text(path, "second")
    assert path.read_text() == "second"
    io._CLAIMED.clear()


def test_a_full_disk_is_one_line_exit_2_and_leaves_nothing_half_written(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    real_replace = os.replace

    def full(src, dst):
        if str(dst).endswith("trace.json"):
            raise OSError(errno.ENOSPC, "No space left on device")
        real_replace(src, dst)

    monkeypatch.setattr(io.os, "replace", full)
    code, stderr = run_cli([*EXPLORE, "--out", out], capsys)
    assert code == 2 and len([line for line in stderr.splitlines() if ": error:" in line]) == 1, stderr
    assert "Traceback" not in stderr and "trace.json: no space left on the device" in stderr
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp") or p.name == "trace.json"]


def test_an_unwritable_lock_leaves_no_folder_behind(tmp_path, monkeypatch):
    def no_space(*args):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(io.os, "pwrite", no_space)
    with pytest.raises(L2SError, match="not writable"):
        with io.output_dir(tmp_path / "new" / "run", "explore"):
            pass
    assert not (tmp_path / "new").exists()
