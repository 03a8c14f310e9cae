"""What a user names, resolved once at the edge: the task of a run, the add-on to score with.

Commands get paths and names; everything below them takes objects (Task, AddOn, prior).
These helpers read a run directory's ``config.yaml`` (YAML, never a pickle) to fill in what
the user left out.
"""

from __future__ import annotations

import re
from pathlib import Path

from rqcli.addons import AddOn, load_addon, load_recorded_addon
from rqcli.errors import RQError
from rqcli.safe_read import load_yaml_file
from rqcli.sources import ModelSource, resolve_source
from rqcli.tasks import TASKS, Task, get_task


def _config_path(model_path: str | Path) -> Path:
    p = Path(model_path)
    return (p if p.is_dir() else p.parent) / "config.yaml"


def run_config(model_path: str | Path) -> dict:
    """The rq ``config.yaml`` of a model's run ({} when there is none)."""
    cfg = _config_path(model_path)
    if not cfg.exists():
        return {}
    data = load_yaml_file(cfg, "run config")
    return data if isinstance(data, dict) else {}


def _base_id(env_id: str) -> str:
    """``Hopper-v3`` -> ``hopper`` (the id without its version, lower case)."""
    return re.sub(r"-v\d+$", "", env_id.split(":")[-1]).lower()


def task_for_env_id(env_id: str, recorded_in: str = "the run's args.yml") -> Task:
    """The rq task an env id was trained on: the task with that id, else the task of the same
    env at another version (rl_zoo3's gym ``Hopper-v3`` -> ``hopper``, Hopper-v5), else the id
    itself as a generic gymnasium task."""
    for task in TASKS.values():
        if task.env_id == env_id:
            return task
    same = [t for t in TASKS.values() if _base_id(t.env_id) == _base_id(env_id)]
    if len(same) == 1:
        return same[0]
    return get_task(env_id, recorded_in=recorded_in)


def recorded_task(source: ModelSource) -> Task | None:
    """The task a run recorded (rq's config.yaml ``task``, rl_zoo3's args.yml ``env``)."""
    if source.task:
        return get_task(source.task, recorded_in=f"{source.run_dir or source.zip} (its config)")
    if source.layout == "rl_zoo3" and source.env_id:
        return task_for_env_id(source.env_id, f"{source.run_dir or source.zip} (its args.yml)")
    return None


def infer_task(prior_path: Path, addon_path: str | Path | None, task: str | None) -> Task:
    """``task`` if given (checked against the run's), else the run's, else the add-on's ``task:``."""
    source = resolve_source(prior_path) if Path(prior_path).exists() else None
    recorded = recorded_task(source) if source is not None else None
    if task:
        given = get_task(task)
        if recorded is not None and source.layout == "rl_zoo3" and given.name != recorded.name:
            raise RQError(
                f"{source.zip} was trained on {source.env_id} (its args.yml), but --task is "
                f"{given.name} ({given.env_id}); pass --task {recorded.name} or another model"
            )
        return given
    if recorded is not None:
        return recorded
    if addon_path is not None:
        addon = load_addon(addon_path)
        if addon.task:
            return get_task(addon.task, recorded_in=f"add-on {addon.path}")
    raise RQError("cannot tell the task: pass --task T (or --env ID)")


def resolve_eval_target(
    model: str | Path, task: str | Task | None, addon: str | Path | AddOn | None
) -> tuple[Task, AddOn | None]:
    """The task and add-on to score a model with: as given, else the run's, else the task's default."""
    if not Path(model).exists():
        raise RQError(f"model file not found: {model}")
    if isinstance(task, Task):
        task_obj = task
    else:
        hint = addon.path if isinstance(addon, AddOn) else addon
        task_obj = infer_task(Path(model), hint, task)
    if isinstance(addon, AddOn):
        return task_obj, addon
    if addon is None:
        recorded = run_config(model).get("addon")
        if recorded:
            return task_obj, load_recorded_addon(recorded, task_obj, f"{_config_path(model)}")
        candidate = task_obj.default_addon_path
        return task_obj, (load_addon(candidate, task_obj) if candidate else None)
    return task_obj, load_addon(addon, task_obj)


def labelled_models(items: list[str]) -> dict[str, str]:
    """``["MODEL.zip", "LABEL=MODEL.zip", ...]`` -> {label: path}; a bare path's label is its run dir."""
    labelled: dict[str, str] = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = Path(item).parent.name or Path(item).stem, item
        elif not label.strip() or not path:
            raise RQError(f"'{item}': give LABEL=MODEL.zip with both parts, or the bare path")
        if label in labelled:
            raise RQError(f"two models are labelled '{label}'; give them distinct LABEL=MODEL")
        if not Path(path).exists():
            raise RQError(f"model file not found: {path}")
        labelled[label] = path
    return labelled


def prior_run_hyperparams(source: ModelSource) -> tuple[str | None, dict]:
    """(algo, hyperparameters) of an rq prior run; rl_zoo3 runs and bare zips give (None, {})."""
    if source.layout != "rq":
        return None, {}
    cfg = run_config(source.zip)
    hp = cfg.get("hyperparams") or cfg.get("generator_hyperparams") or {}
    return cfg.get("algo"), dict(hp)
