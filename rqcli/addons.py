"""Add-on rewards r_R: loaded from a YAML expression or a Python file, validated every step.

YAML (evaluated by :mod:`rqcli.safe_expr`, never ``eval``)::

    name: cartpole_center
    task: cartpole
    description: keep the cart near the centre of the track
    expression: -abs(x) / 2.4

The expression sees ``obs``, ``action``, ``next_obs``, ``info`` and the task's features
(``rq envs`` lists them; e.g. ``x``, ``theta``, ``force``, ``lane_index``, ``lanes``, ``z``, ``v_y``).

Python: a file defining ``addon_reward(obs, action, next_obs, info) -> float``; ``info``
holds the env's info plus the task's features. Optional module constants ``TASK``, ``NAME``,
``DESCRIPTION``. Loading a Python add-on runs its code: only load files you trust.
"""

from __future__ import annotations

import importlib.util
import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rqcli.errors import RQError
from rqcli.safe_expr import SafeExpression
from rqcli.tasks import Task, get_task
from rqcli.tasks.base import REWARDS_DIR

BASE_NAMES = ("obs", "action", "next_obs", "info")


class AddonError(RQError):
    pass


@dataclass
class AddOn:
    """A loaded add-on reward. Call it with one transition; it returns a finite float."""

    name: str
    path: Path
    kind: str  # "yaml" | "python"
    task: str | None
    description: str
    _fn: Callable[[Any, Any, Any, dict, dict], Any]
    expression: str | None = None

    def __call__(self, obs, action, next_obs, info: dict, features: dict) -> float:
        # the add-on sees read-only copies: it cannot change what the agent observes
        args = (frozen(obs), frozen(action), frozen(next_obs), frozen(info), frozen(features))
        try:
            value = self._fn(*args)
        except RQError as exc:
            text = str(exc)
            if str(self.path) in text:
                raise
            raise AddonError(f"add-on {self.path}: {text}") from None
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - user code: report, don't crash or exit
            raise AddonError(f"add-on {self.path} raised {type(exc).__name__}: {exc}") from None
        return _check_value(value, self.path)

    def columns_value(self, obs, action, next_obs, features: dict) -> Any:
        """The add-on on many transitions at once, as columns (``obs[0]`` = the first component
        of every row; features are arrays): read-only copies, no value check. Batched callers
        compare it with per-row :meth:`__call__` values before trusting it."""
        return self._fn(frozen(obs), frozen(action), frozen(next_obs), {}, frozen(features))

    def describe(self) -> str:
        return self.expression if self.expression else f"{self.path.name}:addon_reward"


_PLAIN = frozenset({float, int, bool, str, type(None), np.float64, np.float32, np.bool_, np.int64})


def frozen(value: Any, depth: int = 3) -> Any:
    """A read-only copy of arrays (also inside dicts, lists and tuples); other values as they are.
    A dict of plain values is passed as it is: a Python add-on gets a new merged dict."""
    if isinstance(value, np.ndarray):
        out = np.array(value, copy=True)
        out.flags.writeable = False
        return out
    if depth > 0 and isinstance(value, dict):
        if all(type(v) in _PLAIN for v in value.values()):
            return value
        return {k: frozen(v, depth - 1) for k, v in value.items()}
    if depth > 0 and type(value) in (list, tuple):
        return type(value)(frozen(v, depth - 1) for v in value)
    return value


def _check_value(value: Any, path: Path) -> float:
    def refuse() -> AddonError:
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        return AddonError(
            f"add-on {path} returned {shown} ({type(value).__name__}); it must return one finite number"
        )

    if isinstance(value, str | bytes):
        raise refuse()  # "3" is text, not a number: never converted
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise refuse() from None
    if arr.dtype.kind == "O" and arr.size == 1 and isinstance(arr.reshape(-1)[0], numbers.Real):
        arr = arr.astype(np.float64)  # e.g. a Fraction or a Decimal-like Real
    if arr.dtype.kind not in "biuf":
        raise refuse()
    arr = arr.astype(np.float64)
    if arr.size != 1:
        raise AddonError(
            f"add-on {path} returned a value of shape {arr.shape}; it must return one number per step"
        )
    out = float(arr.reshape(()))
    if not math.isfinite(out):
        raise AddonError(f"add-on {path} returned {out}; add-on rewards must be finite")
    return out


ADDON_SUFFIXES = (".yaml", ".yml", ".py")  # the order a bare name is looked up in


def shipped_addons() -> list[str]:
    """Names of the add-ons shipped in ``rewards/`` (each may exist as .yaml and .py)."""
    return sorted({p.stem for p in REWARDS_DIR.glob("*") if p.suffix in ADDON_SUFFIXES})


