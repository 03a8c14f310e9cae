"""Residual maximum-entropy MCTS: exact values on a tiny tree MDP, snapshots, the planners,
plan_episodes and the ``plan`` entry point."""

from __future__ import annotations

import ast
import copy
import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.planning import (
    PlanSettings,
    ResidualMENTS,
    RootParallelPlanner,
    decision_line,
    merge_roots,
    plan,
    plan_episodes,
    restore,
    snapshot,
    soft_value,
    split_iterations,
    step_unobserved,
    tree_policy_probs,
    unobserved_steps_problem,
)
from rqcli.tabular import residual_soft_value_iteration
from rqcli.tasks import Task, get_task

# ---- a tiny deterministic MDP: a b-ary tree of depth D ---------------------------------------


class TreeEnv(gym.Env):
    """s' = b * s + 1 + a; terminated at depth D. Observation: one-hot of the state."""

    def __init__(self, branching: int = 2, depth: int = 2):
        self.b, self.D = branching, depth
        self.n_states = (branching ** (depth + 1) - 1) // (branching - 1)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (self.n_states,), np.float32)
        self.action_space = gym.spaces.Discrete(branching)
        self.s, self.depth = 0, 0

    def _obs(self):
        o = np.zeros(self.n_states, np.float32)
        o[self.s] = 1.0
        return o

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.depth = 0, 0
        return self._obs(), {}

    def step(self, action):
        self.s = self.b * self.s + 1 + int(action)
        self.depth += 1
        return self._obs(), 0.0, self.depth >= self.D, False, {}

    # the snapshot protocol's extension point for custom envs
    def rq_snapshot(self):
        return (self.s, self.depth)

    def rq_restore(self, state):
        self.s, self.depth = state


def n_inner(b: int, depth: int) -> int:
    return (b**depth - 1) // (b - 1)


class TablePrior:
    """A fake prior: log pi(.|s) from a table, s = argmax of the one-hot observation."""

    discrete = True

    def __init__(self, log_pi: np.ndarray):
        self.table = np.asarray(log_pi, dtype=np.float64)

    def log_prob_all(self, obs):
        s = np.argmax(np.asarray(obs), axis=1)
        return torch.as_tensor(self.table[s])


class UniformPrior:
    discrete = True

    def __init__(self, n: int):
        self.n = n

    def log_prob_all(self, obs):
        return torch.full((len(obs), self.n), -math.log(self.n), dtype=torch.float64)


def tree_task(b: int, depth: int, r_R: np.ndarray) -> tuple[Task, AddOn]:
    task = Task(
        name=f"tree-{b}-{depth}",
        env_id="tree",
        description="test tree MDP",
        make_env=lambda render_mode=None: TreeEnv(b, depth),
        features=lambda env, obs, action, next_obs, env_reward, info: {},
        basic=lambda f, env_reward: 0.0,
        basic_text="0",
        max_episode_steps=depth,
    )
    addon = AddOn(
        name="table",
        path=Path("table.py"),
        kind="python",
        task=task.name,
        description="r_R from a table",
        _fn=lambda obs, action, next_obs, info, features: float(
            r_R[int(np.argmax(obs)), int(action)]
        ),
    )
    return task, addon


def zero_addon(task_name: str) -> AddOn:
    return AddOn("zero", Path("zero.py"), "python", task_name, "r_R = 0", lambda *args: 0.0)


def random_tables(b: int, depth: int, seed: int):
    rng = np.random.default_rng(seed)
    n_states = (b ** (depth + 1) - 1) // (b - 1)
    r_R = rng.uniform(-1.0, 1.0, size=(n_states, b))
    logits = rng.normal(size=(n_states, b))
    log_pi = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    return r_R, log_pi


