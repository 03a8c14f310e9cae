"""rq eval's engine: hand-computed returns, vectorized == serial, seeding, outputs, bad input."""

import json

import gymnasium as gym
import numpy as np
import pytest

from rqcli.addons import load_addon
from rqcli.errors import RQError
from rqcli.evaluation import PREDICT_BATCH, evaluate, summarize, summary_table, write_eval_outputs
from rqcli.tasks import get_task


class ConstantModel:
    """predict() always returns the same action for every observation in the batch."""

    def __init__(self, action):
        self.action = action

    def predict(self, obs, deterministic=True):
        action = np.asarray(self.action)
        return np.repeat(action[None], len(obs), axis=0), None


class BangBang:
    """Push towards the side the pole leans to (keeps it up for a long time)."""

    def predict(self, obs, deterministic=True):
        obs = np.asarray(obs)
        return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64), None


def bang_bang(obs):
    return int(obs[2] + 0.5 * obs[3] > 0)


@pytest.fixture(scope="module")
def cartpole():
    return get_task("cartpole")


@pytest.fixture(scope="module")
def center(cartpole):
    return load_addon("rewards/cartpole_center.yaml", cartpole)


@pytest.fixture(scope="module")
def ppo(cartpole):
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", cartpole.make(), seed=0, device="cpu")  # untrained: a real net


def manual_cartpole(policy_fn, seed):
    """The appendix formulas by hand on a plain CartPole-v1 episode reset with ``seed``."""
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=seed)
    basic = addon = abs_x = 0.0
    length = 0
    while True:
        obs, _, term, trunc, _ = env.step(policy_fn(obs))
        x, theta = float(obs[0]), float(obs[2])
        basic += 1.0 - 10.0 * abs(theta) / 0.2095
        addon += -abs(x) / 2.4
        abs_x += abs(x)
        length += 1
        if term or trunc:
            return {
                "basic_return": basic,
                "addon_return": addon,
                "total_return": basic + addon,
                "length": length,
                "abs_x": abs_x / length,
                "success": float(length >= 500 and not term),
            }


@pytest.mark.parametrize(
    "model, policy_fn",
    [(ConstantModel(0), lambda obs: 0), (BangBang(), bang_bang)],
    ids=["constant-0", "bang-bang"],
)
def test_returns_match_hand_computed_formulas(cartpole, center, model, policy_fn):
    result = evaluate(model, cartpole, center, episodes=5, seed=3, n_envs=3)
    assert [r["seed"] for r in result["episodes"]] == [3, 4, 5, 6, 7]
    for record in result["episodes"]:
        expected = manual_cartpole(policy_fn, record["seed"])
        assert record["length"] == expected["length"]
        assert record["success"] == expected["success"]
        for key in ("basic_return", "addon_return", "total_return", "abs_x"):
            assert record[key] == pytest.approx(expected[key], rel=1e-12, abs=1e-12), key
    summary = result["summary"]
    totals = [manual_cartpole(policy_fn, s)["total_return"] for s in range(3, 8)]
    assert summary["total_return"]["mean"] == pytest.approx(np.mean(totals), rel=1e-12)
    assert summary["total_return"]["std"] == pytest.approx(np.std(totals), rel=1e-9)


def test_bang_bang_survives_and_constant_fails(cartpole, center):
    assert evaluate(BangBang(), cartpole, center, episodes=2)["summary"]["success_rate"] == 1.0
    assert (
        evaluate(ConstantModel(1), cartpole, center, episodes=2)["summary"]["success_rate"] == 0.0
    )


@pytest.mark.parametrize("n_envs", [4, PREDICT_BATCH + 3])
def test_vectorized_equals_serial_bit_for_bit(cartpole, center, ppo, n_envs):
    episodes = 24
    serial = evaluate(ppo, cartpole, center, episodes=episodes, seed=11, n_envs=1)
    vector = evaluate(ppo, cartpole, center, episodes=episodes, seed=11, n_envs=n_envs)
    assert vector["settings"]["n_envs"] == n_envs
    assert vector["episodes"] == serial["episodes"]  # exact float equality, record by record
    assert vector["summary"] == serial["summary"]