def _resolve_path(path: str | Path) -> Path:
    """A file path as given; else a bare name in the shipped ``rewards/``: ``cartpole_center``
    (tried as .yaml, .yml, then .py) or ``cartpole_center.py``."""
    p = Path(path)
    if p.exists():
        if not p.is_file():
            raise AddonError(f"add-on path is not a file: {path}")
        return p
    if p.parent == Path("."):
        names = [p.name + s for s in ADDON_SUFFIXES] if p.suffix == "" else [p.name]
        for name in names:
            if (REWARDS_DIR / name).is_file():
                return REWARDS_DIR / name
    raise AddonError(
        f"add-on file not found: {path}; give a .yaml/.py path or a shipped add-on name "
        f"({', '.join(shipped_addons())})"
    )


def load_addon(path: str | Path, task: Task | str | None = None) -> AddOn:
    """Load an add-on reward from ``.yaml``/``.yml`` or ``.py``; ``task`` checks names/compatibility."""
    p = _resolve_path(path)
    task_obj = get_task(task) if isinstance(task, str) else task
    suffix = p.suffix.lower()
    if suffix in (".yaml", ".yml"):
        return _load_yaml(p, task_obj)
    if suffix == ".py":
        return _load_python(p, task_obj)
    raise AddonError(f"add-on {p} must be a .yaml/.yml expression or a .py file")


def _check_task(p: Path, declared: str | None, task: Task | None) -> Task | None:
    if declared is not None and not isinstance(declared, str):
        raise AddonError(f"add-on {p}: 'task' must be a task name or env id")
    if task is None:
        return get_task(declared) if declared else None
    # compatible when the declared task computes the same features (e.g. highway / highway-fast)
    if declared and get_task(declared).features is not task.features:
        raise AddonError(
            f"add-on {p} is written for task '{declared}', not '{task.name}'; pick the matching add-on or task"
        )
    return task


def _load_yaml(p: Path, task: Task | None) -> AddOn:
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise AddonError(f"malformed YAML in {p}{where}: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(data, dict):
        raise AddonError(f"add-on {p} must be a YAML mapping with 'name' and 'expression'")
    unknown = set(data) - {"name", "task", "env", "expression", "description"}
    if unknown:
        raise AddonError(
            f"add-on {p}: unknown keys {sorted(unknown)}; allowed: name, task, expression, description"
        )
    if "expression" not in data:
        raise AddonError(f"add-on {p} has no 'expression'; e.g. expression: -abs(x) / 2.4")
    expression = data["expression"]
    if isinstance(expression, int | float):
        expression = str(expression)
    if not isinstance(expression, str):
        raise AddonError(f"add-on {p}: 'expression' must be a string")
    task = _check_task(p, data.get("task") or data.get("env"), task)
    names = set(BASE_NAMES) | set(task.feature_names if task else ())
    try:
        expr = SafeExpression(expression, names)
    except RQError as exc:
        raise AddonError(f"add-on {p}: {exc}") from None

    def fn(obs, action, next_obs, info, features):
        variables = {"obs": obs, "action": action, "next_obs": next_obs, "info": info}
        try:
            return expr({**variables, **features})
        except RQError as exc:
            raise AddonError(f"add-on {p}: {exc}") from None

    return AddOn(
        name=str(data.get("name") or p.stem),
        path=p,
        kind="yaml",
        task=task.name if task else None,
        description=str(data.get("description") or ""),
        _fn=fn,
        expression=expr.source,
    )


def _load_python(p: Path, task: Task | None) -> AddOn:
    spec = importlib.util.spec_from_file_location(f"rq_addon_{p.stem}", p)
    if spec is None or spec.loader is None:
        raise AddonError(f"cannot load Python add-on {p}")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)  # runs user code by design (see the README)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - an exit() must not end the command
        raise AddonError(f"importing add-on {p} failed: {type(exc).__name__}: {exc}") from None
    func = getattr(module, "addon_reward", None)
    if not callable(func):
        raise AddonError(
            f"add-on {p} must define addon_reward(obs, action, next_obs, info) -> float"
        )
    task = _check_task(p, getattr(module, "TASK", None), task)

    def fn(obs, action, next_obs, info, features):
        try:
            return func(obs, action, next_obs, {**info, **features})
        except RQError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise AddonError(f"add-on {p} raised {type(exc).__name__}: {exc}") from None

    return AddOn(
        name=str(getattr(module, "NAME", p.stem)),
        path=p,
        kind="python",
        task=task.name if task else None,
        description=str(
            getattr(
                module,
                "DESCRIPTION",
                (module.__doc__ or "").strip().splitlines()[0] if module.__doc__ else "",
            )
        ),
        _fn=fn,
    )