def tabular_residual_q(b, depth, r_R, log_pi, gamma, alpha_hat, omega_prime):
    """Exact Q_R of the tree MDP (terminal states -> one absorbing state with V_R = 0)."""
    m = n_inner(b, depth)
    P = np.zeros((m + 1, b, m + 1))
    for s in range(m):
        for a in range(b):
            P[s, a, min(b * s + 1 + a, m)] = 1.0
    P[m, :, m] = 1.0
    rr = np.vstack([r_R[:m], np.zeros(b)])
    lp = np.vstack([log_pi[:m], np.r_[0.0, np.full(b - 1, -np.inf)]])  # V_R(absorbing) = 0
    q_r, _ = residual_soft_value_iteration(P, rr, lp, gamma, alpha_hat, omega_prime)
    return q_r[:m]


def walk(node):
    yield node
    for child in node.children:
        if child is not None:
            yield from walk(child)


def search_tree(b, depth, horizon, iterations, r_R, log_pi, seed=0, **kw):
    task, addon = tree_task(b, depth, r_R)
    env = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = env.reset(seed=0)
    settings = PlanSettings(iterations=iterations, horizon=horizon, **kw)
    planner = ResidualMENTS(TablePrior(log_pi), b, settings, rng=seed)
    return planner, planner.search(env, obs)


# ---- exact values on the tree MDP ------------------------------------------------------------


def test_two_step_tree_matches_hand_computed_values():
    gamma, alpha_hat, omega_prime, eps = 0.9, 0.5, 0.7, 0.1
    r_R = np.array([[0.3, -0.2], [1.0, 0.0], [-0.5, 0.4], *np.zeros((4, 2))])
    logits = np.array([[0.5, -0.5], [1.0, 0.0], [0.0, 2.0], *np.zeros((4, 2))])
    log_pi = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    planner, root = search_tree(
        2,
        2,
        2,
        30,
        r_R,
        log_pi,
        gamma=gamma,
        alpha_hat=alpha_hat,
        omega_prime=omega_prime,
        epsilon=eps,
    )

    # depth 1: next states are terminal -> Q_R = r_R
    def v(s):
        z = (r_R[s] + omega_prime * log_pi[s]) / alpha_hat
        return alpha_hat * math.log(sum(math.exp(x) for x in z))

    expected_root = np.array([r_R[0, a] + gamma * v(1 + a) for a in range(2)])
    for a in range(2):
        np.testing.assert_allclose(root.children[a].q, r_R[1 + a], atol=1e-12)
    np.testing.assert_allclose(root.q, expected_root, atol=1e-12)
    np.testing.assert_allclose(
        root.q, tabular_residual_q(2, 2, r_R, log_pi, gamma, alpha_hat, omega_prime)[0], atol=1e-9
    )
    assert root.n.sum() == 30 and root.visits == 30

    # tree policy: (1 - lambda) softmax((Q_R + omega' log pi) / alpha_hat) + lambda / |A|
    lam = min(1.0, eps * 2 / math.log(30 + 1))
    z = (expected_root + omega_prime * log_pi[0]) / alpha_hat
    soft = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    np.testing.assert_allclose(planner.tree_policy(root), (1 - lam) * soft + lam / 2, atol=1e-12)
    # the option that leaves log pi out of the tree policy
    planner.tree_policy_uses_prior = False
    z = expected_root / alpha_hat
    soft = np.exp(z - z.max()) / np.exp(z - z.max()).sum()
    np.testing.assert_allclose(planner.tree_policy(root), (1 - lam) * soft + lam / 2, atol=1e-12)
    # acting: argmax of Q_R + omega' log pi at the root
    scores = expected_root + omega_prime * log_pi[0]
    np.testing.assert_allclose(planner.root_scores(root), scores, atol=1e-12)
    assert soft_value(root.q, log_pi[0], omega_prime, alpha_hat) == pytest.approx(
        alpha_hat * math.log(np.exp((scores) / alpha_hat).sum())
    )


