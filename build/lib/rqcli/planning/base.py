"""The planner interface every planner implements, and the search counters they report.

A planner chooses the action of one real decision from a snapshot of the real env
(:func:`rqcli.planning.simulators.snapshot`), searching in a simulator of its own::

    planner.reset(seed)                  # a new episode: seed the planner's random streams
    action = planner.plan(obs, state)    # state = snapshot(real env), obs its observation
    planner.stats                        # SearchStats of that decision
    planner.close()                      # its simulators (and processes)

:class:`rqcli.planning.mcts.ResidualMENTS` (one process, either simulator strategy) and
:class:`rqcli.planning.parallel.RootParallelPlanner` (the search split over processes)
implement it; :func:`rqcli.planning.episodes.make_planner` picks one from the settings.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from rqcli.errors import RQError

__all__ = ["Planner", "SearchStats"]


@dataclass
class SearchStats:
    """Counters of one or more searches (times in seconds)."""

    searches: int = 0
    iterations: int = 0
    env_steps: int = 0
    env_step_time: float = 0.0  # summed over the processes of a root-parallel search
    total_time: float = 0.0  # wall time
    cores: int = 1  # processes searching at once

    def add(self, other: SearchStats) -> None:
        self.cores = max(self.cores, other.cores)
        self.searches += other.searches
        self.iterations += other.iterations
        self.env_steps += other.env_steps
        self.env_step_time += other.env_step_time
        self.total_time += other.total_time

    def summary(self) -> dict[str, float]:
        """decisions, planning_seconds, decisions_per_second, env_steps_per_decision and
        outside_env_share = 1 - env_step_time / (total_time * cores)."""
        t = max(self.total_time, 1e-12)
        d = max(self.searches, 1)
        return {
            "decisions": self.searches,
            "planning_seconds": self.total_time,
            "decisions_per_second": self.searches / t,
            "env_steps_per_decision": self.env_steps / d,
            "outside_env_share": max(0.0, 1.0 - self.env_step_time / (t * self.cores)),
        }


class Planner(ABC):
    """Chooses real actions by searching from snapshots of the real env (see the module doc)."""

    stats: SearchStats

    @abstractmethod
    def reset(self, seed: Any) -> None:
        """Start an episode: reseed the random streams (``seed`` as for ``np.random.default_rng``)."""

    @abstractmethod
    def plan(self, obs: Any, state: Any) -> int:
        """The action for the real env in snapshot ``state`` (observation ``obs``)."""

    def close(self) -> None:  # noqa: B027 (planners without resources need nothing)
        """Close the planner's simulators and stop its processes."""

    def __enter__(self) -> Planner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def prior_discount(prior: Any, gamma: float | None, default: float = 0.99) -> float:
    """The planner's discount: ``gamma`` if given, else the prior's training discount (read
    from its zip: checked, since a file may say anything), else ``default``."""
    if gamma is not None:
        return float(gamma)
    value = getattr(getattr(prior, "model", None), "gamma", default)
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and 0.0 < value <= 1.0):  # NaN fails every comparison
        raise RQError(
            f"the prior's zip records gamma = {value!r}, not a discount in (0, 1]; pass --gamma G"
        )
    return float(value)
