"""No committed file holds an absolute path of the machine that wrote it (results, READMEs, recipes,
checkpoint READMEs, docs): a path under a user's or a scratch folder means nothing elsewhere."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MACHINE_FOLDERS = ("work", "home", "tmp", "root", "Users", "mnt", "scratch", "private/var")
# an absolute path starts a token: not after a word character, a dot (../tmp is relative) or a '~'
MACHINE_PATH = re.compile(r"(?<![\w.~/-])/(?:" + "|".join(map(re.escape, MACHINE_FOLDERS)) + r")/[\w.-]")


def _committed_text_files():
    try:
        names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    for name in filter(None, names.decode().split("\0")):
        try:
            yield name, (ROOT / name).read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError, IsADirectoryError):
            continue


def test_the_pattern_finds_absolute_machine_paths_and_leaves_relative_ones():
    root = "/"  # the samples are built here, so that this file itself holds no machine path
    found = [bool(MACHINE_PATH.search(text)) for text in (
        f'"module_file": "{root}work/main/l2s_mj/utilities/oracle.py"', f"--out {root}tmp/s16/abl2",
        f"| {root}home/me/data |",
        '"module_file": "l2s_mj/utilities/oracle.py"', "--data ../../tmp/run/data", "https://example.org/home/x")]
    assert found == [True, True, True, False, False, False]


def test_no_committed_file_holds_a_machine_path():
    offenders = []
    for name, text in _committed_text_files():
        for number, line in enumerate(text.splitlines(), 1):
            match = MACHINE_PATH.search(line)
            if match:
                offenders.append(f"{name}:{number}: {line[max(0, match.start() - 30):match.end() + 40].strip()}")
    assert not offenders, "absolute machine paths in committed files:\n" + "\n".join(offenders[:30])
