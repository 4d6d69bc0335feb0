"""Output safety: atomic writes, output folders that are claimed and locked, workers that die with
their parent.

Every temporary name is ``.NAME.PID.RANDOM.tmp`` beside its target, so the next run can tell the
leftovers of a dead process from the files of a live one (``clean_stale_temps``). An output folder
(``output_dir``) is refused when it holds anything but this command's own earlier output, unless
forced; its files are replaced one by one, never the folder whole; a lock file with an
``flock`` held for the whole run keeps a second process out, and the kernel drops that lock when
its holder dies, so a stale lock is taken over without guessing.

Ownership is never guessed from a file name: each folder a command writes into holds a ledger
(``OUTPUT_MARK``) of the files (name -> SHA-256 of what it wrote) and subfolders each command made
there. A file is the command's own when the ledger lists it and its bytes still have that digest
(a listed file whose write had begun and not finished, e.g. after a kill, counts as its own too:
the name was free or its own when the write began). Everything else is a user's: kept, never
replaced, ``--force`` or not (``--force`` only lets a command add its files beside them). Explicit
output files (``output_file``) are refused when they exist unless they are the command's own
earlier output or the user passes ``--force``.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import sys
import tempfile
import tomllib
from pathlib import Path

from l2s_mj.errors import L2SError

OUTPUT_MARK = ".l2s-output.json"
LEDGER_FORMAT = "l2s-outputs"
LOCK_FILE = ".l2s.lock"
PR_SET_PDEATHSIG = 1
# errors of the file system rather than of the input: reported as one line naming the file
DISK_ERRORS = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
               errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
               errno.EPERM: "operation not permitted"}
_CLAIMED: dict[str, str] = {}  # real path of a claimed folder or file -> the command writing it (this process)


def _temp_prefix(name: str) -> str:
    return f".{name}.{os.getpid()}."


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file (a reader sees the old or the new bytes);
    in a claimed folder, or to a claimed file, only over the command's own earlier output."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    command = _claim_of(path)
    if command is not None:
        _begin_write(path, command)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temp_prefix(path.name), suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException as error:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(error, OSError) and error.filename is None:
            error.filename = str(path)
        raise
    if command is not None:
        _record(path.parent, command, files={path.name: hashlib.sha256(data).hexdigest()})


def publish_file(tmp, path) -> None:
    """Move a finished temporary file (written by a library, e.g. rerun) into place at ``path``, with
    the same ownership rule as ``atomic_write_bytes``."""
    path = Path(path)
    command = _claim_of(path)
    if command is not None:
        _begin_write(path, command)
    os.replace(tmp, path)
    if command is not None:
        _record(path.parent, command, files={path.name: file_sha256(path)})


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_toml(path, what: str, example: str) -> dict:
    """A TOML file's tables; a file that cannot be read, is not text (``example`` says what it should
    be) or is not valid TOML is one L2SError line that starts with ``what``."""
    try:
        return tomllib.loads(Path(path).read_text())
    except UnicodeDecodeError:
        raise L2SError(f"{what}: not a text file ({example})") from None
    except OSError as error:
        raise L2SError(f"{what}: cannot read ({error.strerror})") from None
    except tomllib.TOMLDecodeError as error:
        raise L2SError(f"{what}: not valid TOML ({error})") from None


def disk_error_line(error: OSError) -> str | None:
    """One line for a full, read-only or forbidden file system (None for other errors)."""
    reason = DISK_ERRORS.get(error.errno)
    if reason is None:
        return None
    where = error.filename if error.filename else "a file"
    return (f"{where}: {reason}; free space or choose a writable place, then run again (finished work is "
            "kept, nothing half-written stays behind)")


def _real(path) -> str:
    return os.path.realpath(path)


def _claim_of(path: Path) -> str | None:
    """The command that claimed ``path`` itself or its folder in this process (None: unclaimed)."""
    return _CLAIMED.get(_real(path)) or _CLAIMED.get(_real(path.parent))


def _read_ledger(folder) -> dict | None:
    """The ledger of ``folder`` ({} when it has none; None when it is unreadable or not a ledger)."""
    path = Path(folder) / OUTPUT_MARK
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != LEDGER_FORMAT or not isinstance(data.get("outputs"), dict):
        return None
    return data


def _first_marker(folder) -> bool:
    """Whether ``folder``'s mark is the first one l2s wrote, ``{"command": NAME}`` only."""
    try:
        data = json.loads((Path(folder) / OUTPUT_MARK).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and set(data) == {"command"} and isinstance(data["command"], str)


def _ledger_entry(folder, command: str) -> dict | None:
    """What ``l2s COMMAND`` recorded in ``folder``'s ledger: {"files": {...}, "folders": [...]} or None."""
    ledger = _read_ledger(folder)
    entry = (ledger or {}).get("outputs", {}).get(command)
    if not isinstance(entry, dict) or not isinstance(entry.get("files"), dict) \
            or not isinstance(entry.get("folders"), list):
        return None
    return entry


def owns_file(path, command: str) -> bool:
    """Whether ``path`` is a file ``l2s COMMAND`` wrote (its ledger digest matches, or its write began)."""
    path = Path(path)
    entry = _ledger_entry(path.parent, command)
    if entry is None or path.name not in entry["files"]:
        return False
    digest = entry["files"][path.name]
    try:
        return digest is None or (path.is_file() and file_sha256(path) == digest)
    except OSError:
        return False


def owns_folder(path, command: str) -> bool:
    """Whether the folder ``path`` was made by ``l2s COMMAND`` inside its output folder."""
    path = Path(path)
    entry = _ledger_entry(path.parent, command)
    return entry is not None and path.name in entry["folders"] and path.is_dir() and not path.is_symlink()


def _record(folder: Path, command: str, files: dict | None = None, folders=()) -> None:
    """Add ``files`` (name -> digest, None: being written) and ``folders`` to ``l2s COMMAND``'s
    entry of ``folder``'s ledger (under an flock of the folder: other processes may record too)."""
    try:
        _update_ledger(folder, command, files, folders)
    except OSError as error:
        if error.filename is None:
            error.filename = str(folder / OUTPUT_MARK)
        raise


def _update_ledger(folder: Path, command: str, files: dict | None, folders) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        ledger = _read_ledger(folder)
        if ledger is None:
            raise L2SError(f"{folder / OUTPUT_MARK}: not an l2s output ledger (damaged or a user's file); "
                           "move it away or choose another output")
        ledger = ledger or {"format": LEDGER_FORMAT, "outputs": {}}
        entry = ledger["outputs"].setdefault(command, {"files": {}, "folders": []})
        entry["files"].update(files or {})
        entry["folders"] = sorted(set(entry["folders"]) | set(folders))
        text = json.dumps(ledger, indent=1, sort_keys=True) + "\n"
        fd_tmp, tmp = tempfile.mkstemp(dir=folder, prefix=_temp_prefix(OUTPUT_MARK), suffix=".tmp")
        try:
            with os.fdopen(fd_tmp, "w") as handle:
                handle.write(text)
            os.chmod(tmp, 0o644)
            os.replace(tmp, folder / OUTPUT_MARK)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
    finally:
        os.close(fd)


def _foreign_file_error(path: Path, command: str) -> L2SError:
    return L2SError(f"{_shown_path(path)}: exists and was not written by l2s {command} (or was changed since); "
                    "it is kept: move it away or choose another output (--force never replaces it)")


def _begin_write(path: Path, command: str) -> None:
    """Refuse to replace a file the command did not write; record the write as begun."""
    claimed_file = _CLAIMED.get(_real(path)) == command
    if (path.exists() or path.is_symlink()) and not claimed_file and not owns_file(path, command):
        raise _foreign_file_error(path, command)
    _record(path.parent, command, files={path.name: None})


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
            raise L2SError(f"{what} {path}: is a folder, not a file; name a file")
        ancestor = path.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise L2SError(f"{what} {path}: {ancestor} is not a folder")
        shutil.rmtree(tempfile.mkdtemp(dir=ancestor, prefix=_temp_prefix(path.name), suffix=".tmp"))
    except OSError as error:
        raise L2SError(f"{what} {_shown_path(path)}: not writable ({_os_reason(error)})") from None
    return path


def output_file(path, what: str, command: str, force: bool = False) -> Path:
    """Claim the explicit output file ``path`` of ``l2s COMMAND`` for this process, before any work:
    refused when it cannot be written, or when it exists and is neither the command's own earlier
    output nor ``force``d (then it is replaced). The command's writes of it record it in its
    folder's ledger, so that the next run recognises it."""
    path = check_writable_file(path, what)
    if (path.exists() or path.is_symlink()) and not force and not owns_file(path, command):
        raise L2SError(f"{what} {_shown_path(path)}: exists and is not an earlier output of l2s {command}; "
                       "pass --force to replace it, or choose another path")
    _CLAIMED[_real(path)] = command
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
        self._lock_fd = fd
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command})
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, record.encode(), 0)
        except OSError as error:
            raise L2SError(f"output folder {self.path}: not writable ({_os_reason(error)}); free space or "
                           "choose another --out") from None

    def release(self) -> None:
        if self._lock_fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path / LOCK_FILE)
        os.close(self._lock_fd)
        self._lock_fd = None

    def own_folder(self, name: str) -> Path:
        """The subfolder ``name``, wholly this command's (made now, or by its earlier run)."""
        folder = self.path / name
        if folder.exists() or folder.is_symlink():
            if not owns_folder(folder, self.command):
                raise L2SError(f"output folder {self.path}: {name}/ was not made by l2s {self.command}; it is "
                               "kept: move it away or choose another --out (--force never writes into it)")
            return folder
        _record(self.path, self.command, folders=[name])
        try:
            folder.mkdir()
        except OSError as error:
            raise L2SError(f"output folder {self.path}: cannot create {name}/ ({_os_reason(error)})") from None
        return folder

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
    """Whether the folder ``path`` holds a ledger entry of an earlier ``l2s COMMAND``."""
    return _ledger_entry(path, command) is not None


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


