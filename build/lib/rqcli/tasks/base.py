"""What a task is: env factory, basic reward r, default add-on, per-episode metrics, success.

A task computes, after every env step, a dict of named **features** of the transition
(e.g. ``x``, ``theta`` for CartPole, ``lane_index`` for Highway). The basic reward, the
metrics and YAML add-on expressions are all functions of those features, so a feature is
computed once per step and every consumer sees the same number.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


def _shipped_dir(checkout: str, installed: str) -> Path:
    """A shipped folder: ``rqcli/<installed>/`` in an installed wheel (package data mapped from
    the checkout's top-level ``<checkout>/``, see pyproject.toml), else the checkout's own."""
    package = Path(__file__).resolve().parents[1]
    inside = package / installed
    return inside if inside.is_dir() else package.parent / checkout


REWARDS_DIR = _shipped_dir("rewards", "rewards")  # the shipped add-ons
PRIORS_DIR = _shipped_dir("priors", "shipped_priors")  # the shipped priors, TASK/ALGO.zip

# features(env_unwrapped, obs, action, next_obs, env_reward, info) -> {name: value}
FeatureFn = Callable[[Any, Any, Any, Any, float, dict], dict[str, float]]


@dataclass(frozen=True)
class Metric:
    """A per-episode metric: a per-step feature reduced over the episode.

    ``reduce`` is one of ``mean`` (average over steps), ``sum`` (count/total over steps) or
    ``none`` (1.0 when the feature was never non-zero in the episode, e.g. no violation).
    """

    name: str
    feature: str
    reduce: str = "mean"
    description: str = ""

    def __post_init__(self) -> None:
        if self.reduce not in {"mean", "sum", "none"}:
            raise ValueError(f"unknown reduce {self.reduce!r}")


@dataclass(frozen=True)
class Task:
    name: str
    env_id: str
    description: str
    make_env: Callable[..., gym.Env]
    features: FeatureFn
    basic: Callable[[dict[str, float], float], float]
    basic_text: str
    max_episode_steps: int
    metrics: tuple[Metric, ...] = ()
    # success(terminated, truncated, length, last_features, last_info) -> bool | None
    success: Callable[[bool, bool, int, dict, dict], bool | None] | None = None
    success_text: str = ""
    default_addon: str | None = None  # file name in rewards/
    addon_text: str = ""
    feature_names: tuple[str, ...] = ()
    config: dict = field(default_factory=dict)
    family: str = "classic"
    # What ends an episode before the time limit: "failure" (CartPole falls, a crash) or
    # "goal" (MountainCar and parking end on success). Imitation uses it (GAIL's reward sign).
    terminates_at: str = "failure"

    def make(self, render_mode: str | None = None) -> gym.Env:
        """A fresh env with the task's configuration (no reward wrapper)."""
        return self.make_env(render_mode=render_mode)

    @property
    def default_addon_path(self) -> Path | None:
        return REWARDS_DIR / self.default_addon if self.default_addon else None

    def spaces(self) -> tuple[gym.Space, gym.Space]:
        env = self.make()
        try:
            return env.observation_space, env.action_space
        finally:
            env.close()

    def summary(self) -> dict[str, Any]:
        obs_space, act_space = self.spaces()
        return {
            "task": self.name,
            "env_id": self.env_id,
            "action_space": _space_text(act_space),
            "observation_space": _space_text(obs_space),
            "basic_reward": self.basic_text,
            "default_addon": self.addon_text or "-",
            "metrics": [m.name for m in self.metrics],
            "addon_features": list(self.feature_names),  # the names a YAML add-on may use
            "success": self.success_text or "-",
            "max_episode_steps": self.max_episode_steps,
        }


def _space_text(space: gym.Space) -> str:
    if isinstance(space, gym.spaces.Discrete):
        return f"Discrete({space.n})"
    if isinstance(space, gym.spaces.Box):
        return f"Box{tuple(space.shape)}"
    return type(space).__name__


def scalar(x: Any) -> float:
    return float(np.asarray(x, dtype=np.float64).reshape(-1)[0])