def test_continuous_actions_vectorized_equal_serial_bit_for_bit():
    # Continuous actions expose batch-size-dependent float rounding (batch 1 vs 4 differs in
    # the last bits on CPU); evaluation pads every predict call to PREDICT_BATCH rows.
    from stable_baselines3 import SAC

    task = get_task("Pendulum-v1")
    model = SAC("MlpPolicy", task.make(), seed=0, device="cpu")
    serial = evaluate(model, task, episodes=5, seed=0, n_envs=1)
    vector = evaluate(model, task, episodes=5, seed=0, n_envs=4)
    assert vector["episodes"] == serial["episodes"]


def test_worker_processes_equal_in_process(cartpole, center, ppo):
    local = evaluate(ppo, cartpole, center, episodes=6, seed=5, n_envs=1, subprocess=False)
    remote = evaluate(ppo, cartpole, center, episodes=6, seed=5, n_envs=2, subprocess=True)
    assert remote["settings"]["subprocess"] is True
    assert remote["episodes"] == local["episodes"]


def test_highway_runs_in_workers_like_serial():
    from stable_baselines3 import PPO

    task = get_task("highway-fast")
    model = PPO("MlpPolicy", task.make(), seed=0, device="cpu")
    serial = evaluate(model, task, "rewards/highway_right_lane.yaml", episodes=3, seed=0, n_envs=1)
    auto = evaluate(model, task, "rewards/highway_right_lane.yaml", episodes=3, seed=0, n_envs=2)
    assert auto["settings"]["subprocess"] is True and serial["settings"]["subprocess"] is False
    assert auto["episodes"] == serial["episodes"]
    assert {"lane", "right_lane_share"} <= set(auto["summary"])


def test_worker_errors_reach_the_caller(tmp_path, cartpole):
    bad = tmp_path / "bad_addon.py"
    bad.write_text(
        "TASK = 'cartpole'\n\ndef addon_reward(obs, action, next_obs, info):\n    raise ValueError('boom')\n"
    )
    with pytest.raises(RQError, match="boom"):
        evaluate(ConstantModel(0), cartpole, str(bad), episodes=2, n_envs=2, subprocess=True)


def test_same_seed_same_numbers_other_seed_other_numbers(cartpole, center, ppo):
    a = evaluate(ppo, cartpole, center, episodes=8, seed=2)
    b = evaluate(ppo, cartpole, center, episodes=8, seed=2)
    c = evaluate(ppo, cartpole, center, episodes=8, seed=100)
    assert a["episodes"] == b["episodes"]
    assert a["episodes"] != c["episodes"]


def test_stochastic_is_reproducible_and_restores_global_rng(cartpole, center, ppo):
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = evaluate(ppo, cartpole, center, episodes=6, seed=1, n_envs=3, deterministic=False)
    assert np.array_equal(np.random.get_state()[1], before)
    b = evaluate(ppo, cartpole, center, episodes=6, seed=1, n_envs=3, deterministic=False)
    assert a["episodes"] == b["episodes"]
    assert a["settings"]["deterministic"] is False


def test_zip_path_loads_and_gives_the_same_result(tmp_path, cartpole, center, ppo):
    path = tmp_path / "ppo.zip"
    ppo.save(path)
    from_zip = evaluate(str(path), cartpole, center, episodes=5, seed=0)
    from_obj = evaluate(ppo, cartpole, center, episodes=5, seed=0)
    assert from_zip["episodes"] == from_obj["episodes"]
    assert from_zip["settings"]["model"] == str(path)


def test_zip_for_other_spaces_is_an_rq_error(tmp_path, cartpole):
    from stable_baselines3 import PPO

    path = tmp_path / "mc.zip"
    PPO("MlpPolicy", get_task("mountaincar").make(), device="cpu").save(path)
    with pytest.raises(RQError, match="space"):
        evaluate(str(path), cartpole, episodes=2)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"episodes": 0}, "episodes"),
        ({"episodes": -3}, "episodes"),
        ({"episodes": 2.5}, "episodes"),
        ({"seed": -1}, "seed"),
        ({"n_envs": 0}, "n-envs"),
    ],
)
def test_bad_arguments_are_rq_errors(cartpole, kwargs, match):
    with pytest.raises(RQError, match=match):
        evaluate(ConstantModel(0), cartpole, **kwargs)


def test_model_without_predict_is_an_rq_error(cartpole):
    with pytest.raises(RQError, match="predict"):
        evaluate(object(), cartpole, episodes=1)


