"""Unobserved steps: step a simulator without building the observation nobody reads.

A step whose observation nobody reads (a planner's rollout or replay step) need not build it. For highway-env, where the Kinematics observation
is ~20-28% of a step, ``step_unobserved`` bypasses ``observation_type.observe()`` for that one
step and returns ``obs = None``; the dynamics, RNG draws, reward channels and ``info`` are
those of a normal step. It is only allowed when nothing downstream reads the observation
(:func:`unobserved_steps_problem`): the task's features must be highway's (they read
``env.vehicle``) and the add-on a YAML expression that names neither ``obs`` nor
``next_obs``. Other families step normally (their observations are cheap; CartPole's
features even read ``next_obs``).

The planner's ``rollout_observations`` setting (:class:`rqcli.planning.settings.PlanSettings`)
picks: True builds every observation; False steps rollouts with :func:`step_unobserved` and
raises an RQError (saying why) where :func:`unobserved_steps_problem` finds it unsafe;
"auto" skips them only where it is safe. The search and its result are the same either way.
"""

from __future__ import annotations

import ast
from typing import Any

import gymnasium as gym

from rqcli.planning.simulators import env_family, wrapper_chain

__all__ = ["step_unobserved", "unobserved_steps_problem"]


def _expression_names(source: str) -> set[str]:
    return {n.id for n in ast.walk(ast.parse(source, mode="eval")) if isinstance(n, ast.Name)}


def unobserved_steps_problem(env: gym.Env) -> str | None:
    """Why :func:`step_unobserved` may not skip ``env``'s observations, or None when it may.

    Skipping is only done for highway-env (elsewhere observations are cheap and
    ``step_unobserved`` steps normally, so the answer is None). For highway-env the
    observation is skipped only when nothing reads it: the reward-channel wrapper's task
    must compute highway's own features (they read ``env.vehicle``, not observations) and
    the add-on must be absent or a YAML expression naming neither ``obs`` nor ``next_obs``
    (a Python add-on may read them, so it is refused).
    """
    from rqcli.channels import RewardChannels

    if env_family(env) != "highway":
        return None
    channels = [w for w in wrapper_chain(env) if isinstance(w, RewardChannels)]
    if not channels:
        return "no RewardChannels wrapper: the add-on reward cannot be checked"
    from rqcli.tasks import highway as highway_tasks

    for w in channels:
        if w.task.features is not highway_tasks._features:
            return f"task '{w.task.name}' computes its own features, which may read observations"
        addon = w.addon
        if addon is None:
            continue
        if addon.kind != "yaml" or not addon.expression:
            return f"add-on '{addon.name}' is Python code, which may read obs / next_obs"
        used = _expression_names(addon.expression) & {"obs", "next_obs"}
        if used:
            return f"add-on '{addon.name}' reads {', '.join(sorted(used))}"
    return None


def _none_observation() -> None:
    return None


def step_unobserved(env: gym.Env, action: Any):
    """``env.step(action)``, without building the observation where that is costly and safe.

    highway-env: ``observation_type.observe()`` is bypassed for this step and the returned
    ``obs`` is None (and the reward-channel wrapper keeps None as its last observation); the
    state, RNG, rewards and info are those of a normal step. Check
    :func:`unobserved_steps_problem` first (the planner does, once per search). Other
    families, and a gymnasium env checker that has not yet checked its first steps, step
    normally.
    """
    if env_family(env) != "highway" or not _checkers_done(env):
        return env.step(action)
    obs_type = env.unwrapped.observation_type
    if "observe" in vars(obs_type):
        return env.step(action)
    obs_type.observe = _none_observation  # shadows the method for this one step
    try:
        return env.step(action)
    finally:
        del obs_type.observe


def _checkers_done(env: gym.Env) -> bool:
    for w in wrapper_chain(env):
        if isinstance(w, gym.wrappers.PassiveEnvChecker) and not (
            w.checked_step and getattr(w, "checked_data_reuse", True)
        ):
            return False
    return True
