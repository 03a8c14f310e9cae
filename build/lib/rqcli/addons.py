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

import contextlib
import importlib.util
import math
import numbers
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.errors import RQError
from rqcli.safe_expr import SafeExpression
from rqcli.safe_read import load_yaml_text, read_text
from rqcli.tasks import Task, get_task
from rqcli.tasks.base import REWARDS_DIR

BASE_NAMES = ("obs", "action", "next_obs", "info")
MAX_ADDON_BYTES = 1024 * 1024
# wall-clock budget of one call of a Python add-on (and 10x that for importing it)
PY_CALL_BUDGET_S = float(os.environ.get("RQ_PY_ADDON_BUDGET_S", "5"))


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
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - user code: report, don't crash or exit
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
    try:  # user objects: __array__ / __float__ may raise anything, 10**400 overflows a float
        arr = np.asarray(value)
        if arr.dtype.kind == "O" and arr.size == 1 and isinstance(arr.reshape(-1)[0], numbers.Real):
            arr = arr.astype(np.float64)  # e.g. a Fraction or a Decimal-like Real
        if arr.dtype.kind not in "biuf":
            raise refuse()
        arr = arr.astype(np.float64)
    except AddonError:
        raise
    except Exception:  # noqa: BLE001
        raise refuse() from None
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


def load_recorded_addon(
    path: Any, task: Task | str | None, recorded_in: str, given: str | Path | None = None
) -> AddOn:
    """The add-on a run recorded (its config.yaml's ``addon``), loaded only if it is a YAML
    expression: a Python add-on runs code, so it runs only when the user names it (``given``,
    from ``--addon``, is loaded as it is)."""
    if given is not None:
        return load_addon(given, task)
    if not isinstance(path, str | Path) or not str(path):
        raise AddonError(f"{recorded_in} records an add-on that is not a path ({path!r})")
    p = _resolve_path(path)
    if p.suffix.lower() not in (".yaml", ".yml"):
        raise AddonError(
            f"{recorded_in} records the Python add-on {p}; rq runs Python add-ons only when you "
            f"name them: pass --addon {p} if you trust it"
        )
    return load_addon(p, task)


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
    where = f"add-on {p}"
    if task is None:
        return get_task(declared, recorded_in=where) if declared else None
    if declared in (task.name, task.env_id):
        return task
    # compatible when the declared task computes the same features (e.g. highway / highway-fast)
    if declared and get_task(declared, recorded_in=where).features is not task.features:
        raise AddonError(
            f"add-on {p} is written for task '{declared}', not '{task.name}'; pick the matching add-on or task"
        )
    return task


def _load_yaml(p: Path, task: Task | None) -> AddOn:
    try:
        data = load_yaml_text(read_text(p, "add-on", MAX_ADDON_BYTES), str(p))
    except AddonError:
        raise
    except RQError as exc:
        raise AddonError(str(exc)) from None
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
        hint = ""
        if task is None and "unknown name" in str(exc):
            hint = " (the add-on names no task, so only obs/action/next_obs/info are known: add "
            hint += "`task: <name>` to it or pass --task; `rq envs` lists each task's features)"
        raise AddonError(f"add-on {p}: {exc}{hint}") from None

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


class _OverBudget(BaseException):
    """Raised in a Python add-on's frame when its call ran past the budget."""


@contextlib.contextmanager
def _guarded(p: Path, budget: float, doing: str):
    """Run user add-on code: ``os._exit`` raises instead of ending rq, and in the main thread a
    SIGALRM timer stops a call that runs past ``budget`` seconds (an outer timer is restored)."""
    real_exit = os._exit

    def no_exit(code=0):
        raise AddonError(f"add-on {p} called os._exit({code}) while {doing}")

    os._exit = no_exit
    timed = budget > 0 and threading.current_thread() is threading.main_thread()
    if timed:

        def over(signum, frame):
            raise _OverBudget

        previous = signal.signal(signal.SIGALRM, over)
        outer, _ = signal.setitimer(signal.ITIMER_REAL, budget)
        start = time.monotonic()
    try:
        yield
    except _OverBudget:
        raise AddonError(
            f"add-on {p} ran past {budget:g} s while {doing}; make it faster or raise "
            "RQ_PY_ADDON_BUDGET_S"
        ) from None
    finally:
        os._exit = real_exit
        if timed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
            if outer:
                signal.setitimer(signal.ITIMER_REAL, max(outer - (time.monotonic() - start), 1e-3))


def _load_python(p: Path, task: Task | None) -> AddOn:
    read_text(p, "add-on", MAX_ADDON_BYTES)  # a regular text file, not a FIFO or a binary
    spec = importlib.util.spec_from_file_location(f"rq_addon_{p.stem}", p)
    if spec is None or spec.loader is None:
        raise AddonError(f"cannot load Python add-on {p}")
    module = importlib.util.module_from_spec(spec)
    try:
        with _guarded(p, 10 * PY_CALL_BUDGET_S, "being imported"):
            spec.loader.exec_module(module)  # runs user code by design (see the README)
    except AddonError:
        raise
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: BLE001 - an exit() or a BaseException must not end rq
        raise AddonError(f"importing add-on {p} failed: {type(exc).__name__}: {exc}") from None
    func = getattr(module, "addon_reward", None)
    if not callable(func):
        raise AddonError(
            f"add-on {p} must define addon_reward(obs, action, next_obs, info) -> float"
        )
    task = _check_task(p, getattr(module, "TASK", None), task)

    def fn(obs, action, next_obs, info, features):
        try:
            with _guarded(p, PY_CALL_BUDGET_S, "computing a reward"):
                return func(obs, action, next_obs, {**info, **features})
        except (RQError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # noqa: BLE001 - user code: report, don't crash or exit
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
