"""Output safety: atomic writes, output folders that are claimed and locked, workers that die with
their parent.

Every temporary name is ``.NAME.PID.RANDOM.tmp`` beside its target, so the next run can tell the
leftovers of a dead process from the files of a live one (``clean_stale_temps``). An output folder
(``output_dir``) is refused when it holds anything but this command's own earlier output, unless
forced; its files are replaced one by one, never the folder whole; a lock file with an
``flock`` held for the whole run keeps a second process out, and the kernel drops that lock when
its holder dies, so a stale lock is taken over without guessing.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import json
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
from pathlib import Path

from l2s_mj.errors import L2SError

OUTPUT_MARK = ".l2s-output.json"
LOCK_FILE = ".l2s.lock"
PR_SET_PDEATHSIG = 1


def _temp_prefix(name: str) -> str:
    return f".{name}.{os.getpid()}."


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_prefix(path.name), suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, data) -> str:
    """Write ``data`` as indented JSON (atomically); returns the text, for printing."""
    text = json.dumps(data, indent=1)
    atomic_write_text(path, text + "\n")
    return text


def process_alive(pid: int) -> bool:
    """Whether a process with this id exists on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(folder, names, own: bool = False) -> list[Path]:
    """Remove the temporary files and folders of ``names`` (``*`` matches any part of a name) in
    ``folder`` that processes now dead left behind (``own``: this process's instead)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    patterns = [re.compile(rf"^\.{re.escape(name).replace(chr(92) + '*', '[^/]*')}\.(\d+)(\.[^/]*)?\.tmp$")
                for name in names]
    removed = []
    for entry in folder.iterdir():
        for pattern in patterns:
            match = pattern.match(entry.name)
            pid = int(match.group(1)) if match else None
            if match and (pid == os.getpid() if own else pid != os.getpid() and not process_alive(pid)):
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    with contextlib.suppress(FileNotFoundError):
                        entry.unlink()
                removed.append(entry)
                break
    return removed


@contextlib.contextmanager
def atomic_dir(path):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` whole.

    Only for folders that belong wholly to their writer (claim them with ``output_dir`` first);
    temporary folders of earlier runs that died are removed on entry.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path.parent, [path.name])
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=_temp_prefix(path.name), suffix=".tmp"))
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _os_reason(error: OSError) -> str:
    return error.strerror or type(error).__name__


def check_writable_file(path, what: str) -> Path:
    """Raise L2SError unless a file could be written at ``path`` (a probe in the nearest existing
    folder, removed at once; nothing is left behind)."""
    path = Path(path)
    try:
        if path.is_dir():
            raise L2SError(f"{what} {path}: is a folder, not a file")
        ancestor = path.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise L2SError(f"{what} {path}: {ancestor} is not a folder")
        shutil.rmtree(tempfile.mkdtemp(dir=ancestor, prefix=_temp_prefix(path.name), suffix=".tmp"))
    except OSError as error:
        raise L2SError(f"{what} {_shown_path(path)}: not writable ({_os_reason(error)})") from None
    return path


class OutputDir:
    """A claimed, locked output folder (see ``output_dir``)."""

    def __init__(self, path: Path, command: str, created: list[Path], fresh: bool):
        self.path = path
        self.command = command
        self.created = created
        self.fresh = fresh
        self._lock_fd: int | None = None

    def lock(self) -> None:
        lock_path = self.path / LOCK_FILE
        while True:
            try:
                fd = os.open(lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as error:
                raise L2SError(f"output folder {self.path}: not writable ({_os_reason(error)})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_lock(fd)
                os.close(fd)
                raise L2SError(
                    f"output folder {self.path}: in use by another l2s {holder.get('command', '?')} "
                    f"(pid {holder.get('pid', '?')}); wait for it to finish or choose another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(lock_path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command})
        os.ftruncate(fd, 0)
        os.pwrite(fd, record.encode(), 0)
        self._lock_fd = fd

    def release(self) -> None:
        if self._lock_fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path / LOCK_FILE)
        os.close(self._lock_fd)
        self._lock_fd = None

    def mark(self) -> None:
        atomic_write_text(self.path / OUTPUT_MARK, json.dumps({"command": self.command}) + "\n")

    def discard_if_unused(self) -> None:
        """Undo the claim of a folder that was missing or empty when nothing was written into it:
        remove its mark, and the folders the claim created."""
        ours = {OUTPUT_MARK, LOCK_FILE}
        if not self.fresh or self._lock_fd is None:
            return
        with contextlib.suppress(OSError):
            if not [p for p in self.path.iterdir() if p.name not in ours]:
                (self.path / OUTPUT_MARK).unlink(missing_ok=True)
        for folder in reversed(self.created):
            try:
                leftovers = [p for p in folder.iterdir() if p.name not in ours]
                if leftovers:
                    return
                for name in ours:
                    with contextlib.suppress(FileNotFoundError):
                        (folder / name).unlink()
                folder.rmdir()
            except OSError:
                return


def _read_lock(fd: int) -> dict:
    try:
        return json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        return {}


def is_own_output(path, command: str) -> bool:
    """Whether ``path`` carries the mark of an earlier ``l2s COMMAND``."""
    try:
        return json.loads((Path(path) / OUTPUT_MARK).read_text()).get("command") == command
    except (OSError, ValueError, AttributeError):
        return False


def _create_folder(path: Path) -> list[Path]:
    missing = []
    probe = path
    while not probe.exists() and not probe.is_symlink():
        missing.append(probe)
        if probe == probe.parent:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise L2SError(f"output folder {path}: {probe} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise L2SError(f"output folder {_shown_path(path)}: cannot create it ({_os_reason(error)})") from None
    return list(reversed(missing))


def _shown_path(path: Path) -> str:
    text = str(path)
    return text if len(text) <= 120 else f"{text[:60]}...{text[-40:]}"


def _check_claimable(path: Path, command: str, force: bool, recognise) -> bool:
    """Refuse a folder of other files (unless ``force``); returns whether it is missing or empty."""
    if path.exists() and not path.is_dir():
        raise L2SError(f"output folder {path}: is a file, not a folder")
    if not path.is_dir():
        return True
    contents = [p.name for p in path.iterdir() if p.name != LOCK_FILE]
    own = is_own_output(path, command) or (recognise is not None and recognise(path))
    if contents and not own and not force:
        raise L2SError(
            f"output folder {path}: not empty and not the output of an earlier "
            f"l2s {command}; choose another --out, or pass --force to add this command's files beside them")
    return not contents


@contextlib.contextmanager
def output_dir(path, command: str, force: bool = False, recognise=None, temp_names=()):
    """Claim ``path`` as the output folder of ``l2s COMMAND`` for the duration of the block.

    A folder that is missing or empty is created; one that holds files is used only when it is this
    command's own earlier output (its mark, or ``recognise(path)`` for outputs that predate the mark)
    or with ``force`` (its files are kept; this command's files are added or replaced). The folder is
    locked; temporary files of ``temp_names`` left by dead runs are removed. When the block fails, its
    own temporary files go, and a folder that was missing or empty is left as it was.
    """
    path = Path(path)
    try:
        fresh = _check_claimable(path, command, force, recognise)
        created = _create_folder(path)
    except OSError as error:
        raise L2SError(f"output folder {_shown_path(path)}: unusable ({_os_reason(error)})") from None
    claim = OutputDir(path, command, created, fresh)
    try:
        claim.lock()
        claim.mark()
        clean_stale_temps(path, temp_names)
        yield claim
    except BaseException:
        clean_stale_temps(path, temp_names, own=True)
        claim.discard_if_unused()
        raise
    finally:
        claim.release()


def die_with_parent(parent_pid: int) -> None:
    """In a worker process: be killed when ``parent_pid`` dies (Linux parent-death signal).

    Without it, the workers of a parent killed with SIGKILL keep writing into its output folder.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)
