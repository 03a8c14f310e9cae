"""The ``local`` backend: jobs in this process (``workers=1``) or in a process pool.

``workers=1`` runs the jobs one after another in the calling process, as ``rq compare`` always
did. ``workers=K > 1`` keeps at most K jobs in a pool of spawned processes (torch + fork is
unsafe), one torch thread each (``RQ_TORCH_THREADS=1``, :func:`rqcli.runtime.configure_torch`).
The pool shares this machine's storage: each job writes its run directory in place. A worker
that dies (killed, out of memory) breaks the pool: a new pool is made and the jobs that were
running are run again, each at most ``max_retries`` times. Workers ignore SIGINT; the driver
stops them on Ctrl-C.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue as queue_mod
import signal
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from rqcli.backends.base import (
    DONE,
    FAILED,
    NOTE,
    RETRYING,
    RUNNING,
    Backend,
    Event,
    EventFn,
    Job,
    UnitContext,
    host_name,
)
from rqcli.errors import RQError

_EVENTS: Any = None  # the pool worker's queue to the driver (set by _init_worker)


def configure_worker() -> None:
    """One torch thread in this worker process, whatever the environment says."""
    os.environ["RQ_TORCH_THREADS"] = "1"
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from rqcli.runtime import configure_torch

    torch.set_num_threads(1)
    configure_torch()


def _init_worker(events) -> None:
    global _EVENTS
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C
    _EVENTS = events
    configure_worker()


def _pool_entry(fn, spec, run_dir: str, key: str, attempt: int) -> dict:
    """Runs in a pool worker: report the start, run ``fn`` in place."""
    from pathlib import Path

    _EVENTS.put(Event(key, RUNNING, node=host_name(), pid=os.getpid(), attempt=attempt))
    ctx = UnitContext(
        Path(run_dir), Path(run_dir), {}, lambda t: _EVENTS.put(Event(key, NOTE, note=t))
    )
    return fn(spec, ctx)


def _kill(executor: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what waits, kill the worker processes."""
    procs = list((getattr(executor, "_processes", None) or {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join(5)


class LocalBackend(Backend):
    """This machine: in-process (``workers=1``) or a spawned process pool (``workers > 1``)."""

    name = "local"
    shared_storage = True

    def __init__(self, workers: int = 1, max_retries: int = 2, context: str = "spawn"):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise RQError(f"--workers must be a positive integer, got {workers!r}")
        if context not in mp.get_all_start_methods() or context == "fork":
            raise RQError(f"process start method must be spawn or forkserver, got {context!r}")
        self.workers, self.max_retries, self.context = workers, max_retries, context
        self.parallel = workers > 1

    def describe(self) -> dict[str, Any]:
        return {
            **super().describe(),
            "workers": self.workers,
            "node": host_name(),
            "start_method": self.context if self.parallel else None,
        }

    def run(self, jobs: Sequence[Job], on_event: EventFn) -> Iterator[tuple[Job, dict]]:
        if not self.parallel:
            yield from self._inline(jobs, on_event)
        else:
            yield from self._pool(jobs, on_event)

    # ---- in this process --------------------------------------------------------------------
    def _inline(self, jobs: Sequence[Job], on_event: EventFn) -> Iterator[tuple[Job, dict]]:
        for job in jobs:
            on_event(Event(job.key, RUNNING, node=host_name(), pid=os.getpid()))
            ctx = UnitContext(
                job.run_dir, job.run_dir, {}, lambda t, k=job.key: on_event(Event(k, NOTE, note=t))
            )
            try:
                record = job.fn(job.spec, ctx)
            except Exception as exc:
                on_event(Event(job.key, FAILED, error=str(exc).splitlines()[0] if str(exc) else ""))
                raise
            on_event(Event(job.key, DONE))
            yield job, record

    # ---- a process pool ---------------------------------------------------------------------
    def _pool(self, jobs: Sequence[Job], on_event: EventFn) -> Iterator[tuple[Job, dict]]:
        todo = list(jobs)
        attempts = {job.key: 0 for job in jobs}
        error: BaseException | None = None
        ctx = mp.get_context(self.context)
        while todo and error is None:
            # a new queue per pool: a worker killed while writing may hold the old one's lock
            events = ctx.Queue()
            executor = ProcessPoolExecutor(
                max_workers=min(self.workers, len(todo)),
                mp_context=ctx,
                initializer=_init_worker,
                initargs=(events,),
            )
            running: dict[Future, Job] = {}
            broken: list[Job] = []  # the jobs of a pool a dead worker broke
            dead = False
            try:
                while (todo and error is None and not dead) or running:
                    while todo and error is None and not dead and len(running) < self.workers:
                        job = todo[0]
                        try:
                            fut = executor.submit(
                                _pool_entry,
                                job.fn,
                                job.spec,
                                str(job.run_dir),
                                job.key,
                                attempts[job.key] + 1,
                            )
                        except BrokenProcessPool:  # broke since the last wait
                            dead = True
                            break
                        todo.pop(0)
                        attempts[job.key] += 1
                        running[fut] = job
                    finished, _ = wait(list(running), timeout=0.2, return_when=FIRST_COMPLETED)
                    _drain(events, on_event)
                    for fut in finished:
                        job = running.pop(fut)
                        try:
                            record = fut.result()
                        except BrokenProcessPool:
                            broken.append(job)
                            dead = True
                            continue
                        except Exception as exc:
                            on_event(Event(job.key, FAILED, error=_one_line(exc)))
                            error = error or exc
                            continue
                        on_event(Event(job.key, DONE))
                        yield job, record
                _drain(events, on_event)
            except BaseException:  # KeyboardInterrupt, or the consumer stopped early
                _kill(executor)
                raise
            executor.shutdown(wait=True)
            # a dead worker broke the pool: its jobs (and their neighbours) run again
            for job in broken:
                if attempts[job.key] > self.max_retries:
                    msg = f"{job.label}: its worker process died {attempts[job.key]} times"
                    on_event(Event(job.key, FAILED, error=msg))
                    error = error or RQError(msg)
                else:
                    on_event(Event(job.key, RETRYING, error="worker process died"))
            todo = [j for j in broken if attempts[j.key] <= self.max_retries] + todo
        if error is not None:
            raise error


def _drain(events, on_event: EventFn) -> None:
    while True:
        try:
            ev = events.get_nowait()
        except (queue_mod.Empty, OSError, EOFError):
            return
        on_event(ev)


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}"