@pytest.mark.parametrize("b,depth,seed", [(2, 3, 0), (3, 3, 1), (4, 2, 2)])
def test_full_tree_equals_tabular_residual_values(b, depth, seed):
    gamma, alpha_hat, omega_prime = 0.9, 0.8, 1.3
    r_R, log_pi = random_tables(b, depth, seed)
    _, root = search_tree(
        b,
        depth,
        depth,
        300,
        r_R,
        log_pi,
        seed=seed,
        gamma=gamma,
        alpha_hat=alpha_hat,
        omega_prime=omega_prime,
        epsilon=1.0,
    )
    exact = tabular_residual_q(b, depth, r_R, log_pi, gamma, alpha_hat, omega_prime)
    inner = [node for node in walk(root) if not node.terminal]
    assert len(inner) == n_inner(b, depth)  # every non-terminal state was expanded
    for node in inner:
        assert not node.untried
        np.testing.assert_allclose(node.q, exact[int(np.argmax(node.obs))], atol=1e-10)


def test_horizon_cuts_the_tree_and_rollouts_give_leaf_values():
    gamma = 0.9
    r_R, log_pi = random_tables(2, 3, 5)
    # H = 1: children sit at the horizon, leaf value 0 -> Q_R(root, a) = r_R(root, a)
    _, root = search_tree(2, 3, 1, 10, r_R, log_pi, gamma=gamma)
    np.testing.assert_allclose(root.q, r_R[0], atol=1e-12)
    assert all(child.depth == 1 and not child.expanded for child in root.children)
    # H = 3 with two iterations: each root child gets a 2-step uniform rollout as leaf value
    _, root = search_tree(2, 3, 3, 2, r_R, log_pi, gamma=gamma)
    for a, child in enumerate(root.children):
        s = 1 + a
        possible = [
            r_R[s, a1] + gamma * r_R[2 * s + 1 + a1, a2] for a1 in range(2) for a2 in range(2)
        ]
        assert min(abs(child.leaf_value - p) for p in possible) < 1e-12
        assert root.q[a] == pytest.approx(r_R[0, a] + gamma * child.leaf_value, abs=1e-12)


def test_tree_policy_probs_formula():
    q = np.array([0.0, 1.0, -1.0])
    lp = np.log(np.array([0.2, 0.3, 0.5]))
    p = tree_policy_probs(q, lp, visits=1000, omega_prime=1.0, alpha_hat=2.0, epsilon=0.1)
    lam = 0.1 * 3 / math.log(1001)
    z = (q + lp) / 2.0
    expected = (1 - lam) * np.exp(z) / np.exp(z).sum() + lam / 3
    np.testing.assert_allclose(p, expected, atol=1e-12)
    # few visits: lambda clipped to 1 -> uniform
    np.testing.assert_allclose(tree_policy_probs(q, lp, 3, 1.0, 2.0, 1.0), np.full(3, 1 / 3))
    np.testing.assert_allclose(tree_policy_probs(q, lp, 0, 1.0, 2.0, 0.0), np.full(3, 1 / 3))


def test_zero_addon_keeps_prior_ranking_on_tree():
    b, depth = 4, 3
    _, log_pi = random_tables(b, depth, 9)
    r_R = np.zeros_like(log_pi)
    planner, root = search_tree(b, depth, 3, 60, r_R, log_pi, alpha_hat=0.7, omega_prime=0.7)
    assert np.max(np.abs([node.q for node in walk(root)])) < 1e-12
    np.testing.assert_array_equal(np.argsort(planner.root_scores(root)), np.argsort(log_pi[0]))


class LinearPrior:
    """A CartPole fake prior with distinct log-probabilities: logits = (w.obs, -w.obs)."""

    discrete = True
    w = np.array([0.3, 0.5, 8.0, 2.0])

    def log_prob_all(self, obs):
        z = np.asarray(obs, dtype=np.float64) @ self.w
        logits = np.stack([-z, z], axis=1)
        return torch.log_softmax(torch.as_tensor(logits), dim=1)


def test_zero_addon_keeps_prior_ranking_on_cartpole():
    task = get_task("cartpole")
    env = make_env(task, zero_addon("cartpole"), channel="addon", monitor=False)
    obs, _ = env.reset(seed=3)
    prior = LinearPrior()
    settings = PlanSettings(iterations=20, horizon=4, omega_prime=0.5, alpha_hat=0.5)
    planner = ResidualMENTS(prior, 2, settings, rng=0)
    for _ in range(3):
        state = snapshot(env)
        root = planner.search(env, obs, state=state)
        restore(env, state)
        assert np.max(np.abs(root.q)) < 1e-12
        expected = int(np.argmax(prior.log_prob_all(obs[None]).numpy()[0]))
        assert int(np.argmax(planner.root_scores(root))) == expected
        obs, *_ = env.step(expected)