def relative_path(path) -> str:
    """``path`` as written into a file others read (READMEs, regenerating commands): relative to
    the working directory, so that no machine's absolute path is recorded."""
    return os.path.relpath(path) if os.path.isabs(path) else str(path)


def _shown_path(path: Path) -> str:
    text = str(path)
    return text if len(text) <= 120 else f"{text[:60]}...{text[-40:]}"


def _check_claimable(path: Path, command: str, force: bool, files, folders, forceable: bool) -> bool:
    """Refuse a folder of other files (unless ``force``), and one where a file or folder the command
    writes (``files``: names or glob patterns; ``folders``) exists and is not its own; returns
    whether the folder is missing or empty."""
    if path.exists() and not path.is_dir():
        raise L2SError(f"output folder {path}: is a file, not a folder; choose a folder for --out")
    if not path.is_dir():
        return True
    contents = [p.name for p in path.iterdir() if p.name != LOCK_FILE]
    if _read_ledger(path) is None:
        if _first_marker(path):
            raise L2SError(f"output folder {path}: its {OUTPUT_MARK} is the marker of an older l2s (a command "
                           "name, no file digests), so its files cannot be told from others'; move it away or "
                           "choose another --out")
        raise L2SError(f"output folder {path}: its {OUTPUT_MARK} is not an l2s output ledger (damaged, or a "
                       "user's file); move it away or choose another --out")
    if contents and not is_own_output(path, command) and not force:
        raise L2SError(
            f"output folder {path}: not empty and not the output of an earlier l2s {command}; choose another "
            "--out" + (", or pass --force to add this command's files beside the ones there (they are never "
                       "replaced)" if forceable else " (a new or empty folder)"))
    for pattern in files:
        for found in sorted(path.glob(pattern)):
            if not owns_file(found, command):
                raise _foreign_file_error(found, command)
    for name in folders:
        if (path / name).exists() and not owns_folder(path / name, command):
            raise L2SError(f"output folder {path}: {name}/ was not made by l2s {command}; it is kept: move it "
                           "away or choose another --out (--force never writes into it)")
    return not contents


