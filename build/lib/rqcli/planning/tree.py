"""The search tree of residual max-entropy MCTS: nodes, soft values, the tree policy.

The formulas of docs/method.md ("Algorithms", item 3), as pure functions of a node's
statistics; :mod:`rqcli.planning.mcts` runs the search that fills the tree.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["Node", "soft_value", "tree_policy_probs"]


def _logsumexp(x: np.ndarray) -> float:
    m = float(np.max(x))
    if not math.isfinite(m):
        return m
    return m + math.log(float(np.sum(np.exp(x - m))))


def soft_value(q_r: np.ndarray, log_pi: np.ndarray, omega_prime: float, alpha_hat: float) -> float:
    """The soft value of a node::

    V_R(s) = alpha_hat * logsumexp((Q_R(s, .) + omega' log pi(.|s)) / alpha_hat)
    """
    return alpha_hat * _logsumexp((q_r + omega_prime * log_pi) / alpha_hat)


def tree_policy_probs(
    q_r: np.ndarray,
    log_pi: np.ndarray | None,
    visits: int,
    omega_prime: float,
    alpha_hat: float,
    epsilon: float,
) -> np.ndarray:
    """The selection probabilities at a node with N(s) = ``visits`` (E2W-style)::

    lambda       = min(1, epsilon * |A| / log(N(s) + 1))           (1 while N(s) = 0)
    pi_hat_Q(a)  ∝ exp((Q_R(s, a) + omega' log pi(a|s)) / alpha_hat)
    tree policy  = (1 - lambda) * pi_hat_Q + lambda * uniform

    ``log_pi=None`` leaves the prior out of pi_hat_Q (softmax of Q_R / alpha_hat).
    """
    n = len(q_r)
    lam = 1.0 if visits <= 0 else min(1.0, epsilon * n / math.log(visits + 1.0))
    z = q_r / alpha_hat if log_pi is None else (q_r + omega_prime * log_pi) / alpha_hat
    z = z - np.max(z)
    p = np.exp(z)
    p /= p.sum()
    return (1.0 - lam) * p + lam / n


class Node:
    """A search-tree node: one simulator state reached from the root.

    Per action a: ``children[a]`` (None until expanded), ``rewards[a]`` = r_R(s, a),
    ``q[a]`` = Q_R(s, a) (0 until expanded) and ``n[a]`` = N(s, a). ``state`` is the
    simulator snapshot the snapshot strategy restores (kept only while the node can still be
    expanded); ``leaf_value`` is R, the return of the rollout from the node, its value while
    it has no child; ``log_pi`` is the prior's log pi(.|s), computed when first needed.
    """

    __slots__ = (
        "obs",
        "depth",
        "terminal",
        "state",
        "children",
        "rewards",
        "q",
        "n",
        "untried",
        "log_pi",
        "leaf_value",
    )

    def __init__(self, obs: Any, depth: int, terminal: bool, n_actions: int):
        self.obs = obs
        self.depth = depth
        self.terminal = terminal
        self.state: Any = None
        self.children: list[Node | None] = [None] * n_actions
        self.rewards = np.zeros(n_actions)
        self.q = np.zeros(n_actions)
        self.n = np.zeros(n_actions, dtype=np.int64)
        self.untried = list(range(n_actions))
        self.log_pi: np.ndarray | None = None
        self.leaf_value = 0.0

    @property
    def visits(self) -> int:
        """N(s) = sum_a N(s, a)."""
        return int(self.n.sum())

    @property
    def expanded(self) -> bool:
        return len(self.untried) < len(self.children)
