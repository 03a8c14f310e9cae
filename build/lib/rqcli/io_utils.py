"""Atomic file output: a reader never sees a half-written file.

Every writer goes to a temporary file in the destination's own directory (same file system),
then ``os.replace`` moves it over the destination in one step. On an error the temporary
file is removed and the destination is left as it was.

- ``atomic_write_text(path, text)`` / ``atomic_write_json(path, obj)`` for text,
- ``atomic_output(path)`` (a context manager yielding a temporary path with the same suffix)
  for writers that want a file name, e.g. ``imageio`` or ``Figure.savefig``;
- ``atomic_dir(path)`` for a directory written as one unit (a checkpoint: model + replay
  buffer + state), and ``recover_dir(path)`` after a kill in the middle of its swap;
- ``create_lock_file`` / ``read_lock_file`` / ``remove_lock_file`` / ``pid_alive``: a lock
  file created atomically (``O_CREAT | O_EXCL``) that names its process (pid, host, start).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import socket
import stat
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_dir",
    "atomic_output",
    "atomic_write_json",
    "atomic_write_text",
    "create_lock_file",
    "json_ready",
    "pid_alive",
    "read_lock_file",
    "recover_dir",
    "remove_lock_file",
]


def _temp_path(path: Path) -> Path:
    fd, name = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}"
    )
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it replaces ``path`` atomically.

    The temporary name ends with the destination's suffix, so writers that pick the format
    from the extension (``.gif``, ``.mp4``, ``.png``) work. Parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_path(path)
    try:
        yield tmp
        # keep the usual permissions of a new file (mkstemp creates it 0600)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (temp file in the same directory, fsync, replace)."""
    path = Path(path)
    with atomic_output(path) as tmp:
        with open(tmp, "w", encoding=encoding, newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return path


def json_ready(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays as Python values, paths as strings, NaN/inf as None."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy scalar or array
        return json_ready(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def atomic_write_json(path: str | Path, obj: Any, indent: int = 2) -> Path:
    """Write ``obj`` as JSON (numpy values converted, NaN/inf written as null) atomically."""
    text = json.dumps(json_ready(obj), indent=indent, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


# ---- directories written as one unit -------------------------------------------------------------
COMPLETE = ".complete"  # marks a fully written (and fsynced) new directory


def _siblings(path: Path) -> tuple[Path, Path]:
    return path.parent / f".{path.name}.new", path.parent / f".{path.name}.old"


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _swap_in(new: Path, path: Path, old: Path) -> None:
    """``path`` -> ``old``, ``new`` -> ``path``, remove ``old``. A kill between the two renames
    leaves no ``path``, a complete ``new`` and ``old``: :func:`recover_dir` finishes the swap."""
    if path.exists():
        if old.exists():
            shutil.rmtree(old)
        os.rename(path, old)
    os.rename(new, path)
    _fsync(path.parent)
    if old.exists():
        shutil.rmtree(old)


def recover_dir(path: str | Path) -> None:
    """Finish or undo an interrupted :func:`atomic_dir` of ``path`` (call it while no other
    process writes ``path``). Afterwards ``path`` is the newest complete version, if any."""
    path = Path(path)
    new, old = _siblings(path)
    if new.exists():
        if (new / COMPLETE).exists():
            _swap_in(new, path, old)
        else:
            shutil.rmtree(new)  # cut off while being written: the previous version stands
    if old.exists():
        if path.exists():
            shutil.rmtree(old)
        else:
            os.rename(old, path)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield an empty temporary directory next to ``path``; when the block succeeds it replaces
    ``path`` as a whole, so a reader (or a process killed at any point) sees either the old
    directory or the new one, never a mix. On an error the old directory is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover_dir(path)
    new, old = _siblings(path)
    new.mkdir()
    try:
        yield new
        for f in new.rglob("*"):
            if f.is_file():
                _fsync(f)
        (new / COMPLETE).touch()
        _fsync(new)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
    _swap_in(new, path, old)


# ---- lock files --------------------------------------------------------------------------------
def create_lock_file(path: str | Path, **fields: Any) -> dict[str, Any] | None:
    """Create ``path`` atomically holding ``{pid, host, started, token, **fields}`` and return
    that record, or return None when the file already exists (someone else holds it)."""
    record = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.time(),
        "token": uuid.uuid4().hex,
        **fields,
    }
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return None
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(json.dumps(json_ready(record)) + "\n")
        f.flush()
        os.fsync(f.fileno())
    return record


def read_lock_file(path: str | Path, wait_s: float = 1.0) -> dict[str, Any] | None:
    """The record in a lock file; None when it is gone. A file still being written (empty or
    partial JSON) is read again for up to ``wait_s``; after that it reads as ``{}``."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            if not stat.S_ISREG(os.stat(path).st_mode):
                return {}  # a FIFO or a device is no lock record: never opened (it could hang)
            with open(path, "rb") as f:
                text = f.read(65536).decode("utf-8", errors="replace")
        except FileNotFoundError:
            return None
        except OSError:
            return {}
        try:
            record = json.loads(text)
            if isinstance(record, dict):
                return record if _lock_fields_ok(record) else {}
        except (json.JSONDecodeError, RecursionError):
            pass
        if time.monotonic() > deadline:
            return {}
        time.sleep(0.05)


def _lock_fields_ok(record: dict[str, Any]) -> bool:
    """A lock record's fields are of the types rq writes (a hand-edited one is unreadable)."""
    pid, started = record.get("pid"), record.get("started", 0.0)
    return (
        type(pid) is int
        and 0 < pid < 2**31
        and isinstance(record.get("host", ""), str)
        and isinstance(started, int | float)
        and not isinstance(started, bool)
    )


def remove_lock_file(path: str | Path, token: str | None = None) -> bool:
    """Remove a lock file atomically: it is renamed aside first, and put back (if nothing took
    its place) when its token is not ``token``. True when the file with ``token`` was removed."""
    path = Path(path)
    aside = path.parent / f"{path.name}.{uuid.uuid4().hex}.removed"
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return False
    record = read_lock_file(aside, wait_s=0.0)
    if token is not None and (record or {}).get("token") != token:
        try:
            os.link(aside, path)  # not ours after all: restore it unless a new lock exists
        except FileExistsError:
            pass
        os.unlink(aside)
        return False
    os.unlink(aside)
    return True


def pid_alive(pid: int, started: float | None = None) -> bool:
    """Whether process ``pid`` on this host runs, and (where /proc tells) is the one that started
    at ``started``, not a later process that reused its pid. A zombie counts as ended."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: alive
    except (OverflowError, ValueError):
        return False
    stat = Path(f"/proc/{int(pid)}/stat")
    try:
        fields = stat.read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return True
    if fields[0] == "Z":
        return False
    if started is not None:
        try:
            boot = next(
                float(line.split()[1])
                for line in Path("/proc/stat").read_text().splitlines()
                if line.startswith("btime ")
            )
            begun = boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
        except (OSError, StopIteration, ValueError, IndexError):
            return True
        if begun > float(started) + 2.0:  # the pid was reused after the lock was written
            return False
    return True
