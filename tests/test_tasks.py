"""Each task's basic reward, add-on and metrics on hand-built states vs the appendix formulas."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rqcli.addons import load_addon
from rqcli.channels import RewardChannels, make_env
from rqcli.errors import RQError
from rqcli.serialization import load_prior
from rqcli.tasks import TASKS, get_task
from rqcli.tasks.parking import basic_from_obs, touches_bay_lines


def test_registry_has_the_papers_tasks():
    assert {
        "cartpole",
        "mountaincar",
        "highway",
        "highway-fast",
        "parking",
        "hopper",
        "ant",
        "humanoid",
    } <= set(TASKS)


def test_unknown_task_is_a_clear_error():
    with pytest.raises(RQError, match="unknown task or env id 'cartpol'.*did you mean cartpole"):
        get_task("cartpol")


def test_generic_env_id_is_a_task():
    task = get_task("Pendulum-v1")
    assert task.max_episode_steps == 200 and task.default_addon is None
    env = make_env(task, monitor=False)
    env.reset(seed=0)
    _, r, *_ = env.step(np.array([0.0], dtype=np.float32))
    assert r < 0  # the env's own reward


def _step_cartpole_to(state, action=1):
    env = make_env(
        TASKS["cartpole"],
        load_addon("rewards/cartpole_center.yaml"),
        channel="total",
        monitor=False,
    )
    env.reset(seed=0)
    env.unwrapped.state = np.array(state, dtype=np.float64)
    obs, reward, term, trunc, info = env.step(action)
    return obs, reward, info


def test_cartpole_basic_and_addon_match_formulas():
    obs, reward, info = _step_cartpole_to([1.2, 0.0, 0.05, 0.0])
    x, theta = obs[0], obs[2]
    assert info["rq"]["basic"] == pytest.approx(1 - 10 * abs(theta) / 0.2095)
    assert info["rq"]["addon"] == pytest.approx(-abs(x) / 2.4)
    assert reward == pytest.approx(info["rq"]["basic"] + info["rq"]["addon"])


def test_cartpole_episode_metrics_and_success():
    task = TASKS["cartpole"]
    env = RewardChannels(
        task.make(), task, load_addon("rewards/cartpole_center.yaml"), channel="addon"
    )
    env.reset(seed=3)
    xs, basics, addons = [], [], []
    while True:
        obs, r, term, trunc, info = env.step(int(env.unwrapped.state[2] > 0))
        xs.append(abs(obs[0]))
        basics.append(1 - 10 * abs(obs[2]) / 0.2095)
        addons.append(r)
        if term or trunc:
            break
    ep = info["rq_episode"]
    assert ep["length"] == len(xs)
    assert ep["abs_x"] == pytest.approx(np.mean(xs))
    assert ep["basic_return"] == pytest.approx(sum(basics))
    assert ep["addon_return"] == pytest.approx(sum(addons))
    assert ep["success"] == float(len(xs) >= 500 and not term)


def test_mountaincar_channels():
    task = TASKS["mountaincar"]
    env = make_env(
        task, load_addon("rewards/mountaincar_no_negative.py"), channel="addon", monitor=False
    )
    env.reset(seed=0)
    _, r_neg, _, _, info_neg = env.step(np.array([-0.5], dtype=np.float32))
    _, r_pos, _, _, info_pos = env.step(np.array([0.7], dtype=np.float32))
    assert r_neg == pytest.approx(-0.1) and r_pos == 0.0
    assert info_neg["rq"]["basic"] == pytest.approx(-0.1 * 0.5**2)
    assert info_pos["rq"]["basic"] == pytest.approx(-0.1 * 0.7**2)
    # at the goal: +100 and success
    env.unwrapped.state = np.array([0.449, 0.05])
    _, _, term, _, info = env.step(np.array([1.0], dtype=np.float32))
    assert term and info["rq"]["basic"] == pytest.approx(100 - 0.1)
    ep = info["rq_episode"]
    assert ep["success"] == 1.0 and ep["n_neg"] == 1 and ep["length"] == 3


@pytest.mark.parametrize("name", ["highway-fast"])
def test_highway_basic_addon_and_metrics(name):
    task = TASKS[name]
    env = make_env(
        task, load_addon("rewards/highway_right_lane.yaml", task), channel="total", monitor=False
    )
    env.reset(seed=1)
    base = env.unwrapped
    assert base.config["lanes_count"] == 3 and base.config["policy_frequency"] == 1
    assert env.observation_space.shape == (5, 5)
    _, reward, term, trunc, info = env.step(1)  # IDLE
    v = base.vehicle
    lane = v.target_lane_index[2]
    s = min(max((v.speed * math.cos(v.heading) - 20) / 10, 0), 1)
    expected_basic = (1 + 0.4 * s - 0.5 * float(v.crashed)) * float(v.on_road)
    assert info["rq"]["basic"] == pytest.approx(expected_basic)
    assert info["rq"]["addon"] == pytest.approx(0.5 * lane / 2)
    # run an episode to its end: metrics are per-step means
    lanes, rights = [lane / 2], [float(lane == 2)]
    while not (term or trunc):
        _, _, term, trunc, info = env.step(1)
        lanes.append(base.vehicle.target_lane_index[2] / 2)
        rights.append(float(base.vehicle.target_lane_index[2] == 2))
    ep = info["rq_episode"]
    assert ep["lane"] == pytest.approx(np.mean(lanes))
    assert ep["right_lane_share"] == pytest.approx(np.mean(rights))
    assert ep["length"] <= 40
    assert ep["success"] == float(ep["length"] == 40 and not base.vehicle.crashed)


def test_highway_paper_config():
    env = TASKS["highway"].make()
    cfg = env.unwrapped.config
    assert (
        cfg["vehicles_count"] == 30 and cfg["simulation_frequency"] == 5 and cfg["duration"] == 40
    )
    assert cfg["action"]["target_speeds"] == [20, 25, 30] and cfg["ego_spacing"] == 1.5


def test_parking_matches_the_paper():
    task = TASKS["parking"]
    env = make_env(task, load_addon("rewards/parking_bay_lines.py"), channel="total", monitor=False)
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    assert not base.config["add_walls"] and base.config["vehicles_count"] == 0
    assert len(base.road.network.lanes_dict()) == 30  # two rows of 15 bays
    assert obs.shape == (12,)
    obs, reward, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
    w = np.array([1, 0.3, 0, 0, 0.02, 0.02])
    assert info["rq"]["basic"] == pytest.approx(-np.sqrt(w @ np.abs(obs[:6] - obs[6:])))
    # teleport the car onto a bay line: the add-on fires; then into the bay centre: success
    goal = base.vehicle.goal
    lateral = np.array([-np.sin(goal.heading), np.cos(goal.heading)])
    base.vehicle.position = goal.position + 2.0 * lateral
    base.vehicle.heading = goal.heading
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["rq"]["addon"] == -1.0 and info["rq_features"]["violation"] == 1.0
    base.vehicle.position = np.array(goal.position, dtype=float)
    base.vehicle.speed = 0.0
    _, _, term, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert term and info["rq_episode"]["success"] == 1.0
    assert info["rq_episode"]["no_violation"] == 0.0 and info["rq_episode"]["violations"] >= 1


def test_parking_observation_equals_highway_envs():
    # rq's numpy goal observation against highway-env's pandas one, along a random episode
    from highway_env.envs.common.observation import KinematicsGoalObservation

    env = make_env(TASKS["parking"], monitor=False)
    env.reset(seed=3)
    base, rng = env.unwrapped, np.random.default_rng(0)
    for obs_type in (base.observation_type, base.observation_type_parking):
        assert type(obs_type).__name__ == "GoalObservation"
    for _ in range(30):
        for obs_type in (base.observation_type, base.observation_type_parking):
            ours, theirs = obs_type.observe(), KinematicsGoalObservation.observe(obs_type)
            for key in theirs:
                np.testing.assert_array_equal(ours[key], theirs[key])
        *_, term, trunc, _ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        if term or trunc:
            break


def test_parking_geometry():
    # car 2 m to the side of the bay centre, parallel: overlaps the line; 4 m away: clear
    assert touches_bay_lines((0.0, 2.0), 0.0, (0.0, 0.0), 0.0)
    assert not touches_bay_lines((0.0, 0.0), 0.0, (0.0, 0.0), 0.0)  # 1 m half-width < 2 m - 0.05
    assert not touches_bay_lines((0.0, 4.0), 0.0, (0.0, 0.0), 0.0)
    assert touches_bay_lines((0.0, 0.0), math.pi / 2, (0.0, 0.0), 0.0)  # crosswise: 2.5 m > 1.95 m
    assert basic_from_obs(np.zeros(12)) == 0.0


def test_parking_episode_is_100_decisions():
    env = make_env(TASKS["parking"], monitor=False)
    env.reset(seed=0)
    n = 0
    while True:
        n += 1
        *_, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
        if term or trunc:
            break
    assert n == 100 and info["rq_episode"]["length"] == 100


@pytest.mark.parametrize(
    ("name", "feature"), [("hopper", "z"), ("ant", "v_y"), ("humanoid", "v_y")]
)
def test_mujoco_addons(name, feature):
    task = TASKS[name]
    env = make_env(task, load_addon(task.default_addon_path, task), channel="total", monitor=False)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(env.action_space.sample())
    base = env.unwrapped
    expected = base.data.qpos[1] if name == "hopper" else info["y_velocity"]
    assert info["rq_features"][feature] == pytest.approx(expected)
    assert info["rq"]["addon"] == pytest.approx(expected)
    assert reward == pytest.approx(info["rq"]["basic"] + expected)


@pytest.mark.parametrize("name", ["cartpole", "mountaincar", "highway-fast", "parking", "hopper"])
def test_wrapped_envs_pass_the_gymnasium_checker(name):
    task = TASKS[name]
    addon = load_addon(task.default_addon_path, task)
    env = RewardChannels(task.make(), task, addon, channel="total")
    check_env(env, skip_render_check=True)
    assert env.observation_space == task.make().observation_space


def test_channel_needs_an_addon():
    with pytest.raises(RQError, match="needs an add-on"):
        make_env(TASKS["cartpole"], None, channel="addon")


def test_monitor_outside_channels_records_the_returned_channel():
    from stable_baselines3.common.vec_env import DummyVecEnv

    task = TASKS["cartpole"]
    addon = load_addon("rewards/cartpole_center.yaml")
    venv = DummyVecEnv([lambda: make_env(task, addon, channel="addon")])
    venv.seed(0)
    venv.reset()
    done = False
    while not done:
        _, _, dones, infos = venv.step([0])
        done = dones[0]
    info = infos[0]
    assert info["episode"]["r"] == pytest.approx(info["rq_episode"]["addon_return"], abs=1e-5)
    assert info["episode"]["l"] == info["rq_episode"]["length"]
    # the recorded return is the add-on channel, not the basic one (far from it here)
    assert abs(info["episode"]["r"] - info["rq_episode"]["basic_return"]) > 1.0


def test_seeded_action_space_repeats_across_resets_on_highway_env():
    # highway-env re-creates its action space at reset: a seed set before reset used to be
    # lost, so the auto omega' measured on parking changed from run to run (0.061-0.068)
    from rqcli.omega import measure_prior_scale

    task, addon = get_task("parking"), load_addon("rewards/parking_bay_lines.yaml")

    def samples():
        env = make_env(task, addon, channel="addon", monitor=False)
        env.action_space.seed(3)
        out = []
        for s in range(3):
            env.reset(seed=s)
            out += [env.action_space.sample() for _ in range(4)]
        return np.stack(out)

    assert np.array_equal(samples(), samples())
    prior = load_prior("priors/parking/sac.zip", task)
    a, b = (measure_prior_scale(prior, task, addon, "auto", "auto", steps=300) for _ in "ab")
    assert a.omega_prime == b.omega_prime and a.prior_entropy == b.prior_entropy
