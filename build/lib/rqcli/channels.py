"""Reward channels: one wrapper computes basic r, add-on r_R and total = omega * r + r_R.

At every step the wrapper computes the task's features, then

    basic = r(features)            (what the prior was trained for)
    addon = r_R(obs, a, obs', info) (the loaded add-on; 0 without one)
    total = omega * basic + addon  (what "RL full" optimizes)

puts all three in ``info["rq"]`` and returns the channel the caller asked for. It also
accumulates episode sums of every channel and the task's metrics, and at the end of an
episode puts them in ``info["rq_episode"]``. Place SB3's ``Monitor`` *outside* this wrapper
(``make_env`` does), so the monitored return is the returned channel, and log the other
channels from ``info["rq_episode"]``. Observations and actions pass through untouched.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym

from rqcli.addons import AddOn, load_addon
from rqcli.errors import RQError
from rqcli.resume_state import EpisodeLog
from rqcli.tasks import Task, get_task

CHANNELS = ("basic", "addon", "total")


class RewardChannels(gym.Wrapper, gym.utils.RecordConstructorArgs):
    def __init__(
        self,
        env: gym.Env,
        task: Task | str,
        addon: AddOn | str | None = None,
        channel: str = "basic",
        omega: float = 1.0,
        addon_offset: float = 0.0,
    ):
        # Task and add-on may be given by name / path, so gymnasium can re-create the wrapper
        # from its spec (the env checker does).
        task = get_task(task) if isinstance(task, str) else task
        addon = load_addon(addon, task) if isinstance(addon, str) else addon
        gym.utils.RecordConstructorArgs.__init__(
            self,
            task=task.name,
            addon=str(addon.path) if addon else None,
            channel=channel,
            omega=omega,
            addon_offset=addon_offset,
        )
        gym.Wrapper.__init__(self, env)
        # highway-env builds a new, unseeded action space at every reset, so a seed given to
        # env.action_space was lost at the next reset; the wrapper keeps its own copy (equal
        # to the env's): same seed, same sampled actions, across resets
        self.action_space = copy.deepcopy(env.action_space)
        if channel not in CHANNELS:
            raise RQError(
                f"unknown reward channel '{channel}'; choose one of {', '.join(CHANNELS)}"
            )
        if channel in ("addon", "total") and addon is None:
            raise RQError(f"the '{channel}' channel needs an add-on reward (--addon FILE)")
        self.task, self.addon, self.channel, self.omega = task, addon, channel, float(omega)
        # r_R + c is what the "addon" channel returns for training; info, sums and metrics keep
        # the add-on itself (docs/method.md, "The termination offset")
        self.addon_offset = float(addon_offset)
        self._obs: Any = None
        self._reset_episode()

    def _reset_episode(self) -> None:
        self._sums = dict.fromkeys(CHANNELS, 0.0)
        self._metric_acc = {m.name: 0.0 for m in self.task.metrics}
        self._length = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        self._reset_episode()
        return obs, info

    def step(self, action):
        next_obs, env_reward, terminated, truncated, info = self.env.step(action)
        features = self.task.features(
            self.env.unwrapped, self._obs, action, next_obs, env_reward, info
        )
        basic = float(self.task.basic(features, env_reward))
        addon = self.addon(self._obs, action, next_obs, info, features) if self.addon else 0.0
        # total = omega * r + r_R
        total = self.omega * basic + addon
        values = {"basic": basic, "addon": addon, "total": total}
        info["rq"] = values
        info["rq_features"] = features
        for k, v in values.items():
            self._sums[k] += v
        for m in self.task.metrics:
            value = float(features[m.feature])
            if m.reduce == "none":
                self._metric_acc[m.name] = max(self._metric_acc[m.name], float(value != 0.0))
            else:
                self._metric_acc[m.name] += value
        self._length += 1
        self._obs = next_obs
        if terminated or truncated:
            info["rq_episode"] = self.episode_summary(terminated, truncated, features, info)
        reward = values[self.channel]
        if self.channel == "addon":
            reward += self.addon_offset
        return next_obs, reward, terminated, truncated, info

    def episode_summary(
        self, terminated: bool, truncated: bool, features: dict, info: dict
    ) -> dict:
        n = max(self._length, 1)
        out: dict[str, Any] = {
            "basic_return": self._sums["basic"],
            "addon_return": self._sums["addon"],
            "total_return": self._sums["total"],
            "length": self._length,
        }
        for m in self.task.metrics:
            acc = self._metric_acc[m.name]
            out[m.name] = (
                acc / n if m.reduce == "mean" else (1.0 - acc if m.reduce == "none" else acc)
            )
        success = (
            self.task.success(terminated, truncated, self._length, features, info)
            if self.task.success
            else None
        )
        out["success"] = None if success is None else float(bool(success))
        return out


def make_env(
    task: Task,
    addon: AddOn | None = None,
    channel: str = "basic",
    omega: float = 1.0,
    render_mode: str | None = None,
    monitor: bool = True,
    addon_offset: float = 0.0,
) -> gym.Env:
    """task env -> RewardChannels -> Monitor (so Monitor records the returned channel)."""
    env = task.make(render_mode=render_mode)
    env = RewardChannels(env, task, addon, channel=channel, omega=omega, addon_offset=addon_offset)
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    return env


def make_vec_env(
    task: Task,
    addon: AddOn | None = None,
    channel: str = "basic",
    n_envs: int = 1,
    seed: int | None = None,
    omega: float = 1.0,
    subprocess: bool = False,
    addon_offset: float = 0.0,
):
    """An SB3 VecEnv of ``n_envs`` channel-wrapped, monitored envs (seeded seed, seed+1, ...)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    def factory(i: int):
        def _init():
            env = make_env(task, addon, channel=channel, omega=omega, addon_offset=addon_offset)
            env = EpisodeLog(env)  # how its episode began and went: an exact --resume rebuilds it
            if seed is not None:
                env.action_space.seed(seed + i)
            return env

        return _init

    cls = SubprocVecEnv if subprocess and n_envs > 1 else DummyVecEnv
    venv = cls([factory(i) for i in range(n_envs)])
    if seed is not None:
        venv.seed(seed)
    return venv