def test_replay_strategy_builds_the_same_tree():
    task = get_task("cartpole")
    addon = load_addon("rewards/cartpole_center.yaml", task)
    env = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = env.reset(seed=1)
    settings = PlanSettings(iterations=25, horizon=4, epsilon=0.5, gamma=0.95)
    fast = ResidualMENTS(LinearPrior(), 2, settings, rng=7)
    root_fast = fast.search(env, obs, state=snapshot(env))
    real = make_env(task, addon, channel="addon", monitor=False)
    real.reset(seed=1)
    slow = ResidualMENTS(LinearPrior(), 2, replace(settings, strategy="replay"), rng=7)
    root_slow = slow.search(real, obs)  # deep copies of real: real itself is never stepped
    np.testing.assert_array_equal(root_fast.q, root_slow.q)
    np.testing.assert_array_equal(root_fast.n, root_slow.n)
    assert slow.stats.env_steps > fast.stats.env_steps  # the naive one replays paths
    assert real._length == 0


def _make_sim(task, addon, seed=0):
    def make_sim():
        sim = make_env(task, addon, channel="addon", monitor=False)
        sim.reset(seed=seed)
        return sim

    return make_sim


@pytest.mark.parametrize("strategy,workers", [("snapshot", 1), ("replay", 1), ("snapshot", 2)])
def test_planners_share_one_interface(strategy, workers):
    """reset(seed) + plan(obs, snapshot(real)): the action of a search seeded the same way."""
    from rqcli.planning import make_planner

    task = get_task("cartpole")
    addon = load_addon("rewards/cartpole_center.yaml", task)
    settings = PlanSettings(
        iterations=12, horizon=3, epsilon=0.5, strategy=strategy, workers=workers
    )
    real = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = real.reset(seed=2)
    reference = ResidualMENTS(
        LinearPrior(), 2, replace(settings, workers=1), rng=np.random.default_rng([3, 0])
    )
    reference_sim = _make_sim(task, addon)()
    with make_planner(LinearPrior(), 2, settings, _make_sim(task, addon)) as planner:
        assert isinstance(planner, RootParallelPlanner if workers > 1 else ResidualMENTS)
        planner.reset([3, 0])
        for _ in range(3):
            state = snapshot(real)
            action = planner.plan(obs, state)
            assert planner.stats.searches == 1 and planner.stats.iterations == 12
            if workers == 1:  # one random stream per episode, continued over its decisions
                root = reference.search(reference_sim, obs, state)
                assert action == int(np.argmax(reference.root_scores(root)))
            obs, *_ = real.step(action)
    with pytest.raises(RQError, match="no simulator"):
        ResidualMENTS(LinearPrior(), 2, replace(settings, workers=1)).plan(obs, snapshot(real))


# ---- snapshot / restore ----------------------------------------------------------------------


def _run(env, actions):
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append(
            (np.array(obs), reward, terminated, truncated, dict(info["rq"]), info.get("rq_episode"))
        )
        if terminated or truncated:
            break
    return out


def _assert_same(run_a, run_b):
    assert len(run_a) == len(run_b)
    for x, y in zip(run_a, run_b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:] == y[1:]


@pytest.mark.parametrize(
    "task_name,addon_file,n_steps",
    [
        ("cartpole", "rewards/cartpole_center.yaml", 12),
        ("highway-fast", "rewards/highway_right_lane.yaml", 6),
        ("hopper", "rewards/hopper_height.yaml", 15),
        ("ant", "rewards/ant_y_velocity.yaml", 10),
    ],
)
def test_snapshot_restore_reproduces_trajectories(task_name, addon_file, n_steps):
    task = get_task(task_name)
    addon = load_addon(addon_file, task)
    env = make_env(task, addon, channel="addon", monitor=False)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(n_steps + 2)]
    _run(env, actions[:2])
    state = snapshot(env)
    sums, length = dict(env._sums), env._length
    first = _run(env, actions[2:])
    restore(env, state)
    assert env._sums == sums and env._length == length
    _assert_same(first, _run(env, actions[2:]))
    restore(env, state)  # a snapshot survives being restored
    _assert_same(first, _run(env, actions[2:]))
    other = make_env(task, addon, channel="addon", monitor=False)  # and moves between instances
    other.reset(seed=123)
    restore(other, state)
    _assert_same(first, _run(other, actions[2:]))