@contextlib.contextmanager
def output_dir(path, command: str, force: bool = False, files=(), folders=(), forceable: bool = True):
    """Claim ``path`` as the output folder of ``l2s COMMAND`` for the duration of the block.

    A folder that is missing or empty is created; one that holds files is used only when its ledger
    names this command (its own earlier output) or with ``force`` (its files are kept; this
    command's files are added beside them). ``files`` (names or glob patterns) and ``folders`` are
    what the command writes at the top of the folder: any of them that exists and is not the
    command's own refuses the folder before any work, ``force`` or not. Nothing is written into the
    folder before it is accepted; the first write starts its ledger. The folder is locked; temporary
    files of ``files`` left by dead runs of the command are removed. When the block fails, its own
    temporary files go, and a folder that was missing or empty is left as it was. ``forceable``:
    whether the command has a ``--force`` (the refusal says so).
    """
    path = Path(path)
    try:
        fresh = _check_claimable(path, command, force, files, folders, forceable)
        created = _create_folder(path)
    except OSError as error:
        raise L2SError(f"output folder {_shown_path(path)}: unusable ({_os_reason(error)})") from None
    claim = OutputDir(path, command, created, fresh)
    key = _real(path)
    temps = [OUTPUT_MARK, *files] if is_own_output(path, command) else []  # of its earlier runs only
    try:
        claim.lock()
        clean_stale_temps(path, temps)
        _CLAIMED[key] = command
        yield claim
    except BaseException:
        clean_stale_temps(path, files, own=True)
        claim.discard_if_unused()
        raise
    finally:
        _CLAIMED.pop(key, None)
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
