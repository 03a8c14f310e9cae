"""The inputs of a comparison, checked and loaded once, before any training.

:func:`check_inputs` checks the counts and names; :func:`load_inputs` loads the task, the
add-on and the prior (the objects every unit then gets); :func:`mcts_settings` resolves the
planner's settings, omega' included (a number, ``auto`` or ``prior``:
:func:`rqcli.omega.resolve_omega_prime`), into the dict results.json records and the
:class:`~rqcli.planning.settings.PlanSettings` the planner takes.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from rqcli.checks import check_count, check_seed, check_unique, is_int, split_list
from rqcli.comparison.methods import MCTS_DEFAULTS, MCTS_KEYS, METHODS
from rqcli.errors import RQError

if TYPE_CHECKING:
    from rqcli.addons import AddOn
    from rqcli.planning.settings import PlanSettings
    from rqcli.priors import PriorPolicy
    from rqcli.tasks import Task


# ---- names and counts ----------------------------------------------------------------------
def _check_methods(methods: Iterable[str]) -> list[str]:
    """Known methods, each once (a comma-separated string is split)."""
    methods = split_list(methods, "--methods") if isinstance(methods, str) else list(methods)
    check_unique(methods, "--methods")
    out: list[str] = []
    for m in methods:
        if m not in METHODS:
            raise RQError(f"unknown method '{m}'; choose from {', '.join(METHODS)}")
        if m not in out:
            out.append(m)
    if not out:
        raise RQError(f"no methods to compare; choose from {', '.join(METHODS)}")
    return out


def _check_seeds(seeds: Iterable[int] | int) -> list[int]:
    """Integer seeds in [0, 2**31 - 1], each once (one int is one seed)."""
    seeds = [seeds] if is_int(seeds) else list(seeds)
    check_unique(seeds, "--seeds")
    out: list[int] = []
    for s in seeds:
        s = check_seed(s, "seeds")
        if s not in out:
            out.append(s)
    if not out:
        raise RQError("give at least one seed")
    return out


def _check_positive_int(value: Any, flag: str) -> int:
    return check_count(value, flag)


def check_inputs(methods, seeds, episodes, mcts_episodes, timesteps, checkpoint_every):
    """(methods, seeds, episodes, mcts_episodes, timesteps) checked; ``1e5`` steps is 100000."""
    from rqcli.training import check_timesteps

    methods = _check_methods(methods)
    seeds = _check_seeds(seeds)
    episodes = _check_positive_int(episodes, "--episodes")
    mcts_episodes = _check_positive_int(mcts_episodes, "--mcts-episodes")
    check_timesteps(timesteps, checkpoint_every)
    if timesteps is not None:
        if isinstance(timesteps, float) and timesteps.is_integer():
            timesteps = int(timesteps)  # 1e5
        timesteps = _check_positive_int(timesteps, "--timesteps")
    return methods, seeds, episodes, mcts_episodes, timesteps


@dataclass(frozen=True)
class Inputs:
    """The task, the prior and the add-on of a comparison, loaded once (``load_inputs``)."""

    task: Task
    prior_path: Path
    prior: PriorPolicy  # its temperature included
    addon: AddOn


def load_inputs(task, prior, addon, prior_temperature, methods: list[str]) -> Inputs:
    """Load the task, the add-on and the prior once: every unit then gets these objects.

    Fails before any training: a missing prior, a task without default add-on, mcts on
    continuous actions, or a prior without log-probabilities on this task."""
    from rqcli.addons import load_addon
    from rqcli.serialization import load_prior
    from rqcli.tasks import Task, get_task

    if task is None:
        raise RQError("pass the task (--task T): a comparison is about one task")
    task_obj = task if isinstance(task, Task) else get_task(task)
    prior_path = Path(prior)
    if not prior_path.is_file():
        raise RQError(f"prior not found: {prior}")
    if addon is None:
        if task_obj.default_addon_path is None:
            raise RQError(f"task '{task_obj.name}' has no default add-on: pass --addon FILE")
        addon = task_obj.default_addon_path
    _, act_space = task_obj.spaces()
    if "mcts" in methods and not isinstance(act_space, gym.spaces.Discrete):
        raise RQError(
            f"method 'mcts' needs discrete actions; task '{task_obj.name}' has a continuous action "
            "space (drop mcts from --methods)"
        )
    addon_obj = load_addon(addon, task_obj)
    prior_obj = load_prior(prior_path, task_obj, temperature=prior_temperature)
    return Inputs(task_obj, prior_path, prior_obj, addon_obj)


def check_mcts_keys(mcts_kwargs: Mapping[str, Any] | None) -> None:
    """Every key of ``mcts_kwargs`` is one the planner knows (:data:`MCTS_KEYS`)."""
    unknown = set(mcts_kwargs or {}) - MCTS_KEYS
    if unknown:
        raise RQError(
            f"unknown MCTS settings {sorted(unknown)}; known: {', '.join(sorted(MCTS_KEYS))}"
        )


def check_out(out: str | os.PathLike, kind: str = "compare") -> Path:
    """``out`` as a Path: new, empty, or this kind's own earlier output (its finished units are
    reused); anything else is refused (:func:`rqcli.run_dirs.check_new_output`). Nothing is
    created yet."""
    from rqcli.run_dirs import check_new_output

    return check_new_output(out, f"rq {kind}", kind=kind)


def out_dir(out: str | os.PathLike, kind: str = "compare") -> Path:
    """``out`` as a Path, checked by :func:`check_out`, marked as ``kind``'s, with ``out/runs``."""
    from rqcli.run_dirs import mark_output

    out = check_out(out, kind)
    mark_output(out, kind)
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RQError(f"cannot create {out / 'runs'}: {exc.strerror or exc}") from None
    return out


