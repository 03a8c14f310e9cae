"""Root parallelization of the residual MENTS planner over several CPU cores.

``workers`` searches run from the same root state at once, each in its own process with its
own simulator and its own random stream, each with ``iterations / workers`` iterations (the
remainder to the first ones, so the total equals a single search's). Their root statistics are
merged and the action is taken from the merged root::

    N(root, a)   = sum_w N_w(root, a)
    Q_R(root, a) = sum_w N_w(root, a) Q_w(root, a) / N(root, a)      (0 where N(root, a) = 0)
    action       = argmax_a Q_R(root, a) + omega' log pi(a | root)

(root parallelization, Chaslot et al. 2008). The trees are shallower than one tree of all the
iterations, so it is not the same search; it costs one decision's wall time divided by about
``workers``. Worker processes are forked once per :class:`RootParallelPlanner` (they inherit
the prior and the add-on, nothing is pickled but the root's snapshot and observation) and
live until :meth:`close`. Results are deterministic for a given seed and worker count.

It pays where a search costs much more than the per-decision exchange (pickling the root
snapshot, a pipe round trip: ~1 ms): highway-env (2.7-3.0x the naive planner's wall time with
2 workers, benchmarks/results/plan_speed.md), not CartPole, whose searches take milliseconds.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from typing import Any

import numpy as np

from rqcli.errors import RQError
from rqcli.planning.mcts import ResidualMENTS, SearchStats

__all__ = ["RootParallelPlanner", "merge_roots", "split_iterations"]


def split_iterations(iterations: int, workers: int) -> list[int]:
    """``iterations`` split over ``workers`` searches, the remainder to the first ones."""
    base, extra = divmod(int(iterations), int(workers))
    return [base + (1 if w < extra else 0) for w in range(int(workers))]


def merge_roots(qs: list[np.ndarray], ns: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Visit-weighted mean of the workers' root Q_R, and the summed visit counts."""
    n = np.sum(ns, axis=0)
    weighted = np.sum([q * c for q, c in zip(qs, ns, strict=True)], axis=0)
    q = np.divide(weighted, n, out=np.zeros_like(weighted, dtype=float), where=n > 0)
    return q, n


def _worker(conn, make_sim, planner_kwargs: dict) -> None:
    import torch

    torch.set_num_threads(1)
    sim = make_sim()
    planner = ResidualMENTS(**planner_kwargs)
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            state, obs, iterations, seed = msg
            planner.iterations = iterations
            planner.rng = np.random.default_rng(seed)
            root = planner.search(sim, obs, state=state)
            conn.send((root.q.copy(), root.n.copy(), planner.stats))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        sim.close()
        conn.close()


class RootParallelPlanner:
    """``workers`` residual MENTS searches per decision, one per process, roots merged.

    ``make_sim()`` builds a planning env (RewardChannels-wrapped with the add-on), called once
    in every process; ``planner_kwargs`` are :class:`ResidualMENTS`'s (``prior``,
    ``n_actions``, ``iterations`` = the total, ``horizon``, ...). The main process runs the
    first share itself. :meth:`plan` takes the real env's snapshot ``state`` and observation
    and a ``seed`` for this decision; worker ``w`` draws from ``default_rng([seed, w])``.
    """

    def __init__(self, make_sim, planner_kwargs: dict, workers: int):
        if int(workers) != workers or workers < 1:
            raise RQError(f"workers must be an integer >= 1; got {workers}")
        if workers > planner_kwargs.get("iterations", 150):
            raise RQError(
                f"workers ({workers}) must not exceed iterations ({planner_kwargs['iterations']}); "
                "use at most one worker per iteration"
            )
        self.workers = int(workers)
        self.total_iterations = int(planner_kwargs.get("iterations", 150))
        self.local = ResidualMENTS(**planner_kwargs)
        self.sim = make_sim()
        self.stats = SearchStats()
        self._conns, self._procs = [], []
        ctx = mp.get_context("fork")
        for _ in range(self.workers - 1):
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker, args=(child, make_sim, dict(planner_kwargs)), daemon=True
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    @property
    def omega_prime(self) -> float:
        return self.local.omega_prime

    def plan(self, obs: Any, state: Any, seed: Any) -> int:
        t0 = time.perf_counter()
        shares = split_iterations(self.total_iterations, self.workers)
        seed = list(np.atleast_1d(seed))
        for w, conn in enumerate(self._conns, start=1):
            conn.send((state, obs, shares[w], seed + [w]))
        self.local.iterations = shares[0]
        self.local.rng = np.random.default_rng(seed + [0])
        root = self.local.search(self.sim, obs, state=state)
        qs, ns = [root.q], [root.n]
        stats = SearchStats()
        stats.add(self.local.stats)
        for conn in self._conns:
            q, n, wstats = conn.recv()
            qs.append(q)
            ns.append(n)
            stats.add(wstats)  # iterations, env steps and env-step time summed over processes
        q, n = merge_roots(qs, ns)
        self.last_q, self.last_n = q, n
        scores = q + self.local.omega_prime * self.local._node_log_pi(root)
        # one decision; wall time; env_step_time sums over the processes (``cores``)
        stats.searches, stats.total_time, stats.cores = 1, time.perf_counter() - t0, self.workers
        self.stats = stats
        return int(np.argmax(scores))

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(None)
                conn.close()
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
        self.sim.close()

    def __enter__(self) -> RootParallelPlanner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
