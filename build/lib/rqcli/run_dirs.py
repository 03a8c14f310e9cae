"""Who owns a run directory: one run at a time, and a new run never writes over another's record.

- :func:`run_lock` holds ``<run_dir>/.rq.lock``, a file created atomically (``O_EXCL``) that
  names its process: pid, host, start time and command. A second live run is refused with an
  RQError naming the first; a stale lock (its process has ended, checked on the same host) is
  taken over with a warning. Re-entrant within a process (a ``customize`` inside a comparison
  unit shares the unit's lock). Locks are released at exit; a killed process leaves a stale one.
- :func:`claim_run_dir` makes a new run's directory for a block: ``--out`` checked by
  :func:`check_out_dir` (not a file, not under a file, writable, not holding a run) or a fresh
  ``runs/<task>/<algo>_<seed>[_n]`` (:func:`new_run_dir`, race-free), locked for the block;
  if the block fails before training starts (:func:`mark_started`) its leftovers are removed.
- :func:`claim_implicitly` is what ``runs.write_run_files`` does for callers that write a run
  without a claim: the same checks and lock, held until ``runs.write_metrics`` or the exit.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shlex
import shutil
import socket
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rqcli.errors import RQError
from rqcli.io_utils import create_lock_file, pid_alive, read_lock_file, remove_lock_file

LOCK_NAME = ".rq.lock"
CHECKPOINTS = "checkpoints"
# entries that make a directory a run's record (a new run may not write over them)
RUN_RECORDS = (
    "config.yaml",
    "model.zip",
    CHECKPOINTS,
    f".{CHECKPOINTS}.new",
    f".{CHECKPOINTS}.old",
)

__all__ = [
    "CHECKPOINTS",
    "LOCK_NAME",
    "RUN_RECORDS",
    "check_new_output",
    "check_out_dir",
    "mark_output",
    "claim_implicitly",
    "claim_run_dir",
    "command_text",
    "holds_run",
    "lock_holder",
    "mark_started",
    "new_run_dir",
    "release_run_lock",
    "run_lock",
]


# ---- the lock -----------------------------------------------------------------------------------
@dataclass
class _Held:
    """A run lock this process holds: ``holders`` contexts plus an implicit claim."""

    token: str
    holders: int = 0
    implicit: bool = False
    claim: _Claim | None = None


_HELD: dict[Path, _Held] = {}
_HELD_LOCK = threading.Lock()


def _key(run_dir: str | Path) -> Path:
    return Path(os.path.abspath(run_dir))


def command_text(command: list[str] | None) -> str:
    cmd = command if command is not None else sys.argv
    return " ".join(shlex.quote(str(c)) for c in cmd)


def lock_holder(run_dir: str | Path) -> dict[str, Any] | None:
    """The record of the process holding ``run_dir``'s lock (pid, host, started, command)."""
    return read_lock_file(Path(run_dir) / LOCK_NAME)


def _holder_text(record: dict[str, Any]) -> str:
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(record.get("started") or 0))
    command = str(record.get("command") or "?")
    command = command if len(command) <= 200 else command[:197] + "..."
    return f"pid {record.get('pid', '?')} on {record.get('host', '?')}, started {when}: {command}"


def _acquire(run_dir: Path, command: list[str] | None, implicit: bool = False) -> _Held:
    """Take (or share) the lock as one more holder, or as the implicit claim."""
    key = _key(run_dir)
    with _HELD_LOCK:
        held = _HELD.get(key) or _take(run_dir, key, command)
        if implicit:
            held.implicit = True
        else:
            held.holders += 1
        return held


def _take(run_dir: Path, key: Path, command: list[str] | None) -> _Held:
    """Create the lock file, taking over a stale one (called with _HELD_LOCK held)."""
    lock = key / LOCK_NAME
    for _ in range(5):
        try:
            record = create_lock_file(lock, command=command_text(command))
        except OSError as exc:
            raise RQError(
                f"cannot lock {run_dir}: {exc.strerror or exc}; choose a writable --out"
            ) from None
        if record is not None:
            held = _HELD[key] = _Held(token=record["token"])
            return held
        other = read_lock_file(lock)
        if other is None:
            continue  # released meanwhile: try again
        here = other.get("host") == socket.gethostname()
        if here and "pid" in other and not pid_alive(other["pid"], other.get("started")):
            if remove_lock_file(lock, other.get("token")):
                warnings.warn(
                    f"taking over the stale lock of {run_dir} ({_holder_text(other)}; "
                    "that process has ended)",
                    stacklevel=3,
                )
            continue
        if not other:
            raise RQError(f"{lock} is unreadable; if no run uses {run_dir}, delete that file")
        hint = "" if here else f"; if that run has ended, delete {lock}"
        raise RQError(
            f"{run_dir} is in use by another run ({_holder_text(other)}){hint}; "
            "wait for it to finish or use another --out"
        )
    raise RQError(f"cannot lock {run_dir}: other processes keep taking its lock; try again")


