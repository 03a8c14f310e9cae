"""Did a customization keep the task? The prior and the customized policy on the same
evaluation episodes, deterministic and sampled: success and basic return side by side, and a
warning for each drop beyond the thresholds below."""

from __future__ import annotations

from typing import Any

from rqcli.priors import PriorPolicy
from rqcli.tasks import Task


class TaskLossWarning(UserWarning):
    """The customized policy lost part of the basic task the prior solved."""


SUCCESS_DROP = 0.05  # warn when success falls by more than 5 points ...
BASIC_DROP = 0.05  # ... or the basic return by more than 5 % of the prior's


def check_task_kept(
    prior: PriorPolicy,
    model_path,
    task: Task,
    addon,
    episodes: int,
    customized_deterministic: dict | None = None,
) -> dict:
    """Did the customization keep the task? Success and basic return of the prior and of the
    customized policy on the same episodes (``EVAL_SEED + i``), deterministic and sampled;
    ``warnings`` lists each drop beyond SUCCESS_DROP / BASIC_DROP, ``line`` one summary line.
    ``customized_deterministic``: that evaluation's summary when it was already run."""
    from rqcli.evaluation import evaluate

    out: dict[str, Any] = {"episodes": episodes, "warnings": []}
    parts = []
    for mode, deterministic in (("deterministic", True), ("stochastic", False)):
        rows = {}
        for who, model in (("prior", prior), ("customized", model_path)):
            known = customized_deterministic if who == "customized" and deterministic else None
            summary = (
                known
                or evaluate(
                    model, task, addon=addon, episodes=episodes, deterministic=deterministic
                )["summary"]
            )
            rows[who] = {
                "success": summary.get("success_rate"),
                "basic_return": summary["basic_return"]["mean"],
            }
        out[mode] = rows
        p, c = rows["prior"], rows["customized"]
        text = f"{mode}: basic {c['basic_return']:.4g} vs the prior's {p['basic_return']:.4g}"
        if p["success"] is not None:
            text = (
                f"{mode}: success {100 * c['success']:.4g}% vs the prior's {100 * p['success']:.4g}%, "
                f"basic {c['basic_return']:.4g} vs {p['basic_return']:.4g}"
            )
            if c["success"] < p["success"] - SUCCESS_DROP:
                out["warnings"].append(
                    f"the customized policy lost the task ({mode}): success "
                    f"{100 * c['success']:.4g}% vs the prior's {100 * p['success']:.4g}%"
                )
        if c["basic_return"] < p["basic_return"] - BASIC_DROP * abs(p["basic_return"]):
            out["warnings"].append(
                f"the customized policy lost basic return ({mode}): {c['basic_return']:.4g} vs "
                f"the prior's {p['basic_return']:.4g}"
            )
        parts.append(text)
    out["line"] = f"kept the task? {episodes} episodes; " + "; ".join(parts)
    return out
