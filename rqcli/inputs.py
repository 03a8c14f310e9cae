"""What a user names, resolved once at the edge: the task of a run, the add-on to score with.

Commands get paths and names; everything below them takes objects (Task, AddOn, prior).
These helpers read a run directory's ``config.yaml`` (YAML, never a pickle) to fill in what
the user left out.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from rqcli.addons import AddOn, load_addon
from rqcli.errors import RQError
from rqcli.tasks import Task, get_task


def run_config(model_path: str | Path) -> dict:
    """The ``config.yaml`` beside a model zip ({} when there is none or it is unreadable)."""
    cfg = Path(model_path).parent / "config.yaml"
    if not cfg.is_file():
        return {}
    try:
        data = yaml.safe_load(cfg.read_text())
    except (yaml.YAMLError, OSError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def infer_task(prior_path: Path, addon_path: str | Path | None, task: str | None) -> Task:
    """``task`` if given, else the run's (its config.yaml), else the add-on's ``task:``."""
    if task:
        return get_task(task)
    name = run_config(prior_path).get("task")
    if name:
        return get_task(name)
    if addon_path is not None:
        addon = load_addon(addon_path)
        if addon.task:
            return get_task(addon.task)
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
        candidate = run_config(model).get("addon") or task_obj.default_addon_path
        return task_obj, (load_addon(candidate, task_obj) if candidate else None)
    return task_obj, load_addon(addon, task_obj)


def labelled_models(items: list[str]) -> dict[str, str]:
    """``["MODEL.zip", "LABEL=MODEL.zip", ...]`` -> {label: path}; a bare path's label is its run dir."""
    labelled: dict[str, str] = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = Path(item).parent.name or Path(item).stem, item
        if not Path(path).exists():
            raise RQError(f"model file not found: {path}")
        labelled[label] = path
    return labelled