def _release(key: Path, *, implicit: bool = False) -> None:
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is None:
            return
        if implicit:
            held.implicit = False
        else:
            held.holders -= 1
        if held.holders > 0 or held.implicit:
            return
        del _HELD[key]
    remove_lock_file(key / LOCK_NAME, held.token)


@contextlib.contextmanager
def run_lock(
    run_dir: str | Path, command: list[str] | None = None, ends_claim: bool = False
) -> Iterator[Path]:
    """Hold ``run_dir/.rq.lock`` for the block (the directory must exist). Re-entrant: a block
    inside another one of the same process, or after :func:`claim_implicitly`, shares the
    lock; ``ends_claim`` also ends that implicit claim when the block ends (a run's last step)."""
    run_dir = Path(run_dir)
    _acquire(run_dir, command)
    try:
        yield run_dir
    finally:
        if ends_claim:
            release_run_lock(run_dir)
        _release(_key(run_dir))


def release_run_lock(run_dir: str | Path) -> None:
    """End the claim :func:`claim_implicitly` took on ``run_dir`` (no-op when there is none)."""
    _release(_key(run_dir), implicit=True)


@atexit.register
def _release_all() -> None:
    for key, held in list(_HELD.items()):
        remove_lock_file(key / LOCK_NAME, held.token)
    _HELD.clear()


if hasattr(os, "register_at_fork"):  # a forked child (a vec-env worker) holds no lock
    os.register_at_fork(after_in_child=_HELD.clear)


# ---- claiming a directory for a new run ------------------------------------------------------------
@dataclass
class _Claim:
    started: bool = False


def holds_run(path: str | Path) -> bool:
    """Whether ``path`` holds another run's record (config.yaml, model.zip or checkpoints)."""
    return any((Path(path) / name).exists() for name in RUN_RECORDS)


def _already_a_run(path: Path) -> RQError:
    return RQError(f"{path} already holds a run; use --resume {path} or another --out")


def check_place(out: str | Path) -> Path:
    """``out`` may be created as a directory: not a file, not under a file, writable."""
    path = Path(out)
    if path.is_symlink() and not path.exists():
        raise RQError(
            f"--out {out} is a symlink to nowhere (or a symlink loop); choose another path"
        )
    if path.exists() and not path.is_dir():
        raise RQError(f"--out {out} is a file, not a directory; choose a directory path")
    ancestor = path if path.exists() else next(p for p in path.parents if p.exists())
    if not ancestor.is_dir():
        raise RQError(f"--out {out}: {ancestor} is a file, not a directory; choose another path")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise RQError(f"--out {out}: {ancestor} is not writable; choose another path")
    return path


OUTPUT_MARK = ".rq-output"  # names the command whose output directory this is


def check_new_output(out: str | Path, what: str, kind: str | None = None) -> Path:
    """``out`` as the directory a command is about to write, or RQError: a file, under a file,
    unwritable, or a directory holding anything not written by this kind of command.

    The one rule for every command that writes a directory (eval, plan, demos, compare,
    sweep, demo): ``out`` is new or empty; only a command that continues its own earlier output
    (``kind``: compare and sweep reuse finished units) may find its own mark there. Nothing
    already in ``out`` is ever removed.
    """
    path = check_place(out)
    if path.is_dir():
        try:
            entries = set(os.listdir(path))
        except OSError as exc:
            raise RQError(f"--out {out}: cannot list it ({exc.strerror or exc})") from None
        if entries and not (kind and _output_kind(path) == kind):
            shown = ", ".join(sorted(entries)[:3]) + (", ..." if len(entries) > 3 else "")
            raise RQError(
                f"--out {out} already holds files ({shown}) that {what} did not write; "
                "choose a new or empty directory (nothing was changed)"
            )
    return path


def _output_kind(path: Path) -> str | None:
    mark = path / OUTPUT_MARK
    try:
        if mark.is_file() and mark.stat().st_size < 256:
            return mark.read_text(encoding="utf-8").strip() or None
    except (OSError, UnicodeDecodeError):
        return None
    return None


