"""``rq addon check``: run an add-on on a short random rollout and report what it does.

It sits above :mod:`rqcli.addons` (loading and validation) and :mod:`rqcli.channels` (the env
with reward channels), so neither of those needs the other's job. The check can fail: an
add-on that raises or returns a non-number at some step is reported as an error with the step,
and one that is constant over the whole rollout (it cannot change any policy) as a warning.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rqcli.addons import AddonError, load_addon
from rqcli.channels import make_env
from rqcli.checks import check_count, check_seed
from rqcli.errors import RQError
from rqcli.tasks import Task, get_task


def check_addon(
    path: str | Path, task: Task | str | None = None, steps: int = 200, seed: int = 0
) -> dict:
    """Load an add-on and run it on a short random rollout; per-step min/mean/max of each channel."""
    steps = check_count(steps, "--steps", maximum=10**7)
    seed = check_seed(seed)
    addon = load_addon(path, task)
    task_obj = get_task(task) if isinstance(task, str) else task
    if task_obj is None:
        if addon.task is None:
            raise AddonError(f"add-on {addon.path} names no task; pass --task")
        task_obj = get_task(addon.task)
    env = make_env(task_obj, addon, channel="total", monitor=False)
    env.action_space.seed(seed)
    values: dict[str, list[float]] = {"addon": [], "basic": [], "total": []}
    errors: list[str] = []
    episodes = 0
    env.reset(seed=seed)
    try:
        for step in range(steps):
            try:
                _, _, term, trunc, info = env.step(env.action_space.sample())
            except RQError as exc:  # the add-on raised or returned something that is not a number
                errors.append(f"step {step}: {exc}")
                break
            for k in values:
                values[k].append(info["rq"][k])
            if term or trunc:
                episodes += 1
                env.reset()
    finally:
        env.close()
    stats = {
        k: {"min": float(np.min(v)), "mean": float(np.mean(v)), "max": float(np.max(v))}
        for k, v in values.items()
        if v
    }
    warnings = []
    if values["addon"] and not errors and np.ptp(values["addon"]) == 0:
        warnings.append(
            f"the add-on is {values['addon'][0]:g} at every one of {len(values['addon'])} steps: "
            "a constant reward cannot change the policy (only when episodes end)"
        )
    return {
        "addon": addon.name,
        "file": str(addon.path),
        "kind": addon.kind,
        "definition": addon.describe(),
        "task": task_obj.name,
        "steps": len(values["addon"]),
        "episodes_finished": episodes,
        "per_step": stats,
        "errors": errors,
        "warnings": warnings,
    }