def test_summary_shape_and_population_std(cartpole):
    records = [
        {
            "seed": 0,
            "basic_return": 1.0,
            "addon_return": -1.0,
            "total_return": 0.0,
            "length": 10,
            "abs_x": 0.1,
            "mean_x": -0.1,
            "success": 1.0,
        },
        {
            "seed": 1,
            "basic_return": 3.0,
            "addon_return": -3.0,
            "total_return": 0.0,
            "length": 30,
            "abs_x": 0.3,
            "mean_x": 0.3,
            "success": 0.0,
        },
    ]
    s = summarize(records, cartpole)
    assert list(s) == [
        "task",
        "episodes",
        "success_rate",
        "basic_return",
        "addon_return",
        "total_return",
        "length",
        "abs_x",
        "mean_x",
    ]
    assert s["task"] == "cartpole" and s["episodes"] == 2 and s["success_rate"] == 0.5
    assert s["basic_return"] == {"mean": 2.0, "std": 1.0}  # ddof=0
    assert s["length"] == {"mean": 20.0, "std": 10.0}
    assert s["abs_x"]["mean"] == pytest.approx(0.2)
    json.dumps(s, allow_nan=False)


def test_summary_without_success_is_null():
    task = get_task("Pendulum-v1")
    result = evaluate(ConstantModel(np.zeros(1, dtype=np.float32)), task, episodes=2, n_envs=2)
    s = result["summary"]
    assert s["success_rate"] is None
    assert set(s) == {
        "task",
        "episodes",
        "success_rate",
        "basic_return",
        "addon_return",
        "total_return",
        "length",
        "seeds",
        "deterministic",
        "obs_normalization",
    }
    assert s["length"]["mean"] == 200.0
    # the default episodes are the ones rq compare evaluates on: seeded 1000000 + i
    assert s["seeds"] == [1_000_000, 1_000_001] and s["deterministic"] is True


def test_outputs_are_written(tmp_path, cartpole, center):
    result = evaluate(BangBang(), cartpole, center, episodes=3)
    paths = write_eval_outputs(result, tmp_path / "eval")
    assert json.loads(paths["metrics"].read_text()) == result["summary"]
    lines = paths["episodes"].read_text().splitlines()
    assert lines[0].split(",")[:6] == [
        "seed",
        "basic_return",
        "addon_return",
        "total_return",
        "length",
        "success",
    ]
    assert len(lines) == 4
    row = dict(zip(lines[0].split(","), lines[1].split(","), strict=True))
    assert float(row["total_return"]) == result["episodes"][0]["total_return"]  # full precision
    assert sorted(p.name for p in (tmp_path / "eval").iterdir()) == [
        "episodes.csv",
        "metrics.json",
    ]  # no temp files


def test_progress_and_table(cartpole, center):
    calls = []
    result = evaluate(
        ConstantModel(0),
        cartpole,
        center,
        episodes=4,
        n_envs=2,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    table = summary_table(result["summary"])
    assert table.row_count == 6  # 4 returns/length + abs_x + mean_x
    assert "success 0.0%" in str(table.title)


def test_steps_to_target_first_reached_and_held():
    from rqcli.eval_curve import steps_to_target

    rows = [
        {"timesteps": 0, "abs_x": 0.30, "success": 1.0, "wall_time_s": 0.0},
        {"timesteps": 10, "abs_x": 0.05, "success": 1.0, "wall_time_s": 1.0},  # a fluke
        {"timesteps": 20, "abs_x": 0.40, "success": 1.0, "wall_time_s": 2.0},
        {"timesteps": 30, "abs_x": 0.04, "success": 0.5, "wall_time_s": 3.0},  # task lost
        {"timesteps": 40, "abs_x": 0.06, "success": 1.0, "wall_time_s": 4.0},
        {"timesteps": 50, "abs_x": 0.05, "success": 1.0, "wall_time_s": 5.0},
    ]
    first = steps_to_target(rows, "abs_x", 0.07, higher_is_better=False, min_success=0.98)
    held = steps_to_target(rows, "abs_x", 0.07, False, 0.98, hold=True)
    assert first["timesteps"] == 10 and held["timesteps"] == 40
    assert steps_to_target(rows, "abs_x", 0.01, False, 0.98) is None
    assert steps_to_target(rows, "abs_x", 0.07, False, None)["timesteps"] == 10
