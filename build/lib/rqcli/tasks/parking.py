"""Parking (appendix D), on modern highway-env 1.12, overridden to match the paper.

The authors' parking (highway-env 1.5): one car, **no walls, no parked vehicles**, two rows
of 15 bays (4 m x 8 m), goal = centre of a uniformly chosen bay with its heading, start at
the origin at rest with a random heading; simulation 15 Hz, policy 5 Hz, **100 decisions**.

Modern highway-env differs, and this task overrides each difference:
- 14 bays per row          -> ``PaperParkingEnv`` builds 15 (``_create_road(spots=15)``);
- walls around the lot     -> ``add_walls: False``;
- a collision term (-5)    -> ``collision_reward: 0`` (nothing to hit anyway);
- ``duration`` in seconds  -> 20 s at 5 Hz = 100 decisions (the default 100 s would be 500).

Observation: ego and goal features x, y, vx, vy, cos h, sin h, scaled by 100, 100, 5, 5, 1, 1,
flattened into one 12-vector ``[ego, goal]`` as the authors did.
Basic reward: ``-sqrt(sum_i w_i |ego_i - goal_i|)``, w = (1, 0.3, 0, 0, 0.02, 0.02); success
when it exceeds -0.12 (highway-env's threshold), which also ends the episode.
Add-on: -1 on each step where the car's 5 m x 2 m outline intersects either of two
8 m x 0.1 m strips 2 m to each side of the goal bay's centre (the bay's side lines).
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from rqcli.tasks.base import Metric, Task

WEIGHTS = np.array([1.0, 0.3, 0.0, 0.0, 0.02, 0.02])
SUCCESS_THRESHOLD = 0.12
CONFIG = {
    "observation": {
        "type": "KinematicsGoal",
        "features": ["x", "y", "vx", "vy", "cos_h", "sin_h"],
        "scales": [100, 100, 5, 5, 1, 1],
        "normalize": False,
    },
    "action": {"type": "ContinuousAction"},
    "reward_weights": WEIGHTS.tolist(),
    "success_goal_reward": SUCCESS_THRESHOLD,
    "collision_reward": 0,
    "steering_range": float(np.deg2rad(45)),
    "simulation_frequency": 15,
    "policy_frequency": 5,
    "duration": 20,  # seconds at 5 Hz = 100 decisions
    "controlled_vehicles": 1,
    "vehicles_count": 0,
    "add_walls": False,
}
BAYS_PER_ROW = 15
CAR_LENGTH, CAR_WIDTH = 5.0, 2.0
LINE_LENGTH, LINE_WIDTH, LINE_OFFSET = 8.0, 0.1, 2.0


@functools.cache  # one class for every env made: a snapshot restores only into its own class
def _paper_parking_class():
    from highway_env.envs.common.observation import KinematicsGoalObservation
    from highway_env.envs.parking_env import ParkingEnv

    class GoalObservation(KinematicsGoalObservation):
        """highway-env's goal observation without its per-call pandas DataFrames (~90 % of a
        parking step, observed 4 times per step): the same features / scales, in numpy."""

        def observe(self):
            vehicle = self.observer_vehicle
            if not vehicle:
                return super().observe()
            ego, goal = vehicle.to_dict(), vehicle.goal.to_dict()
            obs = np.array([ego[f] for f in self.features], dtype=np.float64) / self.scales
            desired = np.array([goal[f] for f in self.features], dtype=np.float64) / self.scales
            return {"observation": obs, "achieved_goal": obs.copy(), "desired_goal": desired}

    class PaperParkingEnv(ParkingEnv):
        """highway-env's ParkingEnv with the paper's 15 bays per row and a numpy observation."""

        def _create_road(self, spots: int = BAYS_PER_ROW) -> None:
            super()._create_road(spots=BAYS_PER_ROW)

        def define_spaces(self) -> None:
            super().define_spaces()
            for name, config in (
                ("observation_type", self.config["observation"]),
                ("observation_type_parking", self.PARKING_OBS["observation"]),
            ):
                if getattr(self, name).__class__ is KinematicsGoalObservation:
                    setattr(self, name, GoalObservation(self, **config))

    return PaperParkingEnv


class FlattenGoal(gym.ObservationWrapper):
    """Dict(observation, achieved_goal, desired_goal) -> Box(12) = [ego features, goal features]."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(12,), dtype=np.float64)

    def observation(self, obs):
        return np.concatenate([obs["observation"], obs["desired_goal"]]).astype(np.float64)


def make_parking(render_mode=None) -> gym.Env:
    env = _paper_parking_class()(config=dict(CONFIG), render_mode=render_mode)
    env = gym.wrappers.TimeLimit(env, max_episode_steps=100)
    return FlattenGoal(env)


def rectangle_corners(center, heading: float, length: float, width: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    along, across = np.array([c, s]) * length / 2, np.array([-s, c]) * width / 2
    center = np.asarray(center, dtype=float)
    return np.array(
        [
            center + along + across,
            center + along - across,
            center - along - across,
            center - along + across,
        ]
    )


def rectangles_intersect(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals given by their 4 corners."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def bay_lines(goal_position, goal_heading: float) -> list[np.ndarray]:
    """The two side lines of the goal bay: 8 m x 0.1 m strips, 2 m each side of its centre."""
    lateral = np.array([-np.sin(goal_heading), np.cos(goal_heading)])
    return [
        rectangle_corners(
            np.asarray(goal_position) + side * LINE_OFFSET * lateral,
            goal_heading,
            LINE_LENGTH,
            LINE_WIDTH,
        )
        for side in (-1.0, 1.0)
    ]


def touches_bay_lines(car_position, car_heading, goal_position, goal_heading) -> bool:
    car = rectangle_corners(car_position, car_heading, CAR_LENGTH, CAR_WIDTH)
    return any(rectangles_intersect(car, line) for line in bay_lines(goal_position, goal_heading))


def basic_from_obs(obs: np.ndarray) -> float:
    # r = -sqrt(w^T |s - s_g|) on the scaled features (highway-env's p = 0.5 goal reward)
    obs = np.asarray(obs, dtype=np.float64)
    return -float(np.sqrt(WEIGHTS @ np.abs(obs[:6] - obs[6:12])))


def _features(env, obs, action, next_obs, env_reward, info):
    vehicle = env.vehicle
    goal = vehicle.goal
    violation = touches_bay_lines(vehicle.position, vehicle.heading, goal.position, goal.heading)
    distance = basic_from_obs(next_obs)
    return {
        "goal_reward": distance,
        "success": float(distance > -SUCCESS_THRESHOLD),
        "violation": float(violation),
        "speed": float(vehicle.speed),
    }


PARKING = Task(
    name="parking",
    env_id="parking-v0 (paper config: 15 bays/row, no walls, 100 decisions)",
    description="Park in the goal bay within 100 decisions; add-on: never touch the bay's side lines.",
    make_env=make_parking,
    features=_features,
    basic=lambda f, env_reward: f["goal_reward"],
    basic_text="-sqrt(w^T |s - s_g|)",
    max_episode_steps=100,
    metrics=(
        Metric("no_violation", "violation", "none", "1 if the car never touched the bay lines"),
        Metric("violations", "violation", "sum", "steps touching the bay lines"),
    ),
    success=lambda term, trunc, length, f, info: bool(f.get("success", 0.0) > 0),
    success_text="goal reward > -0.12 within 100 decisions",
    default_addon="parking_bay_lines.py",
    addon_text="-1 per step touching the bay lines",
    feature_names=("goal_reward", "success", "violation", "speed"),
    terminates_at="goal",
    config=CONFIG,
    family="highway",
)
