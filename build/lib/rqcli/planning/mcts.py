"""Residual maximum-entropy MCTS (docs/method.md, "Residual max-entropy MCTS (zero-shot planning)"; appendix Algorithm 1, Table 5).

A MENTS-style tree search that plans with the add-on reward r_R and the prior's log pi only
(the basic reward stays unknown). One search builds a tree of depth <= H from the current
state in ``iterations`` iterations of Algorithm 1:

1. selection: from the root, while the node is non-terminal and fully expanded, sample an
   action from the tree policy (:func:`rqcli.planning.tree.tree_policy_probs`) and descend;
2. expansion: when the node is non-terminal and above depth H, step the simulator with one
   of its untried actions, drawn uniformly, giving a new child;
3. simulation: the child's leaf value R is the discounted add-on return of a rollout from it
   to depth H with uniformly random actions (0 at a terminal state or at depth H);
4. back-propagation, from the new edge up to the root (:meth:`ResidualMENTS.backup`)::

       Q_R(s_t, a_t) = r_R(s_t, a_t) + gamma * V_R(s_{t+1})
       V_R(s) = alpha_hat * logsumexp((Q_R(s, .) + omega' log pi(.|s)) / alpha_hat)

   where V_R(s') = 0 when s' is terminal (or truncated: the episode ends there) and
   V_R(s') = R while s' has no expanded child. Actions not expanded yet have Q_R = 0 (so with
   r_R = 0 and omega' = alpha_hat, Q_R = 0 is the fixed point and the search returns the
   prior's ranking).

The action taken is ``argmax_a Q_R(root, a) + omega' log pi(a|root)``.

The model is the simulator itself; how it is brought to the selected node (restoring the
node's snapshot, or deep-copying the root and replaying the path) is the settings'
``strategy`` (:mod:`rqcli.planning.strategies`). The planning env must be wrapped in
:class:`rqcli.channels.RewardChannels` with an add-on: r_R of a step is ``info["rq"]["addon"]``.

Cost notes (benchmarks/plan_speed.py measures them). Rollout steps (and replay steps) never
use their observation: ``rollout_observations=False`` steps them with
:func:`rqcli.planning.unobserved.step_unobserved` (checked once per search). Expansion steps
always build the observation: the new node's log pi needs it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.errors import RQError
from rqcli.planning.base import Planner, SearchStats
from rqcli.planning.settings import PlanSettings
from rqcli.planning.simulators import copy_obs
from rqcli.planning.strategies import make_strategy
from rqcli.planning.tree import Node, soft_value, tree_policy_probs
from rqcli.planning.unobserved import step_unobserved, unobserved_steps_problem

__all__ = ["ResidualMENTS"]


class ResidualMENTS(Planner):
    """Residual maximum-entropy MCTS over a RewardChannels-wrapped simulator.

    :param prior: has ``log_prob_all(obs_batch) -> (B, n_actions)`` (a
        :class:`rqcli.priors.PriorPolicy` or any object with that method) and is not
        ``discrete = False``
    :param n_actions: the size of the discrete action space
    :param settings: the hyperparameters (``iterations``, ``horizon``, ``omega_prime``,
        ``alpha_hat``, ``epsilon``, ``gamma``, ``tree_policy_uses_prior``, ``strategy``,
        ``rollout_observations``); ``workers`` is :class:`RootParallelPlanner`'s
    :param make_sim: builds the planner's simulator (called once; closed by :meth:`close`),
        which :meth:`plan` searches in; without it only :meth:`search` can be used
    :param rng: draws tree-policy actions, expansions and rollouts (:meth:`reset` reseeds it)
    """

    def __init__(
        self,
        prior: Any,
        n_actions: int,
        settings: PlanSettings | None = None,
        make_sim: Callable[[], gym.Env] | None = None,
        rng: np.random.Generator | int | None = None,
    ):
        if not hasattr(prior, "log_prob_all") or not getattr(prior, "discrete", True):
            raise RQError(
                "the planner needs a prior over discrete actions (log_prob_all); for continuous "
                "actions use `rq customize` (residual SAC) instead"
            )
        if int(n_actions) < 1:
            raise RQError(f"n_actions must be >= 1; got {n_actions}")
        s = settings if settings is not None else PlanSettings()
        self.settings = s
        self.prior = prior
        self.n_actions = int(n_actions)
        # plain attributes: read in the search's inner loop
        self.iterations, self.horizon = s.iterations, s.horizon
        self.omega_prime, self.alpha_hat = float(s.omega_prime), float(s.alpha_hat)
        self.epsilon, self.gamma = float(s.epsilon), s.discount(prior)
        self.tree_policy_uses_prior = bool(s.tree_policy_uses_prior)
        ro = s.rollout_observations
        self.rollout_observations = ro if isinstance(ro, str) else bool(ro)
        self._observe_rollouts = self.rollout_observations is not False
        self.strategy = make_strategy(s.strategy)
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.stats = SearchStats()  # of the last search
        self.sim = make_sim() if make_sim is not None else None

    # ---- prior ---------------------------------------------------------------------------
    def log_pi(self, obs: Any) -> np.ndarray:
        """The prior's log pi(.|obs), checked: shape (n_actions,), no NaN / +inf, not all -inf."""
        out = self.prior.log_prob_all(np.asarray(obs)[None])
        arr = out.detach().cpu().numpy() if hasattr(out, "detach") else np.asarray(out)
        arr = np.asarray(arr, dtype=np.float64)
        if arr.shape != (1, self.n_actions):
            raise RQError(
                f"the prior's log_prob_all gave shape {arr.shape}, expected (1, {self.n_actions}); "
                "is it a prior for this task?"
            )
        arr = arr[0]
        if np.any(np.isnan(arr) | np.isposinf(arr)) or np.all(np.isneginf(arr)):
            raise RQError("the prior's log-probabilities are not valid (NaN, +inf or all -inf)")
        return arr

    def node_log_pi(self, node: Node) -> np.ndarray:
        """log pi(.|s) of a node, computed once."""
        if node.log_pi is None:
            node.log_pi = self.log_pi(node.obs)
        return node.log_pi

    # ---- the pieces of Algorithm 1 -------------------------------------------------------
    def tree_policy(self, node: Node) -> np.ndarray:
        """Selection probabilities at ``node`` (:func:`rqcli.planning.tree.tree_policy_probs`)."""
        log_pi = self.node_log_pi(node) if self.tree_policy_uses_prior else None
        return tree_policy_probs(
            node.q, log_pi, node.visits, self.omega_prime, self.alpha_hat, self.epsilon
        )

    def value(self, node: Node) -> float:
        """V_R of a child in the backup: 0 if terminal, R while unexpanded, else the soft value."""
        if node.terminal:
            return 0.0
        if not node.expanded:
            return node.leaf_value
        return soft_value(node.q, self.node_log_pi(node), self.omega_prime, self.alpha_hat)

    def root_scores(self, root: Node, q: np.ndarray | None = None) -> np.ndarray:
        """Q_R(root, .) + omega' log pi(.|root) (``q`` replaces Q_R); the planner acts with its argmax."""
        return (root.q if q is None else q) + self.omega_prime * self.node_log_pi(root)

    def backup(self, path: list[tuple[Node, int]]) -> None:
        """Back-propagation along ``path``, leaf first, N(s, a) += 1 on every edge::

        Q_R(s_t, a_t) = r_R(s_t, a_t) + gamma * V_R(s_{t+1})
        V_R(s_{t+1})  = alpha_hat * logsumexp((Q_R(s_{t+1}, .) + omega' log pi(.|s_{t+1})) / alpha_hat)

        (V_R = 0 at a terminal node, the rollout's R at a node without children: :meth:`value`).
        """
        for node, a in reversed(path):
            node.q[a] = node.rewards[a] + self.gamma * self.value(node.children[a])
            node.n[a] += 1

    # ---- simulator -----------------------------------------------------------------------
    def _step(self, env: gym.Env, action: int, observe: bool = True) -> tuple[Any, float, bool]:
        t0 = time.perf_counter()
        if observe or self._observe_rollouts:
            obs, _, terminated, truncated, info = env.step(action)
        else:
            obs, _, terminated, truncated, info = step_unobserved(env, action)
        self.stats.env_step_time += time.perf_counter() - t0
        self.stats.env_steps += 1
        rq = info.get("rq")
        if rq is None:
            raise RQError(
                "the planning env must be wrapped in RewardChannels with an add-on reward"
            )
        return obs, float(rq["addon"]), bool(terminated or truncated)

    def _rollout(self, env: gym.Env, steps: int) -> float:
        """Discounted r_R of ``steps`` uniformly random actions (stops at a terminal state)."""
        total, discount = 0.0, 1.0
        for _ in range(steps):
            _, r, done = self._step(env, int(self.rng.integers(self.n_actions)), observe=False)
            total += discount * r
            discount *= self.gamma
            if done:
                break
        return total

    def _sample(self, p: np.ndarray) -> int:
        # what rng.choice(n, p=p) does (same draw, same result) without its argument checks
        cdf = np.cumsum(p)
        cdf /= cdf[-1]
        return int(cdf.searchsorted(self.rng.random(), side="right"))

    def _iterate(self, root: Node) -> None:
        node, path = root, []
        # selection: descend through fully expanded nodes with the tree policy
        while not node.terminal and node.depth < self.horizon and not node.untried:
            a = self._sample(self.tree_policy(node))
            path.append((node, a))
            node = node.children[a]
        # expansion + simulation
        if not node.terminal and node.depth < self.horizon:
            a = node.untried.pop(int(self.rng.integers(len(node.untried))))
            env = self.strategy.reach(node, path, self._step)
            obs, r, done = self._step(env, a)
            child = Node(copy_obs(obs), node.depth + 1, done, self.n_actions)
            node.children[a], node.rewards[a] = child, r
            if not done and child.depth < self.horizon:
                child.state = self.strategy.keep(env)
                child.leaf_value = self._rollout(env, self.horizon - child.depth)
            path.append((node, a))
        # back-propagation (a terminal / depth-H node just passes its value up again)
        self.backup(path)

    # ---- public --------------------------------------------------------------------------
    def search(
        self, env: gym.Env, obs: Any, state: Any = None, iterations: int | None = None
    ) -> Node:
        """Build the tree from ``env``'s current state (observation ``obs``); return the root.

        ``state`` (a snapshot of the real env) is put into ``env`` first when given.
        ``iterations`` overrides the settings' count (a root-parallel worker's share). The
        snapshot strategy steps ``env`` and leaves it in some searched state; the replay
        strategy never steps ``env`` (it deep-copies it every iteration).
        """
        self.stats = SearchStats(searches=1)
        t0 = time.perf_counter()
        if self.rollout_observations is not True:
            problem = unobserved_steps_problem(env)
            if problem is not None and self.rollout_observations is False:
                raise RQError(
                    f"rollout_observations=False cannot skip this env's observations: {problem}"
                )
            self._observe_rollouts = problem is not None  # "auto": skip them where it is safe
        root = Node(copy_obs(obs), 0, False, self.n_actions)
        root.state = self.strategy.begin(env, state)
        try:
            self.node_log_pi(root)
            for _ in range(self.iterations if iterations is None else int(iterations)):
                self._iterate(root)
                self.stats.iterations += 1
        finally:
            self.strategy.end()
        self.stats.total_time = time.perf_counter() - t0
        return root

    def reset(self, seed: Any) -> None:
        self.rng = np.random.default_rng(seed)

    def plan(self, obs: Any, state: Any) -> int:
        """Search from ``state`` in the planner's simulator; argmax_a Q_R(root, a) + omega' log pi(a|root)."""
        if self.sim is None:
            raise RQError("this planner has no simulator of its own (make_sim); use search()")
        t0 = time.perf_counter()
        root = self.search(self.sim, obs, state)
        action = int(np.argmax(self.root_scores(root)))
        self.stats.total_time = time.perf_counter() - t0
        return action

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
