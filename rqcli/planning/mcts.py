"""Residual maximum-entropy MCTS (method.md, algorithm 3; appendix Algorithm 1 and Table 5).

A MENTS-style tree search that plans with the add-on reward r_R and the prior's log pi only
(the basic reward stays unknown). One search builds a tree of depth <= H from the current
state in ``iterations`` iterations of Algorithm 1:

1. selection: from the root, while the node is non-terminal and fully expanded, sample an
   action from the tree policy (E2W-style) and descend::

       lambda = min(1, epsilon * |A| / log(N(s) + 1))                N(s) = sum_a N(s, a)
       pi_hat_Q(a|s) ∝ exp((Q_R(s,a) + omega' log pi(a|s)) / alpha_hat)
       tree policy = (1 - lambda) * pi_hat_Q + lambda * uniform

   (``tree_policy_uses_prior=False`` drops ``omega' log pi`` from that softmax, as the
   authors' code does);
2. expansion: when the node is non-terminal and above depth H, step the simulator with one
   of its untried actions, drawn uniformly, giving a new child;
3. simulation: the child's leaf value R is the discounted add-on return of a rollout from it
   to depth H with uniformly random actions (0 at a terminal state or at depth H);
4. back-propagation, from the new edge up to the root::

       Q_R(s_t, a_t) = r_R(s_t, a_t) + gamma * V_R(s_{t+1})
       V_R(s) = alpha_hat * logsumexp((Q_R(s, .) + omega' log pi(.|s)) / alpha_hat)

   where V_R(s') = 0 when s' is terminal (or truncated: the episode ends there) and
   V_R(s') = R while s' has no expanded child. Actions not expanded yet have Q_R = 0 (so with
   r_R = 0 and omega' = alpha_hat, Q_R = 0 is the fixed point and the search returns the
   prior's ranking).

The action taken is ``argmax_a Q_R(root, a) + omega' log pi(a|root)``.

The model is the simulator itself (:mod:`rqcli.planning.simulators`): every node that may be
expanded later stores a snapshot, and an iteration restores the selected node's snapshot
instead of replaying its path from the root. :class:`NaivePlanner` is the baseline that
deep-copies the root env every iteration and replays the path (what highway-env's MCTS
does); it runs the same search and exists for speed comparisons.

The planning env must be wrapped in :class:`rqcli.channels.RewardChannels` with an add-on:
r_R of a step is ``info["rq"]["addon"]``.

Cost notes (benchmarks/plan_speed.py measures them). A node's snapshot is used up (restored
without copies) at its last expansion, since it is never restored again. Rollout steps
(and the naive planner's replay steps) never use their observation:
``rollout_observations=False`` steps them with
:func:`rqcli.planning.simulators.step_unobserved`, which skips building highway-env's
observation when nothing reads it (checked once per search; an RQError says why when it
is not safe) and changes nothing else, so the tree is the same. Expansion steps always build
the observation: the new node's log pi needs it.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.errors import RQError
from rqcli.planning.simulators import (
    restore,
    snapshot,
    step_unobserved,
    unobserved_steps_problem,
)

__all__ = [
    "Node",
    "SearchStats",
    "ResidualMENTS",
    "NaivePlanner",
    "plan_episodes",
    "soft_value",
    "tree_policy_probs",
]


def _logsumexp(x: np.ndarray) -> float:
    m = float(np.max(x))
    if not math.isfinite(m):
        return m
    return m + math.log(float(np.sum(np.exp(x - m))))


def soft_value(q_r: np.ndarray, log_pi: np.ndarray, omega_prime: float, alpha_hat: float) -> float:
    """V_R(s) = alpha_hat * logsumexp((Q_R(s,.) + omega' log pi(.|s)) / alpha_hat)."""
    return alpha_hat * _logsumexp((q_r + omega_prime * log_pi) / alpha_hat)


def tree_policy_probs(
    q_r: np.ndarray,
    log_pi: np.ndarray | None,
    visits: int,
    omega_prime: float,
    alpha_hat: float,
    epsilon: float,
) -> np.ndarray:
    """(1 - lambda) pi_hat_Q + lambda uniform, lambda = min(1, epsilon |A| / log(N(s) + 1)).

    ``log_pi=None`` leaves the prior out of pi_hat_Q (softmax of Q_R / alpha_hat).
    """
    n = len(q_r)
    lam = 1.0 if visits <= 0 else min(1.0, epsilon * n / math.log(visits + 1.0))
    z = q_r / alpha_hat if log_pi is None else (q_r + omega_prime * log_pi) / alpha_hat
    z = z - np.max(z)
    p = np.exp(z)
    p /= p.sum()
    return (1.0 - lam) * p + lam / n


def _copy_obs(obs: Any) -> Any:
    return obs.copy() if isinstance(obs, np.ndarray) else copy.deepcopy(obs)


class Node:
    """A search-tree node: one simulator state reached from the root."""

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
        self.state: Any = None  # simulator snapshot (only where it can still be expanded)
        self.children: list[Node | None] = [None] * n_actions
        self.rewards = np.zeros(n_actions)  # r_R(s, a) of expanded edges
        self.q = np.zeros(n_actions)  # Q_R(s, a); 0 until expanded
        self.n = np.zeros(n_actions, dtype=np.int64)  # N(s, a)
        self.untried = list(range(n_actions))
        self.log_pi: np.ndarray | None = None
        self.leaf_value = 0.0  # R of the rollout from this node (used while it has no child)

    @property
    def visits(self) -> int:
        """N(s) = sum_a N(s, a)."""
        return int(self.n.sum())

    @property
    def expanded(self) -> bool:
        return len(self.untried) < len(self.children)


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
        t = max(self.total_time, 1e-12)
        d = max(self.searches, 1)
        return {
            "decisions": self.searches,
            "planning_seconds": self.total_time,
            "decisions_per_second": self.searches / t,
            "env_steps_per_decision": self.env_steps / d,
            "outside_env_share": max(0.0, 1.0 - self.env_step_time / (t * self.cores)),
        }


class ResidualMENTS:
    """Residual maximum-entropy MCTS over a snapshot-able, RewardChannels-wrapped env.

    ``prior`` has ``log_prob_all(obs_batch) -> (B, n_actions)`` (a :class:`rqcli.priors.PriorPolicy`
    or any object with that method). ``rng`` draws tree-policy actions, expansions and rollouts.
    ``rollout_observations=False`` skips building the observation of rollout (and replay)
    steps where :func:`rqcli.planning.simulators.step_unobserved` can (highway-env with an
    add-on that reads neither obs nor next_obs; an RQError otherwise); ``"auto"`` does so
    only where that is safe and silently builds them elsewhere. The search and its result
    are the same either way.
    """

    replay = False  # NaivePlanner: deep-copy the root env and replay the path every iteration

    def __init__(
        self,
        prior: Any,
        n_actions: int,
        iterations: int = 150,
        horizon: int = 6,
        omega_prime: float = 1.0,
        alpha_hat: float = 1.0,
        epsilon: float = 1.0,
        gamma: float = 0.99,
        tree_policy_uses_prior: bool = True,
        rng: np.random.Generator | int | None = None,
        rollout_observations: bool | str = True,
    ):
        if not hasattr(prior, "log_prob_all") or not getattr(prior, "discrete", True):
            raise RQError(
                "the planner needs a prior over discrete actions (log_prob_all); for continuous "
                "actions use `rq customize` (residual SAC) instead"
            )
        if int(iterations) != iterations or iterations < 1:
            raise RQError(f"iterations must be an integer >= 1; got {iterations}")
        if int(horizon) != horizon or horizon < 1:
            raise RQError(f"horizon must be an integer >= 1; got {horizon}")
        if not alpha_hat > 0:
            raise RQError(f"alpha_hat must be > 0; got {alpha_hat}")
        if not epsilon >= 0:
            raise RQError(f"epsilon must be >= 0; got {epsilon}")
        if not 0.0 <= gamma <= 1.0:
            raise RQError(f"gamma must be in [0, 1]; got {gamma}")
        if not math.isfinite(omega_prime):
            raise RQError(f"omega_prime must be finite; got {omega_prime}")
        if int(n_actions) < 1:
            raise RQError(f"n_actions must be >= 1; got {n_actions}")
        self.prior = prior
        self.n_actions = int(n_actions)
        self.iterations, self.horizon = int(iterations), int(horizon)
        self.omega_prime, self.alpha_hat = float(omega_prime), float(alpha_hat)
        self.epsilon, self.gamma = float(epsilon), float(gamma)
        self.tree_policy_uses_prior = bool(tree_policy_uses_prior)
        if isinstance(rollout_observations, str) and rollout_observations != "auto":
            raise RQError(
                f"rollout_observations must be True, False or 'auto'; got {rollout_observations!r}"
            )
        if not isinstance(rollout_observations, str):
            rollout_observations = bool(rollout_observations)
        self.rollout_observations = rollout_observations
        self._observe_rollouts = rollout_observations is not False
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.stats = SearchStats()  # of the last search
        self._root_env: gym.Env | None = None

    # ---- prior ---------------------------------------------------------------------------
    def log_pi(self, obs: Any) -> np.ndarray:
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

    def _node_log_pi(self, node: Node) -> np.ndarray:
        if node.log_pi is None:
            node.log_pi = self.log_pi(node.obs)
        return node.log_pi

    # ---- the pieces of Algorithm 1 -------------------------------------------------------
    def tree_policy(self, node: Node) -> np.ndarray:
        """Selection probabilities at ``node`` (see the module docstring)."""
        log_pi = self._node_log_pi(node) if self.tree_policy_uses_prior else None
        return tree_policy_probs(
            node.q, log_pi, node.visits, self.omega_prime, self.alpha_hat, self.epsilon
        )

    def value(self, node: Node) -> float:
        """V_R of a child in the backup: 0 if terminal, R while unexpanded, else the soft value."""
        if node.terminal:
            return 0.0
        if not node.expanded:
            return node.leaf_value
        return soft_value(node.q, self._node_log_pi(node), self.omega_prime, self.alpha_hat)

    def root_scores(self, root: Node) -> np.ndarray:
        """Q_R(root, .) + omega' log pi(.|root); the planner acts with its argmax."""
        return root.q + self.omega_prime * self._node_log_pi(root)

    def backup(self, path: list[tuple[Node, int]]) -> None:
        for node, a in reversed(path):
            # Q_R(s_t,a_t) = r_R(s_t,a_t) + gamma * alpha_hat * logsumexp((Q_R(s_{t+1},.) + omega' log pi(.|s_{t+1})) / alpha_hat)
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

    def _reach(self, node: Node, path: list[tuple[Node, int]]) -> gym.Env:
        """An env in ``node``'s state: its snapshot restored (or, naive, the root copied and replayed)."""
        if self.replay:
            env = copy.deepcopy(self._root_env)
            for _, a in path:
                self._step(env, a, observe=False)  # the nodes on the path have their obs
            return env
        if node.depth > 0 and not node.untried:
            # the node's last expansion: its snapshot (taken by the planner) is never needed
            # again, so it is used up instead of copied
            restore(self._root_env, node.state, consume=True)
            node.state = None
        else:
            restore(self._root_env, node.state)
        return self._root_env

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
            env = self._reach(node, path)
            obs, r, done = self._step(env, a)
            child = Node(_copy_obs(obs), node.depth + 1, done, self.n_actions)
            node.children[a], node.rewards[a] = child, r
            if not done and child.depth < self.horizon:
                if not self.replay:
                    child.state = snapshot(env)
                child.leaf_value = self._rollout(env, self.horizon - child.depth)
            path.append((node, a))
        # back-propagation (a terminal / depth-H node just passes its value up again)
        self.backup(path)

    # ---- public --------------------------------------------------------------------------
    def search(self, env: gym.Env, obs: Any, state: Any = None) -> Node:
        """Build the tree from ``env``'s current state (observation ``obs``); return the root.

        The snapshot planner steps ``env`` and leaves it in some searched state; pass ``state``
        (a snapshot of the real env) to search from it instead of ``env``'s own state. The naive
        planner never steps ``env``; it deep-copies it every iteration.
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
        self._root_env = env
        root = Node(_copy_obs(obs), 0, False, self.n_actions)
        if not self.replay:
            root.state = state if state is not None else snapshot(env)
        elif state is not None:
            restore(env, state)
        self._node_log_pi(root)
        for _ in range(self.iterations):
            self._iterate(root)
            self.stats.iterations += 1
        self._root_env = None
        self.stats.total_time = time.perf_counter() - t0
        return root

    def plan(self, env: gym.Env, obs: Any, state: Any = None) -> int:
        """Search, then the root action argmax_a Q_R(root, a) + omega' log pi(a|root)."""
        t0 = time.perf_counter()
        root = self.search(env, obs, state)
        action = int(np.argmax(self.root_scores(root)))
        self.stats.total_time = time.perf_counter() - t0
        return action


class NaivePlanner(ResidualMENTS):
    """The same search, but every iteration deep-copies the root env and replays the path."""

    replay = True


def plan_episodes(
    task: Any,
    prior: Any,
    addon: Any,
    episodes: int,
    seed: int,
    iterations: int = 150,
    horizon: int = 6,
    omega_prime: float = 1.0,
    alpha_hat: float = 1.0,
    epsilon: float = 1.0,
    gamma: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    tree_policy_uses_prior: bool = True,
    naive: bool = False,
    max_steps: int | None = None,
    rollout_observations: bool | str = True,
    workers: int = 1,
) -> list[dict]:
    """Run ``episodes`` full episodes, the planner choosing every action.

    The real env is ``make_env(task, addon, channel="addon", monitor=False)``, episode ``i``
    reset with ``seed + i``; the planner searches in a second env made the same way, into
    which the real env's snapshot is restored at every decision. ``gamma=None`` uses the prior's
    training discount (``prior.model.gamma``) when it has one, else 0.99. ``max_steps`` cuts
    episodes short (the record then has the summary at the cut, as if truncated). ``naive``
    uses :class:`NaivePlanner`. ``progress(episode_index, step)`` is called after each real step.
    ``rollout_observations`` (True, False or "auto"): see :class:`ResidualMENTS` (the same
    tree either way; False / "auto" make highway-env rollouts cheaper). ``workers > 1``
    splits every decision's iterations over that many processes (root parallelization,
    :mod:`rqcli.planning.parallel`; a different search, its decision seed ``[seed, i, step]``).

    Each record is ``info["rq_episode"]`` of the episode's last step (basic_return,
    addon_return, total_return, length, success, the task's metrics) plus ``decisions``,
    ``planning_seconds``, ``decisions_per_second``, ``env_steps_per_decision`` and
    ``outside_env_share`` (share of planning time spent outside env steps).
    """
    from rqcli.addons import load_addon
    from rqcli.channels import make_env
    from rqcli.tasks import get_task

    task = get_task(task) if isinstance(task, str) else task
    if addon is None:
        raise RQError("the planner needs an add-on reward (--addon FILE): it plans with r_R only")
    addon = load_addon(addon, task) if isinstance(addon, str) else addon
    if int(episodes) != episodes or episodes < 1:
        raise RQError(f"episodes must be an integer >= 1; got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise RQError(f"max_steps must be >= 1; got {max_steps}")
    if iterations < 1 or horizon < 1:
        raise RQError(f"iterations and horizon must be >= 1; got {iterations} and {horizon}")
    _, act_space = task.spaces()
    if not isinstance(act_space, gym.spaces.Discrete):
        raise RQError(
            f"the MCTS planner needs discrete actions; task '{task.name}' has a continuous action "
            "space. Use `rq customize` (residual SAC) for continuous actions instead"
        )
    if gamma is None:
        gamma = float(getattr(getattr(prior, "model", None), "gamma", 0.99))
    kwargs = dict(
        prior=prior,
        n_actions=int(act_space.n),
        iterations=iterations,
        horizon=horizon,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        epsilon=epsilon,
        gamma=gamma,
        tree_policy_uses_prior=tree_policy_uses_prior,
        rollout_observations=rollout_observations,
    )

    def make_sim():
        sim = make_env(task, addon, channel="addon", monitor=False)
        sim.reset(seed=int(seed))  # its state is overwritten by restore() at every decision
        return sim

    if int(workers) != workers or workers < 1:
        raise RQError(f"workers must be an integer >= 1; got {workers}")
    parallel = None
    if workers > 1:
        from rqcli.planning.parallel import RootParallelPlanner

        if naive:
            raise RQError("the naive planner runs in one process; use workers=1 with naive=True")
        parallel = RootParallelPlanner(make_sim, kwargs, int(workers))
        planner, sim = parallel, None
    else:
        planner = (NaivePlanner if naive else ResidualMENTS)(**kwargs)
        sim = make_sim()
    real = make_env(task, addon, channel="addon", monitor=False)
    records = []
    try:
        for i in range(int(episodes)):
            if parallel is None:
                planner.rng = np.random.default_rng([int(seed), i])
            obs, _ = real.reset(seed=int(seed) + i)
            stats = SearchStats()
            step, record = 0, None
            while record is None:
                t0 = time.perf_counter()
                if parallel is not None:
                    action = parallel.plan(obs, snapshot(real), [int(seed), i, step])
                elif naive:
                    action = planner.plan(real, obs)
                else:
                    action = planner.plan(sim, obs, state=snapshot(real))
                planner.stats.total_time = time.perf_counter() - t0  # the real env's snapshot too
                stats.add(planner.stats)
                obs, _, terminated, truncated, info = real.step(action)
                step += 1
                if progress is not None:
                    progress(i, step)
                if "rq_episode" in info:
                    record = dict(info["rq_episode"])
                elif max_steps is not None and step >= max_steps:
                    channels = real
                    while not hasattr(channels, "episode_summary"):
                        channels = channels.env
                    record = channels.episode_summary(False, True, info["rq_features"], info)
            record.update(stats.summary())
            records.append(record)
    finally:
        real.close()
        if parallel is not None:
            parallel.close()
        else:
            sim.close()
    return records
