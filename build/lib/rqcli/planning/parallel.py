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
live until :meth:`close`. Decision ``k`` of an episode started with ``reset(seed)`` has the
decision seed ``[*seed, k]``; worker ``w`` draws from ``default_rng([*seed, k, w])`` (``w = 0``
is the main process). Results are deterministic for a given seed and worker count.

It pays where a search costs much more than the per-decision exchange (pickling the root
snapshot, a pipe round trip: ~1 ms): highway-env (2.7-3.0x the naive planner's wall time with
2 workers, benchmarks/results/plan_speed.md), not CartPole, whose searches take milliseconds.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.planning.base import Planner, SearchStats
from rqcli.planning.mcts import ResidualMENTS
from rqcli.planning.settings import PlanSettings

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


def _worker(conn, prior: Any, n_actions: int, settings: PlanSettings, make_sim) -> None:
    import torch

    torch.set_num_threads(1)
    planner = ResidualMENTS(prior, n_actions, settings, make_sim=make_sim)
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            state, obs, iterations, seed = msg
            planner.reset(seed)
            root = planner.search(planner.sim, obs, state, iterations=iterations)
            conn.send((root.q.copy(), root.n.copy(), planner.stats))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        planner.close()
        conn.close()


class RootParallelPlanner(Planner):
    """``settings.workers`` residual MENTS searches per decision, one per process, roots merged.

    :param prior: the prior, as for :class:`ResidualMENTS` (inherited by the forked workers)
    :param n_actions: the size of the discrete action space
    :param settings: as for :class:`ResidualMENTS`; ``iterations`` is the total over the
        workers, ``workers`` the number of processes (the main process runs the first share)
    :param make_sim: builds a planning env (RewardChannels-wrapped with the add-on), called
        once in every process

    :meth:`plan` sets ``last_q`` and ``last_n``, the merged root statistics.
    """

    def __init__(
        self,
        prior: Any,
        n_actions: int,
        settings: PlanSettings,
        make_sim: Callable[[], gym.Env],
    ):
        self.workers = int(settings.workers)
        self.total_iterations = int(settings.iterations)
        self.local = ResidualMENTS(prior, n_actions, settings, make_sim=make_sim)
        self.stats = SearchStats()
        self._seed: list[Any] = [np.random.SeedSequence().entropy]  # until reset()
        self._decision = 0
        self._conns, self._procs = [], []
        ctx = mp.get_context("fork")
        for _ in range(self.workers - 1):
            parent, child = ctx.Pipe()
            proc = ctx.Process(
                target=_worker,
                args=(child, prior, n_actions, settings, make_sim),
                daemon=True,
            )
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)

    @property
    def omega_prime(self) -> float:
        return self.local.omega_prime

    def reset(self, seed: Any) -> None:
        self._seed, self._decision = list(np.atleast_1d(seed)), 0

    def plan(self, obs: Any, state: Any) -> int:
        """Merged root Q_R of the workers' searches; argmax_a Q_R(root, a) + omega' log pi(a|root)."""
        t0 = time.perf_counter()
        seed = self._seed + [self._decision]
        self._decision += 1
        shares = split_iterations(self.total_iterations, self.workers)
        for w, conn in enumerate(self._conns, start=1):
            conn.send((state, obs, shares[w], seed + [w]))
        self.local.reset(seed + [0])
        root = self.local.search(self.local.sim, obs, state, iterations=shares[0])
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
        # one decision; wall time; env_step_time sums over the processes (``cores``)
        stats.searches, stats.total_time, stats.cores = 1, time.perf_counter() - t0, self.workers
        self.stats = stats
        return int(np.argmax(self.local.root_scores(root, q)))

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
        self.local.close()