def test_snapshot_keeps_episode_summary():
    task = get_task("cartpole")
    env = make_env(
        task, load_addon("rewards/cartpole_center.yaml", task), channel="addon", monitor=False
    )
    env.reset(seed=0)
    _run(env, [1, 1, 1])
    state = snapshot(env)
    first = _run(env, [1] * 100)  # falls over: the last step carries rq_episode
    assert first[-1][-1] is not None and first[-1][-1]["length"] == 3 + len(first)
    restore(env, state)
    assert _run(env, [1] * 100)[-1][-1] == first[-1][-1]


class OpaqueEnv(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)


def test_snapshot_errors():
    with pytest.raises(RQError, match="cannot snapshot"):
        snapshot(OpaqueEnv())
    cart = make_env(get_task("cartpole"), zero_addon("cartpole"), channel="addon", monitor=False)
    cart.reset(seed=0)
    mc = make_env(
        get_task("mountaincar"), zero_addon("mountaincar"), channel="addon", monitor=False
    )
    mc.reset(seed=0)
    with pytest.raises(RQError, match="cannot restore"):
        restore(mc, snapshot(cart))


# ---- plan_episodes, plan and input errors ---------------------------------------------------


def test_plan_episodes_cartpole_records():
    calls = []
    settings = PlanSettings(iterations=8, horizon=3, epsilon=0.5, max_steps=5)
    kw = dict(episodes=2, seed=4, settings=settings)
    records = plan_episodes(
        "cartpole",
        LinearPrior(),
        "rewards/cartpole_center.yaml",
        progress=lambda i, step: calls.append((i, step)),
        **kw,
    )
    assert len(records) == 2
    assert calls == [(i, s) for i in range(2) for s in range(1, 6)]
    for rec in records:
        for key in ("basic_return", "addon_return", "total_return", "length", "success", "abs_x"):
            assert key in rec
        assert rec["length"] == 5 and rec["success"] == 0.0 and rec["decisions"] == 5
        assert rec["addon_return"] < 0 and rec["total_return"] == pytest.approx(
            rec["basic_return"] + rec["addon_return"]
        )
        assert rec["decisions_per_second"] > 0 and rec["env_steps_per_decision"] > 0
        assert 0.0 <= rec["outside_env_share"] <= 1.0
    again = plan_episodes("cartpole", LinearPrior(), "rewards/cartpole_center.yaml", **kw)
    strip = ("decisions_per_second", "planning_seconds", "outside_env_share")
    assert [{k: v for k, v in r.items() if k not in strip} for r in records] == [
        {k: v for k, v in r.items() if k not in strip} for r in again
    ]


@pytest.mark.parametrize("strategy,workers", [("snapshot", 1), ("replay", 1), ("snapshot", 2)])
def test_plan_episodes_on_tree_follows_exact_residual_policy(strategy, workers):
    """The snapshot, replay (naive) and root-parallel (2 processes) planners all act exactly."""
    b, depth, gamma, alpha_hat, omega_prime = 3, 3, 0.9, 0.6, 0.9
    r_R, log_pi = random_tables(b, depth, 21)
    task, addon = tree_task(b, depth, r_R)
    records = plan_episodes(
        task,
        TablePrior(log_pi),
        addon,
        episodes=2,
        seed=0,
        settings=PlanSettings(
            iterations=200,
            horizon=depth,
            omega_prime=omega_prime,
            alpha_hat=alpha_hat,
            gamma=gamma,
            strategy=strategy,
            workers=workers,
        ),
    )
    exact = tabular_residual_q(b, depth, r_R, log_pi, gamma, alpha_hat, omega_prime)
    s, expected_return = 0, 0.0
    for _ in range(depth):  # greedy path of argmax Q_R + omega' log pi
        a = int(np.argmax(exact[s] + omega_prime * log_pi[s]))
        expected_return += r_R[s, a]
        s = b * s + 1 + a
    for rec in records:
        assert rec["length"] == depth and rec["decisions"] == depth
        assert rec["addon_return"] == pytest.approx(expected_return, abs=1e-12)


