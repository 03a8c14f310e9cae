"""The settings of a zero-shot planning run, as one typed, documented, validated object.

Every check of a planner hyperparameter lives in :meth:`PlanSettings.__post_init__`; the
planners, the episode runner and ``rq plan`` take a :class:`PlanSettings` and do not check
its fields again.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from rqcli.errors import RQError

STRATEGIES = ("snapshot", "replay")
DEFAULT_GAMMA = 0.99


@dataclass(frozen=True)
class PlanSettings:
    """Residual max-entropy MCTS (docs/method.md, "Residual max-entropy MCTS (zero-shot planning)").

    :param iterations: search iterations per decision (paper: 150)
    :param horizon: planning depth H in decisions (paper: 6)
    :param omega_prime: weight of the prior's log pi in the tree values (paper: 1)
    :param alpha_hat: temperature of the customized policy's soft values
    :param epsilon: exploration coefficient of the tree policy (paper: 0.1 RL prior, 1 IL prior)
    :param gamma: discount; None uses the prior's training discount (else 0.99), see
        :meth:`discount`
    :param tree_policy_uses_prior: mix log pi into the tree policy (the authors' code leaves it out)
    :param strategy: how the simulator is brought to a tree node
        (:mod:`rqcli.planning.strategies`): ``snapshot`` restores the node's snapshot;
        ``replay`` deep-copies the root and replays the action path (the naive reference,
        same tree, slower)
    :param max_steps: cut each episode after this many decisions (None: the task's limit)
    :param rollout_observations: build observations at rollout steps (True, False or "auto";
        see :mod:`rqcli.planning.unobserved`; the tree is the same either way)
    :param workers: processes per decision (root parallelization, :mod:`rqcli.planning.parallel`;
        1 = one process); at most ``iterations``
    """

    iterations: int = 150
    horizon: int = 6
    omega_prime: float = 1.0
    alpha_hat: float = 1.0
    epsilon: float = 1.0
    gamma: float | None = None
    tree_policy_uses_prior: bool = True
    strategy: str = "snapshot"
    max_steps: int | None = None
    rollout_observations: bool | str = True
    workers: int = 1

    def __post_init__(self) -> None:
        for name in ("iterations", "horizon", "workers"):
            _positive_int(getattr(self, name), f"--{name}")
        if self.max_steps is not None:
            _positive_int(self.max_steps, "--max-steps")
        for name in ("omega_prime", "alpha_hat", "epsilon"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise RQError(f"--{name.replace('_', '-')} must be a finite number > 0; got {v!r}")
        if self.gamma is not None and not (0 < self.gamma <= 1):
            raise RQError(f"--gamma must be in (0, 1]; got {self.gamma!r}")
        if self.strategy not in STRATEGIES:
            raise RQError(
                f"unknown planner strategy {self.strategy!r}; choose {', '.join(STRATEGIES)}"
            )
        if self.strategy == "replay" and self.workers > 1:
            raise RQError("the replay planner runs in one process; use workers=1 with it")
        if self.workers > self.iterations:
            raise RQError(
                f"--workers ({self.workers}) must not exceed iterations ({self.iterations}); "
                "use at most one worker per iteration"
            )
        if self.rollout_observations not in (True, False, "auto"):
            raise RQError(
                f"rollout_observations must be true, false or 'auto'; got {self.rollout_observations!r}"
            )

    def discount(self, prior: Any) -> float:
        """gamma, or (None) the prior's training discount ``prior.model.gamma``, else 0.99."""
        from rqcli.planning.base import prior_discount

        return prior_discount(prior, self.gamma, DEFAULT_GAMMA)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _positive_int(value: Any, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise RQError(f"{name} must be an integer of at least 1; got {value!r}")
