"""Task registry: the paper's seven tasks (plus ``highway-fast``) and any gymnasium env.

``get_task("cartpole")`` returns a paper task; ``get_task("Pendulum-v1")`` or
``get_task("my_pkg.envs:MyEnv")`` wraps any env as a task whose basic reward is the env's
own reward, with no default add-on and no metrics beyond the returns.
"""

from __future__ import annotations

import difflib
import importlib

import gymnasium as gym

from rqcli.errors import RQError
from rqcli.tasks.base import Metric, Task
from rqcli.tasks.classic import CARTPOLE, MOUNTAINCAR
from rqcli.tasks.highway import HIGHWAY, HIGHWAY_FAST
from rqcli.tasks.mujoco import ANT, HOPPER, HUMANOID
from rqcli.tasks.parking import PARKING

TASKS: dict[str, Task] = {
    t.name: t
    for t in (CARTPOLE, MOUNTAINCAR, HIGHWAY, HIGHWAY_FAST, PARKING, HOPPER, ANT, HUMANOID)
}

__all__ = ["TASKS", "Metric", "Task", "get_task", "generic_task"]


def _info_success(term, trunc, length, features, info):
    value = info.get("is_success")
    return None if value is None else bool(value)


def generic_task(env_id: str) -> Task:
    """Any registered gymnasium id, or ``module:Class`` of a gymnasium.Env subclass."""
    if ":" in env_id and env_id not in gym.registry:
        module_name, _, cls_name = env_id.partition(":")
        try:
            cls = getattr(importlib.import_module(module_name), cls_name)
        except (ImportError, AttributeError) as exc:
            raise RQError(f"cannot import env '{env_id}': {exc}") from None

        def make(render_mode=None):
            env = cls(render_mode=render_mode) if render_mode else cls()
            return (
                gym.wrappers.TimeLimit(env, 1000) if not hasattr(env, "_max_episode_steps") else env
            )

        max_steps = 1000
    else:
        _import_env_families(env_id)
        if env_id not in gym.registry:
            close = difflib.get_close_matches(env_id, list(TASKS) + list(gym.registry), n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise RQError(
                f"unknown task or env id '{env_id}'{hint}; run `rq envs` for the tasks, or pass a "
                "registered gymnasium id or module:Class"
            )
        spec = gym.registry[env_id]
        max_steps = spec.max_episode_steps or 1000

        def make(render_mode=None):
            return gym.make(env_id, render_mode=render_mode)

    return Task(
        name=env_id,
        env_id=env_id,
        description=f"gymnasium env {env_id}; basic reward = the env's reward",
        make_env=make,
        features=lambda env, obs, action, next_obs, env_reward, info: {},
        basic=lambda f, env_reward: float(env_reward),
        basic_text="env reward",
        max_episode_steps=int(max_steps),
        success=_info_success,
        success_text="info['is_success'] if the env reports it",
        family="generic",
    )


def _import_env_families(env_id: str) -> None:
    lowered = env_id.lower()
    if any(
        k in lowered
        for k in ("highway", "parking", "merge", "roundabout", "intersection", "racetrack")
    ):
        try:
            import highway_env  # noqa: F401
        except ImportError:  # pragma: no cover
            pass


def get_task(name: str, recorded_in: str | None = None) -> Task:
    """A paper task by name, else any gymnasium env id / ``module:Class`` as a generic task.

    ``recorded_in``: the file the name was read from (a run's config.yaml, rl_zoo3's args.yml,
    an add-on's ``task:``). A name read from data resolves only to rq's tasks or an id already
    registered with gymnasium: ``module:Class`` would import and call code named by a file.
    """
    if not isinstance(name, str) or not name:
        where = f" in {recorded_in}" if recorded_in else ""
        raise RQError(f"a task name is required{where}; run `rq envs` to list them")
    if name in TASKS:
        return TASKS[name]
    if name.lower() in TASKS:
        return TASKS[name.lower()]
    if recorded_in is not None:
        _import_env_families(name)
        if ":" in name or name not in gym.registry:
            raise RQError(
                f"{recorded_in} names task '{name}', which is not an rq task or a registered "
                "gymnasium id; rq imports code for a task only when --task names it"
            )
    key = name if ":" in name else None
    if key is None and name in _GENERIC:
        return _GENERIC[name]
    task = generic_task(name)
    if key is None:
        _GENERIC[name] = task  # one Task per id: add-ons compare tasks by their features
    return task


_GENERIC: dict[str, Task] = {}
