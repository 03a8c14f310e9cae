"""The ``ray`` backend: each job a Ray task (``num_cpus=1``), retried when its worker dies.

Ray is an optional extra (``pip install rqcli[ray]``), imported only here and only when this
backend is made. ``address=None`` starts a local Ray (``ray.init(num_cpus=workers or all
cores, include_dashboard=False)``), stopped again at :meth:`RayBackend.close`; ``HOST:PORT``
connects to a running cluster after probing the port (an unreachable address is an
:class:`RQError` within ``connect_timeout`` seconds, not a hang); ``auto`` finds the
cluster this machine belongs to; a Ray this process already joined is used as it is. Every
node needs rqcli installed with the same versions, and with Ray's token authentication the
driver needs the cluster's token (``RAY_AUTH_TOKEN`` or ``~/.ray/auth_token``).

Results come back as bytes by default (``shared_storage=False``): the task runs in a scratch
directory on its node (``<tmp>/rq-units/<job token>``, kept until the job succeeds, so a
retry on the same node continues from a checkpoint), returns its record and the files of its
run directory, and the driver installs them atomically (:mod:`rqcli.backends.files`). With
``shared_storage=True`` every node must see the run directory under the same path, and tasks
write in place. The prior and add-on files are sent once (``ray.put``) to nodes lacking them.

Retries: ``max_retries`` (default 3) re-runs after a worker or node death only; an exception
raised by the job itself is not retried (the same inputs raise again). A small actor
(``num_cpus=0``) records each attempt's start, node and pid and the job's notes; the driver
polls it to report queued / running on node N / retrying.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
from collections.abc import Iterator, Sequence
from pathlib import Path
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
)
from rqcli.backends.files import (
    collect_files,
    install_files,
    materialize_inputs,
    read_inputs,
    relocate,
    relocate_record,
    scratch_root,
    unpack_files,
)
from rqcli.errors import RQError

POLL_S = 0.25  # how often the driver asks the board for starts and notes


def import_ray():
    """The ``ray`` module, or RQError telling how to install it."""
    try:
        import ray
    except ImportError:
        raise RQError(
            "--backend ray needs Ray, which is not installed: pip install rqcli[ray]"
        ) from None
    return ray


def parse_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port), else RQError."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise RQError(f"--address must be HOST:PORT or 'auto', got '{address}'")
    return host.strip("[]"), int(port)


def probe(address: str, timeout: float) -> None:
    """RQError unless a TCP connection to ``address`` opens within ``timeout`` seconds."""
    host, port = parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise RQError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


class _Board:
    """The actor: per job key, the attempts started (node, pid) and the last note."""

    def __init__(self):
        self.jobs: dict[str, dict[str, Any]] = {}

    def _job(self, key: str) -> dict[str, Any]:
        return self.jobs.setdefault(key, {"attempt": 0, "note": None, "seq": 0})

    def started(self, key: str, attempt: int | None, node: str, pid: int) -> None:
        # the attempt number from Ray when known: a start whose message was lost still counts
        job = self._job(key)
        job.update(attempt=max(job["attempt"] + 1, attempt or 0), node=node, pid=pid)

    def note(self, key: str, text: str) -> None:
        job = self._job(key)
        job.update(note=text, seq=job["seq"] + 1)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        return self.jobs


def _attempt_number() -> int | None:
    """This task's attempt, 1 for the first run (None where Ray does not say)."""
    try:
        from ray._private.worker import global_worker

        return int(global_worker.core_worker.get_current_task_attempt_number()) + 1
    except Exception:  # noqa: BLE001 - a private API: fall back to counting starts
        return None


def _ray_entry(fn, spec, run_dir, abs_dir, key, token, wanted, blobs, resume, shared, board):
    """Runs in a Ray worker: report the start, run ``fn`` (in place or in scratch)."""
    import ray

    from rqcli.backends.local import configure_worker

    node = f"{ray.util.get_node_ip_address()} ({ray.get_runtime_context().get_node_id()[:8]})"
    board.started.remote(key, _attempt_number(), node, os.getpid())
    configure_worker()
    files = materialize_inputs(wanted, blobs)
    scratch = scratch_root() / token
    workdir = Path(abs_dir) if shared else scratch / Path(run_dir).name
    if not shared and resume is not None:
        shutil.rmtree(scratch, ignore_errors=True)
        unpack_files(workdir, resume)
    ctx = UnitContext(Path(run_dir), workdir, files, lambda t: board.note.remote(key, t))
    try:
        record = fn(spec, ctx)
    except Exception:
        shutil.rmtree(scratch, ignore_errors=True)  # the job's own error: nothing to continue
        raise
    if shared:
        return {"record": record, "files": None}
    # worker paths -> the driver's names: the scratch dir, the inputs' copies or absolute paths
    mapping = {str(workdir): str(run_dir), **{v: k for k, v in files.items()}}
    out = {
        "record": relocate_record(record, mapping),
        "files": relocate(collect_files(workdir), mapping),
    }
    shutil.rmtree(scratch, ignore_errors=True)
    return out


