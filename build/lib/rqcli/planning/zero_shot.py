"""Zero-shot customization by planning, as one library call: what ``rq plan`` runs.

:func:`plan` checks the inputs, loads the prior, plays the episodes with the planner choosing
every action (:func:`rqcli.planning.episodes.run_episodes`) and summarizes them;
:func:`decision_line` is the summary's speed line. The CLI only parses and prints.
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any

from rqcli.addons import AddOn
from rqcli.checks import check_seed
from rqcli.errors import RQError
from rqcli.planning.episodes import Progress, prepare, run_episodes
from rqcli.planning.mppi import MPPISettings
from rqcli.planning.settings import PlanSettings
from rqcli.tasks import Task

__all__ = ["PLANNING_KEYS", "decision_line", "plan"]

# the per-episode planning figures the summary averages
PLANNING_KEYS = ("decisions_per_second", "env_steps_per_decision", "outside_env_share")


def plan(
    task: Task | str,
    prior: Any,
    addon: AddOn | str | os.PathLike | None = None,
    settings: PlanSettings | MPPISettings | None = None,
    episodes: int = 10,
    seed: int = 0,
    prior_temperature: float | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Play ``episodes`` episodes with a planner choosing every action: residual max-entropy
    MCTS (discrete actions, :class:`PlanSettings`) or residual MPPI (continuous actions,
    :class:`~rqcli.planning.mppi.MPPISettings`).

    :param task: a Task or its name; discrete actions for MCTS, Box actions for MPPI
    :param prior: a prior zip (loaded with :func:`rqcli.serialization.load_prior`) or an
        object with ``log_prob_all`` (used as it is)
    :param addon: an AddOn or its file; None: the task's default add-on (an RQError if it has
        none)
    :param settings: the planner (:class:`PlanSettings` or ``MPPISettings``; None: MCTS's
        defaults). MPPI's ``omega_prime`` ``auto``/``prior`` is resolved here
        (:func:`rqcli.omega.resolve_omega_prime`, with alpha_hat = lambda)
    :param episodes: episode ``i`` is reset with ``seed + i``
    :param seed: see above
    :param prior_temperature: Boltzmann temperature for a plain DQN prior zip
    :param progress: ``progress(episode_index, step)`` after each real step
    :returns: ``{"summary": ..., "episodes": [records]}``: the records of
        :func:`rqcli.planning.episodes.plan_episodes`; the summary of
        :func:`rqcli.evaluation.summarize` plus the means of :data:`PLANNING_KEYS` over the
        episodes and ``planner``, the settings (``gamma`` resolved)
    """
    settings = settings if settings is not None else PlanSettings()
    seed = check_seed(seed)
    kind = "mppi" if isinstance(settings, MPPISettings) else "mcts"
    task_obj, addon_obj, n_actions = prepare(task, addon, episodes, True, planner=kind)
    if isinstance(prior, str | os.PathLike):
        # imported here: loading zips pulls in stable-baselines3 and torch
        from rqcli.serialization import load_prior

        prior_obj = load_prior(prior, task_obj, temperature=prior_temperature)
    elif prior_temperature is not None:
        raise RQError("prior_temperature applies to a prior zip, not to a loaded prior")
    else:
        prior_obj = prior
    if kind == "mppi" and not isinstance(settings.omega_prime, int | float):
        from rqcli.omega import resolve_omega_prime

        scale = resolve_omega_prime(
            settings.omega_prime, prior_obj, task_obj, addon_obj, settings.lam, seed=seed
        )
        settings = replace(settings, omega_prime=scale.omega_prime)
    elif kind == "mppi":
        from rqcli.omega import parse_omega_prime

        parse_omega_prime(settings.omega_prime)
    records = run_episodes(
        task_obj, addon_obj, n_actions, prior_obj, episodes, seed, settings, progress
    )
    from rqcli.evaluation import summarize  # here: rqcli.evaluation imports torch

    summary = summarize(records, task_obj)
    for key in PLANNING_KEYS:
        vals = [r[key] for r in records if r.get(key) is not None]
        summary[key] = float(sum(vals) / len(vals)) if vals else None
    summary["planner"] = {**settings.as_dict(), "gamma": settings.discount(prior_obj)}
    return {"summary": summary, "episodes": records}


def decision_line(summary: dict[str, Any]) -> str:
    """The speed line: "X decisions/s, Y env steps per decision, Z% of planning time outside env steps"."""
    return (
        f"{summary['decisions_per_second']:.3g} decisions/s, "
        f"{summary['env_steps_per_decision']:.0f} env steps per decision, "
        f"{100 * summary['outside_env_share']:.1f}% of planning time outside env steps"
    )