# ---- the planner's settings ----------------------------------------------------------------
def mcts_settings(
    inputs: Inputs, mcts_kwargs, hp, omega_prime, alpha_hat, n_episodes: int
) -> tuple[dict[str, Any], PlanSettings]:
    """(the settings results.json records, the PlanSettings plan_episodes gets).

    omega' and alpha_hat: ``mcts_kwargs``' own, else the comparison's, else the residual
    method's hyperparameters; omega' may be a number, ``auto`` or ``prior``
    (:func:`rqcli.omega.resolve_omega_prime`), alpha_hat must be a number (discrete actions).
    """
    from rqcli.config import resolve_hyperparams
    from rqcli.omega import parse_alpha_hat, resolve_omega_prime

    kwargs = dict(mcts_kwargs or {})  # keys checked by check_mcts_keys()
    residual = resolve_hyperparams("residual", inputs.task.name, None, hp)
    w = kwargs.pop(
        "omega_prime", omega_prime if omega_prime is not None else residual.get("omega_prime", 1.0)
    )
    a = kwargs.pop(
        "alpha_hat", alpha_hat if alpha_hat is not None else residual.get("alpha_hat", 1.0)
    )
    a = parse_alpha_hat(a, discrete=True)
    w = resolve_omega_prime(w, inputs.prior, inputs.task, inputs.addon, a, seed=0).omega_prime
    settings = {
        **MCTS_DEFAULTS,
        "max_steps": None,
        **kwargs,
        "omega_prime": float(w),
        "alpha_hat": a,
        "episodes": int(n_episodes),
    }
    for key in ("iterations", "horizon"):
        _check_positive_int(settings[key], f"MCTS {key}")
    if settings["max_steps"] is not None:
        _check_positive_int(settings["max_steps"], "MCTS max_steps")
    return settings, plan_settings(settings)


def plan_settings(s: Mapping[str, Any]) -> PlanSettings:
    """``mcts_kwargs``-style settings -> PlanSettings (``naive=True`` is strategy ``replay``)."""
    from rqcli.planning.settings import PlanSettings

    gamma = s.get("gamma")
    return PlanSettings(
        iterations=int(s["iterations"]),
        horizon=int(s["horizon"]),
        omega_prime=s["omega_prime"],
        alpha_hat=s["alpha_hat"],
        epsilon=_number(s["epsilon"], "MCTS epsilon"),
        gamma=None if gamma is None else _number(gamma, "MCTS gamma"),
        tree_policy_uses_prior=bool(s.get("tree_policy_uses_prior", True)),
        strategy="replay" if s.get("naive", False) else "snapshot",
        max_steps=None if s.get("max_steps") is None else int(s["max_steps"]),
        rollout_observations=s.get("rollout_observations", True),
        workers=_int_or_as_is(s.get("workers", 1)),
    )


def _number(value: Any, name: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise RQError(f"{name} must be a number, got {value!r}") from None


def _int_or_as_is(value: Any) -> Any:
    """numpy integers as int; anything else unchanged, for PlanSettings to check."""
    return int(value) if is_int(value) else value
