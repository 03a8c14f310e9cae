"""Highway navigation (appendix D), on modern highway-env 1.12.

Paper configuration (``highway``), as the authors ran it on highway-env 1.5: 3 lanes,
30 IDM vehicles, straight road, ego at 25 m/s in a random lane, ``ego_spacing`` 1.5,
density 1, simulation 5 Hz / policy 1 Hz, 40 decisions; Kinematics observation of the ego
and its 4 nearest vehicles (presence, x, y, vx, vy; relative, normalized; shape 5x5);
DiscreteMetaAction with target speeds 20/25/30 m/s.

Fast variant (``highway-fast``): highway-env's ``highway-fast-v0`` (20 vehicles, collision
checks only for the ego) with the same observation, actions, frequencies and 40 decisions.
A step costs ~20 ms here instead of ~2-3x that; every result records which one it used.

Both compute the paper's basic reward ourselves (highway-env's own reward is ignored):
``r = 1 + 0.4 s - 0.5 crashed``, ``s = clip((v cos(heading) - 20) / 10, 0, 1)``, and 0 off-road.
"""

from __future__ import annotations

import math

import gymnasium as gym

from rqcli.tasks.base import Metric, Task

LANES = 3
_COMMON = {
    "observation": {
        "type": "Kinematics",
        "vehicles_count": 5,
        "features": ["presence", "x", "y", "vx", "vy"],
        "absolute": False,
        "normalize": True,
    },
    "action": {"type": "DiscreteMetaAction", "target_speeds": [20, 25, 30]},
    "lanes_count": LANES,
    "simulation_frequency": 5,
    "policy_frequency": 1,
    "duration": 40,  # seconds at 1 Hz = 40 decisions
    "ego_spacing": 1.5,
    "vehicles_density": 1,
    "initial_lane_id": None,
    "offroad_terminal": False,
}
PAPER_CONFIG = {**_COMMON, "vehicles_count": 30}
FAST_CONFIG = {**_COMMON, "vehicles_count": 20}


def _features(env, obs, action, next_obs, env_reward, info):
    vehicle = env.vehicle
    lane = int(vehicle.target_lane_index[2])
    lanes = int(env.config["lanes_count"])
    v_fwd = float(vehicle.speed * math.cos(vehicle.heading))
    return {
        "speed": float(vehicle.speed),
        "v_fwd": v_fwd,
        "speed_score": min(max((v_fwd - 20.0) / 10.0, 0.0), 1.0),
        "crashed": float(vehicle.crashed),
        "on_road": float(vehicle.on_road),
        "lane_index": float(lane),
        "lanes": float(lanes),
        "lane_fraction": lane / (lanes - 1) if lanes > 1 else 0.0,
        "right_lane": float(lane == lanes - 1),
    }


def _basic(f, env_reward):
    # r = (1 + 0.4 s - 0.5 [crashed]) * [on road]   (appendix eqs. 32-34, docs/tasks.md "Highway")
    return (1.0 + 0.4 * f["speed_score"] - 0.5 * f["crashed"]) * f["on_road"]


def _success(term, trunc, length, f, info):
    return bool(length >= 40 and not f.get("crashed", 0.0))


def _maker(env_id: str, config: dict):
    def make(render_mode=None):
        import highway_env  # noqa: F401  (registers the envs)

        return gym.make(env_id, config=dict(config), render_mode=render_mode)

    return make


def _task(name: str, env_id: str, config: dict, note: str) -> Task:
    return Task(
        name=name,
        env_id=env_id,
        description=f"Drive 40 decisions on a 3-lane highway without crashing ({note}); add-on: keep right.",
        make_env=_maker(env_id, config),
        features=_features,
        basic=_basic,
        basic_text="1 + 0.4 s - 0.5 crashed",
        max_episode_steps=40,
        metrics=(
            Metric("lane", "lane_fraction", "mean", "mean lane index / (lanes - 1)"),
            Metric("right_lane_share", "right_lane", "mean", "share of steps in the right lane"),
        ),
        success=_success,
        success_text="no crash in 40 decisions",
        default_addon="highway_right_lane.yaml",
        addon_text="0.5 * lane/(lanes-1)",
        feature_names=(
            "speed",
            "v_fwd",
            "speed_score",
            "crashed",
            "on_road",
            "lane_index",
            "lanes",
            "lane_fraction",
            "right_lane",
        ),
        config=config,
        family="highway",
    )


HIGHWAY = _task("highway", "highway-v0", PAPER_CONFIG, "paper configuration, 30 vehicles")
HIGHWAY_FAST = _task("highway-fast", "highway-fast-v0", FAST_CONFIG, "fast variant, 20 vehicles")