class RayBackend(Backend):
    """Jobs as Ray tasks on a local Ray or a cluster (module docstring)."""

    name = "ray"
    parallel = True

    def __init__(
        self,
        address: str | None = None,
        workers: int | None = None,
        max_retries: int = 3,
        shared_storage: bool = False,
        connect_timeout: float = 5.0,
    ):
        if workers is not None and (
            isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
        ):
            raise RQError(f"--workers must be a positive integer, got {workers!r}")
        if address is not None and address != "auto":
            parse_address(address)
        self.ray = import_ray()
        self.address, self.workers = address, workers
        self.max_retries, self.shared_storage = max(int(max_retries), 2), shared_storage
        self.connect_timeout = connect_timeout
        self._owned = self._connected = False

    def start(self) -> None:
        ray = self.ray
        if self._connected:
            return
        if self.address not in (None, "auto"):
            probe(self.address, self.connect_timeout)  # fail fast, never hang in ray.init
        if ray.is_initialized():  # the caller connected already: use that, leave it open
            self._connected = True
            return
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        quiet = dict(logging_level=logging.ERROR, log_to_driver=False)
        try:
            if self.address is None:
                ray.init(num_cpus=self.workers or os.cpu_count(), include_dashboard=False, **quiet)
            else:
                ray.init(address=self.address, **quiet)
            self._owned = True  # this backend connected: it disconnects (and stops a local Ray)
        except RQError:
            raise
        except Exception as exc:  # ConnectionError, auth errors, ...: one line
            where = self.address or "a local Ray"
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise RQError(f"cannot start or join {where}: {first}") from None
        self._connected = True

    def describe(self) -> dict[str, Any]:
        out = {**super().describe(), "address": self.address, "workers": self.workers}
        if self._connected:
            nodes = [n for n in self.ray.nodes() if n.get("Alive")]
            out["nodes"] = [
                {"ip": n.get("NodeManagerAddress"), "cpus": n.get("Resources", {}).get("CPU")}
                for n in nodes
            ]
        return out

    def close(self) -> None:
        if self._owned and self.ray.is_initialized():
            self.ray.shutdown()
        self._owned = self._connected = False

    def run(self, jobs: Sequence[Job], on_event: EventFn) -> Iterator[tuple[Job, dict]]:
        ray = self.ray
        self.start()
        board = ray.remote(num_cpus=0)(_Board).remote()
        task = ray.remote(_ray_entry).options(
            num_cpus=1, max_retries=self.max_retries, retry_exceptions=False
        )
        named = sorted({i for job in jobs for i in job.inputs})
        blobs = ray.put(read_inputs(named))
        absolute = {name: str(Path(name).resolve()) for name, _ in named}
        limit = self.workers or len(jobs)
        todo, running = list(jobs), {}
        seen: dict[str, tuple[int, int]] = {}  # key -> (attempt, note seq) reported
        error: BaseException | None = None
        try:
            while (todo and error is None) or running:
                while todo and error is None and len(running) < limit:
                    job = todo.pop(0)
                    resume = None
                    if job.resume_files and not self.shared_storage:
                        resume = collect_files(job.run_dir)
                    wanted = [(n, absolute[n], sha) for n, sha in job.inputs]
                    ref = task.remote(
                        job.fn, job.spec, str(job.run_dir), str(job.run_dir.resolve()), job.key,
                        job.token, wanted, blobs, resume, self.shared_storage, board,
                    )  # fmt: skip
                    running[ref] = job
                ready, _ = ray.wait(list(running), num_returns=1, timeout=POLL_S)
                self._poll(board, seen, on_event)
                for ref in ready:
                    job = running.pop(ref)
                    try:
                        out = ray.get(ref)
                    except Exception as exc:
                        exc = self._job_error(job, exc)
                        on_event(Event(job.key, FAILED, error=str(exc).splitlines()[0]))
                        error = error or exc
                        continue
                    if out["files"] is not None:
                        install_files(job.run_dir, out["files"])
                    on_event(Event(job.key, DONE))
                    yield job, out["record"]
        except BaseException:  # KeyboardInterrupt, or the consumer stopped early
            for ref in running:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - best effort on the way out
                    pass
            raise
        finally:
            try:
                ray.kill(board)
            except Exception:  # noqa: BLE001
                pass
        if error is not None:
            raise error

    def _poll(self, board, seen: dict[str, tuple[int, int]], on_event: EventFn) -> None:
        """Turn the board's new starts and notes into events (a second start: a retry)."""
        for key, job in self.ray.get(board.snapshot.remote()).items():
            attempt, seq = seen.get(key, (0, 0))
            if job["attempt"] > attempt:
                for n in range(max(attempt, 1), job["attempt"]):  # the attempts that died
                    on_event(Event(key, RETRYING, attempt=n, error="worker died"))
                on_event(
                    Event(
                        key,
                        RUNNING,
                        node=job.get("node"),
                        pid=job.get("pid"),
                        attempt=job["attempt"],
                    )
                )
            if job["seq"] > seq and job["note"]:
                on_event(Event(key, NOTE, note=job["note"]))
            seen[key] = (job["attempt"], job["seq"])

    def _job_error(self, job: Job, exc: BaseException) -> BaseException:
        """The job's own exception (unwrapped), or RQError for a worker that kept dying."""
        ray = self.ray
        if isinstance(exc, ray.exceptions.RayTaskError):
            cause = getattr(exc, "cause", None)
            return cause if isinstance(cause, BaseException) else exc
        if isinstance(exc, ray.exceptions.RayError):
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            return RQError(
                f"{job.label}: failed after {self.max_retries} retries ({type(exc).__name__}: {first})"
            )
        return exc
