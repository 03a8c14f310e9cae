"""Residual MPPI: zero-shot customization for continuous actions (docs/method.md, "Residual
MPPI"), with the simulator as the model.

At every decision, from a snapshot of the real env:

    U^k = clip(u_nominal + eps^k),  eps^k ~ N(0, noise_std^2)   (k = 1..K; eps^1 = 0)
    S_k = sum_t gamma^t alive_t ( r_R(s_t, u_t) + omega' log pi(u_t | s_t) )
    w_k = exp((S_k - max S) / lambda) / sum_j exp((S_j - max S) / lambda)
    u_nominal <- sum_k w_k U^k           (repeated ``iterations`` times)

then execute u_nominal[0]. The nominal sequence is the prior's mean actions along its own
H-step rollout from the current state (the prior is a feedback policy: a shifted open-loop
plan drifts away from what it would do); the previous decision's plan, shifted by one step, is
one of the K samples (the warm start). All K x H steps
come from one batched rollout (:mod:`rqcli.planning.batch_sims`), the add-on and log pi are
evaluated on them in one call each.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch as th

from rqcli.errors import RQError
from rqcli.planning.base import Planner, SearchStats, prior_discount
from rqcli.planning.simulators import restore

__all__ = ["MPPISettings", "ResidualMPPI", "mppi_update"]


@dataclass
class MPPISettings:
    """Settings of :class:`ResidualMPPI`.

    :param samples: K, action sequences sampled per iteration (one of them is the nominal)
    :param horizon: H, steps of every sequence
    :param lam: lambda, the temperature of the exponential weights (in units of the score)
    :param noise_std: std of the Gaussian perturbations, in normalized [-1, 1] action units
    :param omega_prime: weight of the prior's log pi in the score (resolved to a number by
        :func:`rqcli.planning.zero_shot.plan`: a number, ``auto`` or ``prior``)
    :param iterations: refinement passes per decision
    :param gamma: discount of the score; None: the prior's gamma
    :param max_steps: cut episodes after this many decisions (None: the env's limit)
    :param threads: threads of ``mujoco.rollout``
    :param simulator: ``auto`` (batched where the task has one) or ``loop`` (one env copy
        stepped in Python per sample: the reference the batched rollouts are timed against)
    """

    samples: int = 64
    horizon: int = 16
    lam: float = 1.0
    noise_std: float = 0.3
    omega_prime: Any = "auto"
    iterations: int = 1
    gamma: float | None = None
    max_steps: int | None = None
    threads: int = 2
    simulator: str = "auto"

    def __post_init__(self) -> None:
        for name in ("samples", "horizon", "iterations", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100_000:
                raise RQError(f"--{name} must be an integer in [1, 100000]; got {v!r}")
        if self.max_steps is not None and (
            not isinstance(self.max_steps, int) or self.max_steps < 1
        ):
            raise RQError(f"--max-steps must be a positive integer; got {self.max_steps!r}")
        for name in ("lam", "noise_std"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or not 0 < v <= 1e6:
                flag = "--lambda" if name == "lam" else "--noise-std"
                raise RQError(f"{flag} must be a number in (0, 1e6]; got {v!r}")
        if self.gamma is not None and not (
            isinstance(self.gamma, int | float) and 0 < self.gamma <= 1
        ):
            raise RQError(f"--gamma must be in (0, 1]; got {self.gamma!r}")
        if self.simulator not in ("auto", "loop"):
            raise RQError(f"simulator must be 'auto' or 'loop'; got {self.simulator!r}")

    def discount(self, prior: Any) -> float:
        return prior_discount(prior, self.gamma)

    def as_dict(self) -> dict[str, Any]:
        return {"planner": "mppi", **asdict(self)}


def mppi_update(sequences: np.ndarray, scores: np.ndarray, lam: float) -> tuple[np.ndarray, float]:
    """(sum_k w_k U^k, effective sample size 1 / sum w_k^2), w_k ∝ exp((S_k - max S) / lambda)."""
    z = (scores - np.max(scores)) / lam
    w = np.exp(z)
    w /= w.sum()
    return np.tensordot(w, sequences, axes=1), float(1.0 / np.sum(w**2))


class ResidualMPPI(Planner):
    """The planner of the module doc; ``prior`` has ``log_prob`` and ``predict``
    (:class:`rqcli.priors.PriorPolicy`), ``sim`` is a batch simulator."""

    def __init__(self, prior: Any, settings: MPPISettings, sim):
        self.prior, self.s, self.sim = prior, settings, sim
        self.omega_prime = float(settings.omega_prime)
        self.gamma = settings.discount(prior)
        self.low, self.high = sim.low, sim.high
        self.stats = SearchStats()
        self.rng = np.random.default_rng(0)
        self.nominal: np.ndarray | None = None
        self.last_ess = float("nan")

    def reset(self, seed: Any) -> None:
        self.rng = np.random.default_rng(seed)
        self.nominal = None

    def _to_unit(self, a: np.ndarray) -> np.ndarray:
        return 2.0 * (a - self.low) / (self.high - self.low) - 1.0

    def _from_unit(self, u: np.ndarray) -> np.ndarray:
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def _prior_mean(self, obs) -> np.ndarray:
        action, _ = self.prior.predict(np.asarray(obs, dtype=np.float32)[None], deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(-1)

    def _prior_nominal(self, obs, state) -> np.ndarray:
        """The prior's mean actions along its own H-step rollout from ``state``."""
        env = self.sim.env
        restore(env, state)
        seq, o = [], obs
        for _ in range(self.s.horizon):
            a = self._prior_mean(o)
            seq.append(a)
            o, _, terminated, truncated, _ = env.step(a)
            if terminated:
                break
        while len(seq) < self.s.horizon:
            seq.append(seq[-1])
        return np.stack(seq)

    def plan(self, obs, state) -> np.ndarray:
        t_start = time.perf_counter()
        stats = SearchStats(searches=1)
        # the samples are centred on the prior's own rollout from this state (a feedback
        # policy: a shifted open-loop plan drifts away from it); the previous decision's plan,
        # shifted by one step, is one of the samples (the warm start)
        previous = self.nominal
        self.nominal = self._prior_nominal(obs, state)
        stats.env_steps += self.s.horizon
        k, h = self.s.samples, self.s.horizon
        discounts = self.gamma ** np.arange(h)
        for it in range(self.s.iterations):
            eps = self.rng.normal(0.0, self.s.noise_std, (k, h, self.nominal.shape[-1]))
            eps[0] = 0.0  # the nominal sequence itself is one of the samples
            if it == 0 and previous is not None and k > 1:
                eps[1] = self._to_unit(previous) - self._to_unit(self.nominal)
            units = np.clip(self._to_unit(self.nominal)[None] + eps, -1.0, 1.0)
            actions = self._from_unit(units)
            roll = self.sim.rollout(state, obs, actions)
            log_pi = self.prior.log_prob(
                th.as_tensor(roll.obs.reshape(k * h, -1), dtype=th.float32),
                th.as_tensor(units.reshape(k * h, -1), dtype=th.float32),
            )
            log_pi = log_pi.cpu().numpy().reshape(k, h).astype(np.float64)
            # S_k = sum_t gamma^t alive_t (r_R + omega' log pi)
            per_step = roll.addon + self.omega_prime * log_pi
            scores = np.sum(discounts * np.where(roll.alive, per_step, 0.0), axis=1)
            self.nominal, self.last_ess = mppi_update(actions, scores, self.s.lam)
            stats.iterations += 1
            stats.env_steps += roll.env_steps
            stats.env_step_time += roll.physics_time
        action = np.clip(self.nominal[0], self.low, self.high)
        self.nominal = np.concatenate([self.nominal[1:], self.nominal[-1:]])  # warm start
        stats.total_time = time.perf_counter() - t_start
        self.stats = stats
        return action.astype(np.float32)

    def close(self) -> None:
        self.sim.close()