def mark_output(out: str | Path, kind: str) -> None:
    """Create ``out`` (and its parents) and record that ``kind`` writes it."""
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
        if _output_kind(path) != kind:
            (path / OUTPUT_MARK).write_text(kind + "\n", encoding="utf-8")
    except OSError as exc:
        raise RQError(f"cannot create --out {out}: {exc.strerror or exc}") from None


def check_out_dir(out: str | Path) -> Path:
    """``--out`` as a place for a new run directory, or RQError: a file, a path under a file,
    an unwritable place, or a directory that already holds a run (of another claim)."""
    path = check_place(out)
    if path.is_dir() and holds_run(path) and _key(path) not in _HELD:
        raise _already_a_run(path)
    return path


def _make_dir(path: Path) -> tuple[bool, list[Path]]:
    """Create ``path`` (and its parents): (whether it is new, the parents made for it)."""
    missing = [p for p in path.parents if not p.exists()][::-1]
    try:
        path.mkdir(parents=True)
    except FileExistsError:
        return False, missing
    except OSError as exc:
        raise RQError(f"cannot create {path}: {exc.strerror or exc}; choose another path") from None
    return True, missing


def new_run_dir(root: str | Path, task: str, algo: str, seed: int) -> Path:
    """Create and return ``root/task/algo_seed`` or the first free ``..._n`` (n = 2, 3, ...)."""
    return _new_run_dir(root, task, algo, seed)[0]


def _new_run_dir(root: str | Path, task: str, algo: str, seed: int) -> tuple[Path, list[Path]]:
    base = Path(root) / task
    check_place(base)
    name = f"{algo}_{seed}"
    path, n = base / name, 1
    while True:
        if not path.exists():
            created, parents = _make_dir(path)
            if created:  # mkdir decided: two runs never get the same name
                return path, parents
        n += 1
        path = base / f"{name}_{n}"


@contextlib.contextmanager
def claim_run_dir(
    out: str | Path | None,
    runs_root: str | Path = "runs",
    task: str = "",
    algo: str = "",
    seed: int = 0,
    command: list[str] | None = None,
) -> Iterator[Path]:
    """A new run's directory, locked for the block: ``out`` (checked by :func:`check_out_dir`)
    or a fresh ``runs_root/task/algo_seed[_n]``. If the block raises before training started
    (:func:`mark_started`, which ``training._learn`` calls), what it created is removed: the
    whole directory when it was new, else only the entries that were not there before."""
    if out is not None:
        path = check_place(out)
        created, parents = _make_dir(path)
    else:
        (path, parents), created = _new_run_dir(runs_root, task, algo, seed), True
    before = set() if created else set(os.listdir(path))
    try:
        held = _acquire(path, command)
    except RQError:
        if created:
            _remove(path, set(), True, parents)
        raise
    with _HELD_LOCK:
        fresh_claim = held.claim is None
        claim = held.claim = held.claim or _Claim()
    try:
        if fresh_claim and holds_run(path) and not created:
            raise _already_a_run(path)
        yield path
    except BaseException:
        if fresh_claim and not claim.started:
            _remove(path, before, created, parents)
        raise
    finally:
        if fresh_claim:
            held.claim = None
        _release(_key(path))


def _remove(path: Path, keep: set[str], created: bool, parents: list[Path]) -> None:
    if created:
        shutil.rmtree(path, ignore_errors=True)
        for parent in reversed(parents):
            with contextlib.suppress(OSError):
                parent.rmdir()  # only when empty
        return
    for name in set(os.listdir(path)) - keep - {LOCK_NAME}:
        entry = path / name
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                entry.unlink()


def mark_started(run_dir: str | Path) -> None:
    """Training has started in ``run_dir``: from now on a failure keeps the directory."""
    held = _HELD.get(_key(run_dir))
    if held is not None and held.claim is not None:
        held.claim.started = True


def claim_implicitly(run_dir: Path, command: list[str] | None = None) -> None:
    """Check and lock ``run_dir`` for a run written without :func:`claim_run_dir` (no-op when
    this process holds it already); released by :func:`release_run_lock` or at exit."""
    if _key(run_dir) in _HELD:
        return
    check_place(run_dir)
    _make_dir(run_dir)
    _acquire(run_dir, command, implicit=True)
    if holds_run(run_dir):
        release_run_lock(run_dir)
        raise _already_a_run(run_dir)