def test_replay_and_snapshot_planners_play_the_same_episodes():
    timing = ("decisions_per_second", "planning_seconds", "outside_env_share")
    settings = PlanSettings(iterations=10, horizon=3, epsilon=0.5, max_steps=6)
    runs = [
        plan_episodes(
            "cartpole",
            LinearPrior(),
            "rewards/cartpole_center.yaml",
            2,
            11,
            replace(settings, strategy=strategy),
        )
        for strategy in ("snapshot", "replay")
    ]
    drop = ("env_steps_per_decision", *timing)  # the replay planner steps more
    snap, rep = ([{k: v for k, v in r.items() if k not in drop} for r in run] for run in runs)
    assert snap == rep
    assert all(
        r["env_steps_per_decision"] > s["env_steps_per_decision"]
        for s, r in zip(*runs, strict=True)
    )


def test_plan_entry_point_summary_and_decision_line():
    settings = PlanSettings(iterations=6, horizon=2, max_steps=4)
    calls = []
    result = plan(
        "cartpole",
        LinearPrior(),
        None,  # the task's default add-on
        settings,
        episodes=2,
        seed=3,
        progress=lambda i, step: calls.append((i, step)),
    )
    summary, records = result["summary"], result["episodes"]
    default = load_addon(get_task("cartpole").default_addon_path, "cartpole")
    timing = ("decisions_per_second", "planning_seconds", "outside_env_share")
    again = plan_episodes("cartpole", LinearPrior(), default, 2, 3, settings)
    assert [{k: v for k, v in r.items() if k not in timing} for r in records] == [
        {k: v for k, v in r.items() if k not in timing} for r in again
    ]
    assert calls == [(i, s) for i in range(2) for s in range(1, 5)]
    assert summary["task"] == "cartpole" and summary["episodes"] == 2
    assert summary["addon_return"]["mean"] == pytest.approx(
        np.mean([r["addon_return"] for r in records])
    )
    for key in ("decisions_per_second", "env_steps_per_decision", "outside_env_share"):
        assert summary[key] == pytest.approx(np.mean([r[key] for r in records]))
    assert summary["planner"] == {**settings.as_dict(), "gamma": 0.99}
    line = decision_line(
        {"decisions_per_second": 12.345, "env_steps_per_decision": 40.4, "outside_env_share": 0.25}
    )
    assert line == (
        "12.3 decisions/s, 40 env steps per decision, 25.0% of planning time outside env steps"
    )
    with pytest.raises(RQError, match="prior zip"):
        plan("cartpole", LinearPrior(), None, settings, 1, 0, prior_temperature=0.5)
    with pytest.raises(RQError, match="needs discrete actions.*rq customize"):
        plan("mountaincar", LinearPrior(), None, settings, 1, 0)
    with pytest.raises(RQError, match="add-on"):
        plan(tree_task(2, 2, np.zeros((7, 2)))[0], LinearPrior(), None, settings, 1, 0)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(iterations=0), "--iterations must be an integer of at least 1"),
        (dict(horizon=0), "--horizon"),
        (dict(workers=1.5), "--workers"),
        (dict(max_steps=0), "--max-steps"),
        (dict(alpha_hat=0.0), "--alpha-hat"),
        (dict(omega_prime=float("nan")), "--omega-prime"),
        (dict(epsilon=-1), "--epsilon"),
        (dict(gamma=1.5), "--gamma"),
        (dict(strategy="naive"), "unknown planner strategy"),
        (dict(strategy="replay", workers=2), "replay planner runs in one process"),
        (dict(iterations=4, workers=5), "must not exceed iterations"),
        (dict(rollout_observations="no"), "rollout_observations"),
    ],
)
def test_settings_are_checked(kwargs, message):
    with pytest.raises(RQError, match=message):
        PlanSettings(**kwargs)


