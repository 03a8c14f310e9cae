"""The episode runner: whole episodes of a task with a planner choosing every action.

The real env is ``make_env(task, addon, channel="addon", monitor=False)``; episode ``i`` is
reset with ``seed + i`` and the planner with ``reset([seed, i])``. At every decision the
planner gets the real env's snapshot and observation (:class:`rqcli.planning.base.Planner`)
and searches in simulators made the same way as the real env.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.planning.base import Planner, SearchStats
from rqcli.planning.mcts import ResidualMENTS
from rqcli.planning.mppi import MPPISettings, ResidualMPPI
from rqcli.planning.parallel import RootParallelPlanner
from rqcli.planning.settings import PlanSettings
from rqcli.planning.simulators import snapshot
from rqcli.tasks import Task, get_task

__all__ = ["make_planner", "plan_episodes", "prepare", "run_episodes"]

Progress = Callable[[int, int], None]


def make_planner(
    prior: Any,
    n_actions: int | None,
    settings: PlanSettings | MPPISettings,
    make_sim: Callable[[], gym.Env],
    task: Task | None = None,
    addon: AddOn | None = None,
) -> Planner:
    """The planner the settings ask for: residual MPPI for :class:`MPPISettings` (on the
    batch simulator of ``task``, scoring ``addon``); for MCTS root-parallel when
    ``workers > 1``, else one process (with the settings' simulator strategy)."""
    if isinstance(settings, MPPISettings):
        from rqcli.planning.batch_sims import batch_simulator

        sim = batch_simulator(task, addon, make_sim, settings.simulator, settings.threads)
        return ResidualMPPI(prior, settings, sim)
    if settings.workers > 1:
        return RootParallelPlanner(prior, n_actions, settings, make_sim)
    return ResidualMENTS(prior, n_actions, settings, make_sim=make_sim)


def prepare(
    task: Task | str,
    addon: AddOn | str | None,
    episodes: int,
    default_addon: bool = False,
    planner: str = "mcts",
) -> tuple[Task, AddOn, int | None]:
    """The checks of a planning run's inputs -> (task, add-on, number of actions).

    The task must have discrete actions; an add-on is required (the planner plans with r_R
    only): ``default_addon=True`` falls back to the task's default add-on when ``addon`` is
    None. ``episodes`` must be an integer >= 1. The settings check themselves
    (:class:`PlanSettings`).
    """
    task = get_task(task) if isinstance(task, str) else task
    _, act_space = task.spaces()
    if planner not in ("mcts", "mppi"):
        raise RQError(f"unknown --planner {planner!r}; choose mcts (discrete) or mppi (continuous)")
    if planner == "mppi" and not isinstance(act_space, gym.spaces.Box):
        raise RQError(
            f"the MPPI planner needs continuous (Box) actions; task '{task.name}' has "
            f"{type(act_space).__name__} actions: use --planner mcts"
        )
    if planner == "mcts" and not isinstance(act_space, gym.spaces.Discrete):
        raise RQError(
            f"the MCTS planner needs discrete actions; task '{task.name}' has a continuous "
            f"action space: use --planner mppi (residual MPPI), or `rq customize PRIOR.zip "
            f"--addon FILE --task {task.name}` (residual SAC)"
        )
    if addon is None and default_addon and task.default_addon:
        addon = task.default_addon_path
    if addon is None:
        raise RQError("the planner needs an add-on reward (--addon FILE): it plans with r_R only")
    addon = load_addon(addon, task) if not isinstance(addon, AddOn) else addon
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise RQError(f"--episodes must be an integer of at least 1; got {episodes!r}")
    return task, addon, int(act_space.n) if planner == "mcts" else None


def plan_episodes(
    task: Task | str,
    prior: Any,
    addon: AddOn | str,
    episodes: int,
    seed: int,
    settings: PlanSettings | None = None,
    progress: Progress | None = None,
) -> list[dict]:
    """Run ``episodes`` full episodes, the planner choosing every action.

    :param task: a Task or its name (discrete actions)
    :param prior: has ``log_prob_all`` (:class:`rqcli.priors.PriorPolicy`)
    :param addon: an AddOn or its file (required)
    :param episodes: how many; episode ``i`` is reset with ``seed + i``
    :param seed: see above; the planner is reseeded ``[seed, i]`` at every episode
    :param settings: the planner (:class:`PlanSettings`; None: the defaults)
    :param progress: ``progress(episode_index, step)``, called after each real step

    Each record is ``info["rq_episode"]`` of the episode's last step (basic_return,
    addon_return, total_return, length, success, the task's metrics; at ``max_steps`` the
    summary at the cut, as if truncated) plus :meth:`SearchStats.summary` of its decisions
    (``decisions``, ``planning_seconds``, ``decisions_per_second``,
    ``env_steps_per_decision``, ``outside_env_share``).
    """
    task, addon, n_actions = prepare(task, addon, episodes)
    settings = settings if settings is not None else PlanSettings()
    return run_episodes(task, addon, n_actions, prior, episodes, seed, settings, progress)


def run_episodes(
    task: Task,
    addon: AddOn,
    n_actions: int,
    prior: Any,
    episodes: int,
    seed: int,
    settings: PlanSettings,
    progress: Progress | None = None,
) -> list[dict]:
    """:func:`plan_episodes` on inputs :func:`prepare` has checked."""

    def make_sim() -> gym.Env:
        sim = make_env(task, addon, channel="addon", monitor=False)
        sim.reset(seed=int(seed))  # its state is overwritten by restore() at every decision
        return sim

    records = []
    with make_planner(prior, n_actions, settings, make_sim, task, addon) as planner:
        real = make_env(task, addon, channel="addon", monitor=False)
        try:
            for i in range(int(episodes)):
                records.append(_episode(planner, real, int(seed), i, settings.max_steps, progress))
        finally:
            real.close()
    return records


def _episode(
    planner: Planner, real: gym.Env, seed: int, i: int, max_steps: int | None, progress
) -> dict:
    planner.reset([seed, i])
    obs, _ = real.reset(seed=seed + i)
    stats = SearchStats()
    step, record = 0, None
    while record is None:
        t0 = time.perf_counter()
        action = planner.plan(obs, snapshot(real))
        planner.stats.total_time = time.perf_counter() - t0  # the real env's snapshot too
        stats.add(planner.stats)
        obs, _, terminated, truncated, info = real.step(action)
        step += 1
        if progress is not None:
            progress(i, step)
        if "rq_episode" in info:
            record = dict(info["rq_episode"])
        elif max_steps is not None and step >= max_steps:
            channels = real
            while not hasattr(channels, "episode_summary"):
                channels = channels.env
            record = channels.episode_summary(False, True, info["rq_features"], info)
    record.update(stats.summary())
    return record
