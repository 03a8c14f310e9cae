"""Execution backends for independent units of work (``rq compare``'s (method, seed) cells).

One small interface (:mod:`~rqcli.backends.base`): a :class:`Job` is a module-level function
and a picklable spec of plain data; a :class:`Backend` runs jobs and yields their records as
they finish; :class:`Event` s report each job's state. ``docs/scaling.md`` describes where
results go and what a cluster costs. This package knows nothing about comparisons: callers
(``rqcli.comparison``) build the jobs.

The modules, lowest first:

- :mod:`~rqcli.backends.base`: Job, UnitContext, Event, Backend;
- :mod:`~rqcli.backends.files`: run directories as bytes, atomic install, input files;
- :mod:`~rqcli.backends.status`: ``status.json``, the per-unit state of a grid;
- :mod:`~rqcli.backends.local`: ``local``, in-process or a spawned process pool;
- :mod:`~rqcli.backends.ray_backend`: ``ray``, Ray tasks with retries (optional extra).
"""

from __future__ import annotations

from rqcli.backends.base import Backend, Event, Job, UnitContext
from rqcli.backends.local import LocalBackend
from rqcli.backends.status import GridStatus
from rqcli.errors import RQError

BACKENDS = ("local", "ray")

__all__ = [
    "BACKENDS",
    "Backend",
    "Event",
    "GridStatus",
    "Job",
    "LocalBackend",
    "UnitContext",
    "get_backend",
]


def get_backend(
    backend: str | Backend = "local", workers: int | None = None, address: str | None = None
) -> Backend:
    """A Backend from a name (``local``: ``workers`` processes, default 1 = in this process;
    ``ray``: a local Ray with ``workers`` CPUs, or the cluster at ``address``) or as given."""
    if isinstance(backend, Backend):
        if workers is not None or address is not None:
            raise RQError("pass workers/address to the Backend object, not beside it")
        return backend
    if backend == "local":
        if address is not None:
            raise RQError("--address is for --backend ray")
        return LocalBackend(1 if workers is None else workers)
    if backend == "ray":
        from rqcli.backends.ray_backend import RayBackend

        return RayBackend(address=address, workers=workers)
    raise RQError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
