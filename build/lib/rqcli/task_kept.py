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
    parts, lost = [], {}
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
                "addon_return": summary.get("addon_return", {}).get("mean"),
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
                lost[mode] = "success"
                out["warnings"].append(
                    f"the customized policy lost the task ({mode}): success "
                    f"{100 * c['success']:.4g}% vs the prior's {100 * p['success']:.4g}%"
                )
        if c["basic_return"] < p["basic_return"] - BASIC_DROP * abs(p["basic_return"]):
            lost.setdefault(mode, "basic return")
            out["warnings"].append(
                f"the customized policy lost basic return ({mode}): {c['basic_return']:.4g} vs "
                f"the prior's {p['basic_return']:.4g}"
            )
        # both count: a success rate kept next to a collapsed basic return is a lost task
        verdict = f"LOST ({lost[mode]})" if mode in lost else "kept"
        parts.append(f"{text}: {verdict}")
    out["kept"] = not lost
    out["line"] = f"kept the task? {episodes} episodes; " + "; ".join(parts)
    hint = knob_hint(out["deterministic"], lost)
    if hint:
        out["hint"] = hint
        out["line"] += f". {hint}"
    return out


def knob_hint(rows: dict, lost: dict) -> str | None:
    """Which way to turn omega' (the weight of the prior's log pi): up when the task was lost,
    down when the task was kept and the add-on barely moved (< 5 % of the prior's add-on)."""
    if lost:
        return "to keep more of the task, raise --omega-prime (it weighs the prior)"
    p, c = rows["prior"].get("addon_return"), rows["customized"].get("addon_return")
    if p is None or c is None:
        return None
    moved = (c - p) / max(abs(p), 1e-9)
    if moved < 0.05:
        return (
            f"the add-on moved {100 * moved:+.1f} % of the prior's: to move it more, lower "
            "--omega-prime (e.g. half; rq sweep maps the trade-off)"
        )
    return None