def test_bad_inputs():
    prior = UniformPrior(2)
    with pytest.raises(RQError, match="rq customize"):
        plan_episodes("mountaincar", prior, "rewards/mountaincar_no_negative.yaml", 1, 0)
    continuous = copy.copy(prior)
    continuous.discrete = False
    with pytest.raises(RQError, match="discrete"):
        ResidualMENTS(continuous, 2)
    with pytest.raises(RQError, match="add-on"):
        plan_episodes("cartpole", prior, None, 1, 0)
    for episodes in (0, 1.5, True):
        with pytest.raises(RQError, match="--episodes"):
            plan_episodes("cartpole", prior, "rewards/cartpole_center.yaml", episodes, 0)
    with pytest.raises(RQError, match=r"shape \(1, 3\), expected \(1, 2\)"):
        plan_episodes(
            "cartpole",
            UniformPrior(3),
            "rewards/cartpole_center.yaml",
            1,
            0,
            PlanSettings(iterations=2),
        )
    bare = get_task("cartpole").make()  # not wrapped in RewardChannels
    obs, _ = bare.reset(seed=0)
    with pytest.raises(RQError, match="RewardChannels"):
        ResidualMENTS(prior, 2, PlanSettings(iterations=2)).search(bare, obs)


# ---- skipping highway observations on rollout steps ------------------------------------------


def test_unobserved_highway_steps_match_normal_steps():
    task = get_task("highway-fast")
    addon = load_addon("rewards/highway_right_lane.yaml", task)
    a = make_env(task, addon, channel="addon", monitor=False)
    b = make_env(task, addon, channel="addon", monitor=False)
    a.reset(seed=3)
    b.reset(seed=3)
    assert unobserved_steps_problem(a) is None
    for action in (1, 3, 0, 1, 4, 2):
        _, ra, ta, ua, ia = a.step(action)
        _, rb, tb, ub, ib = step_unobserved(b, action)
        assert (ra, ta, ua) == (rb, tb, ub)
        assert ia["rq"] == ib["rq"] and ia["rq_features"] == ib["rq_features"]
        if ta or ua:
            break
    np.testing.assert_array_equal(a.unwrapped.vehicle.position, b.unwrapped.vehicle.position)


def test_search_without_rollout_observations_builds_the_same_tree():
    task = get_task("highway-fast")
    addon = load_addon("rewards/highway_right_lane.yaml", task)
    env = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = env.reset(seed=2)
    start = snapshot(env)  # the search moves env: both searches start from this state
    roots = []
    for observe in (True, False):
        settings = PlanSettings(iterations=8, horizon=3, gamma=0.8, rollout_observations=observe)
        planner = ResidualMENTS(UniformPrior(5), 5, settings, rng=0)
        roots.append(planner.search(env, obs, state=start))
    np.testing.assert_array_equal(roots[0].q, roots[1].q)
    np.testing.assert_array_equal(roots[0].n, roots[1].n)


def test_rollout_observations_refused_for_python_addons():
    task = get_task("highway-fast")
    addon = load_addon("rewards/highway_right_lane.py", task)
    env = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = env.reset(seed=0)
    settings = PlanSettings(iterations=2, horizon=2, rollout_observations=False)
    planner = ResidualMENTS(UniformPrior(5), 5, settings, rng=0)
    with pytest.raises(RQError, match="cannot skip"):
        planner.search(env, obs, state=snapshot(env))


# ---- root parallelization ---------------------------------------------------------------------


def test_split_and_merge_roots_by_hand():
    assert split_iterations(50, 2) == [25, 25] and split_iterations(7, 3) == [3, 2, 2]
    q, n = merge_roots(
        [np.array([1.0, 0.0, -2.0]), np.array([3.0, 5.0, 0.0])],
        [np.array([1, 0, 2]), np.array([3, 1, 0])],
    )
    np.testing.assert_allclose(q, [(1 + 9) / 4, 5.0, -2.0])
    np.testing.assert_array_equal(n, [4, 1, 2])
    q, n = merge_roots([np.zeros(2)], [np.array([0, 0])])
    np.testing.assert_array_equal(q, [0.0, 0.0])


