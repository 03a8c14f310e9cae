"""MuJoCo tasks of appendix H (v5 envs here; the paper used v3).

Basic reward = the env's own reward (forward x progress, control and health terms).
Add-ons: Hopper ``+ z`` (torso height), Ant and Humanoid ``+ v_y`` (torso y velocity).
Success is not defined by the paper for these; we report "survived to the time limit".
"""

from __future__ import annotations

import gymnasium as gym

from rqcli.tasks.base import Metric, Task


def _features(env, obs, action, next_obs, env_reward, info):
    data = env.data
    # Hopper: qpos = (rootx, rootz, ...); Ant/Humanoid: qpos = (x, y, z, quaternion, ...).
    is_planar = env.unwrapped.spec is not None and env.unwrapped.spec.id.startswith("Hopper")
    z = float(data.qpos[1] if is_planar else data.qpos[2])
    v_x = float(info.get("x_velocity", 0.0))
    v_y = float(info.get("y_velocity", 0.0))
    return {"z": z, "v_x": v_x, "v_y": v_y}


def _maker(env_id: str):
    def make(render_mode=None):
        return gym.make(env_id, render_mode=render_mode)

    return make


def _task(name: str, env_id: str, addon: str, addon_text: str, metric: str) -> Task:
    return Task(
        name=name,
        env_id=env_id,
        description=f"Move forward along x ({env_id}); add-on: {addon_text}.",
        make_env=_maker(env_id),
        features=_features,
        basic=lambda f, env_reward: float(env_reward),
        basic_text="env reward (forward x)",
        max_episode_steps=1000,
        metrics=(Metric(metric, metric, "mean", f"mean {metric} over the episode"),),
        success=lambda term, trunc, length, f, info: not term,
        success_text="not terminated before the time limit",
        default_addon=addon,
        addon_text=addon_text,
        feature_names=("z", "v_x", "v_y"),
        family="mujoco",
    )


HOPPER = _task("hopper", "Hopper-v5", "hopper_height.yaml", "+ z (torso height)", "z")
ANT = _task("ant", "Ant-v5", "ant_y_velocity.yaml", "+ v_y", "v_y")
HUMANOID = _task("humanoid", "Humanoid-v5", "humanoid_y_velocity.py", "+ v_y", "v_y")
