"""The execution interface: a job, the context it runs in, the events a backend reports.

A :class:`Job` is one independent unit of work: a module-level function ``fn`` and a
picklable ``spec`` (plain data: names, paths as strings, settings dicts), plus the run
directory its results belong in on the driver. A backend calls ``fn(spec, ctx)`` in some
process on some node; ``fn`` writes its files under ``ctx.workdir`` and returns its result
record (a JSON-able dict). With shared storage ``ctx.workdir`` is the run directory itself;
without (``docs/scaling.md``) it is a scratch directory on the worker, whose files come back
to the driver with the record and are installed into the run directory there.

Contract of :meth:`Backend.run`: it yields ``(job, record)`` as jobs finish, in any order.
When a job raises, no new job starts, the jobs already running finish (their results are
yielded), then the first error is raised. A worker that dies is not an error of the job: the
job runs again (``max_retries`` times). On ``KeyboardInterrupt`` the workers are stopped and
the interrupt propagates; what finished before is kept by the caller.
"""

from __future__ import annotations

import hashlib
import os
import socket
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# the states a job goes through (status.json, the rich view); "note" events carry a message
QUEUED, RUNNING, RETRYING, DONE, FAILED = "queued", "running", "retrying", "done", "failed"
NOTE = "note"


@dataclass(frozen=True)
class Job:
    """One unit: ``fn(spec, ctx) -> record``, with ``run_dir`` as the driver names it.

    ``inputs``: ``(path, sha256)`` of the files ``fn`` reads (shipped to nodes without them;
    ``fn`` finds them with ``ctx.path(path)``). ``resume_files``: a backend without shared
    storage ships the run directory's current files to the worker (a run to continue).
    """

    key: str  # unique in one run() call; names the unit in status.json
    label: str
    fn: Callable[[Any, UnitContext], dict]
    spec: Any
    run_dir: Path
    inputs: tuple[tuple[str, str], ...] = ()
    resume_files: bool = False

    @property
    def token(self) -> str:
        """Stable id of this job's work (same run dir and spec: same token), e.g. for scratch dirs."""
        text = f"{self.run_dir}|{self.key}|{self.spec!r}"
        return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass
class UnitContext:
    """What ``fn`` gets besides its spec: where to write, its inputs, a way to report."""

    run_dir: Path  # the run directory as the driver names it (for records and messages)
    workdir: Path  # where to write the run directory's files in this process
    files: Mapping[str, str] = field(default_factory=dict)  # input path -> local copy
    notify: Callable[[str], Any] | None = None

    def path(self, original: str | os.PathLike) -> Path:
        """The local path of an input file named ``original`` on the driver."""
        return Path(self.files.get(str(original), original))

    def note(self, text: str) -> None:
        """Say what the unit does now (shown in the progress view and status.json)."""
        if self.notify is not None:
            self.notify(text)


@dataclass(frozen=True)
class Event:
    """A change of one job's state (or a ``note``), as a backend reports it."""

    key: str
    state: str
    node: str | None = None
    pid: int | None = None
    attempt: int = 1
    note: str | None = None
    error: str | None = None
    time: float = field(default_factory=time.time)


EventFn = Callable[[Event], Any]


def host_name() -> str:
    return socket.gethostname()


class Backend(ABC):
    """Runs independent jobs somewhere and yields their records (module docstring: contract)."""

    name: str = "?"
    shared_storage: bool = True  # False: results come back as bytes (docs/scaling.md)
    parallel: bool = False  # more than one job at a time

    def start(self) -> None:  # noqa: B027 - optional hook: connect, start workers
        """Get ready to run (connect to a cluster, ...); called once, before :meth:`run`."""

    @abstractmethod
    def run(self, jobs: Sequence[Job], on_event: EventFn) -> Iterator[tuple[Job, dict]]:
        """Run ``jobs``; yield ``(job, record)`` as each finishes."""

    def describe(self) -> dict[str, Any]:
        """What status.json records about the backend."""
        return {"name": self.name, "shared_storage": self.shared_storage}

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release what :meth:`start` took (disconnect, stop a local cluster)."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