class HighwayPrior:
    """A fake highway prior: logits = 3 x the first five observation entries."""

    discrete = True

    def log_prob_all(self, obs):
        logits = 3.0 * np.asarray(obs, dtype=np.float64).reshape(len(obs), -1)[:, :5]
        return torch.log_softmax(torch.as_tensor(logits), dim=1)


@pytest.mark.parametrize(
    "task_name,addon_file,prior,n_actions,iterations,horizon",
    [
        ("cartpole", "rewards/cartpole_center.yaml", LinearPrior(), 2, 13, 4),
        # the snapshot of a highway-env road crosses the process boundary
        ("highway-fast", "rewards/highway_right_lane.yaml", HighwayPrior(), 5, 7, 2),
    ],
)
def test_root_parallel_equals_merged_single_searches(
    task_name, addon_file, prior, n_actions, iterations, horizon
):
    task = get_task(task_name)
    addon = load_addon(addon_file, task)
    settings = PlanSettings(iterations=iterations, horizon=horizon, epsilon=0.5, workers=2)
    real = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = real.reset(seed=3)
    for _ in range(2):
        obs, *_ = real.step(1)
    state = snapshot(real)
    make_sim = _make_sim(task, addon)

    with RootParallelPlanner(prior, n_actions, settings, make_sim) as par:
        par.reset([7])
        par.plan(obs, snapshot(real))  # decision 0 of the episode seeded [7]
        action = par.plan(obs, state)  # decision 1: seed [7, 1]
        q_par, n_par = par.last_q, par.last_n
        assert par.stats.iterations == iterations and par.stats.cores == 2
    qs, ns = [], []
    for w, iters in enumerate(split_iterations(iterations, 2)):  # worker w seeded [7, 1, w]
        single = ResidualMENTS(
            prior, n_actions, replace(settings, workers=1), rng=np.random.default_rng([7, 1, w])
        )
        root = single.search(make_sim(), obs, state=state, iterations=iters)
        qs.append(root.q)
        ns.append(root.n)
    q, n = merge_roots(qs, ns)
    np.testing.assert_allclose(q_par, q, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(n_par, n)
    assert n.sum() == iterations
    assert action == int(np.argmax(q + single.omega_prime * single.node_log_pi(root)))
    assert action == int(np.argmax(single.root_scores(root, q)))


# ---- the package's import graph --------------------------------------------------------------


def test_planning_modules_import_no_cycle_and_no_higher_layer():
    """Every import between rqcli.planning's modules (also inside functions) goes one way."""
    root = Path(__file__).resolve().parents[1] / "rqcli" / "planning"
    allowed = {"rqcli.addons", "rqcli.channels", "rqcli.errors", "rqcli.priors", "rqcli.tasks"}
    allowed |= {"rqcli.serialization", "rqcli.evaluation", "rqcli.tasks.highway"}
    allowed |= {"rqcli.checks", "rqcli.omega"}  # foundation checks; omega' resolution (MPPI)
    graph = {}
    for path in root.glob("*.py"):
        name = f"rqcli.planning.{path.stem}"
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("rqcli"):
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name.startswith("rqcli")}
        outside = {d for d in deps if not d.startswith("rqcli.planning")}
        assert outside <= allowed, (name, outside - allowed)
        graph[name] = {d for d in deps if d.startswith("rqcli.planning.")}
    assert len(graph) >= 10
    done: set[str] = set()

    def visit(name, stack):
        assert name not in stack, f"import cycle: {' -> '.join([*stack, name])}"
        if name in done:
            return
        for dep in graph.get(name, ()):
            visit(dep, [*stack, name])
        done.add(name)

    for name in graph:
        if name != "rqcli.planning.__init__":
            visit(name, [])
    for name, deps in graph.items():
        assert "rqcli.planning.__init__" not in deps and "rqcli.planning" not in deps, name
