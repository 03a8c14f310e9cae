"""What a customization delivers: a model that kept the task, or the prior itself.

During training :class:`KeptSelection` evaluates the current policy at regular intervals on
episodes of its own (seeded ``SELECT_SEED + i``: disjoint from the final evaluation's
``EVAL_SEED + i``, so the final numbers are not the ones used to choose). The prior is scored
once on the same episodes. A checkpoint *kept the task* when

    success >= prior's success - success_points   and
    basic   >= prior's basic - (1 - basic_share) * |prior's basic|

and among those the one with the highest add-on return is kept as ``selected_model.zip``.
:func:`deliver` then makes it the run's ``model.zip`` (the last weights stay beside it as
``last_model.zip``); when no checkpoint kept the task, ``model.zip`` is the prior itself and
``metrics.json`` says so (``delivered.kind == "prior"``; the CLI exits with code 3).
The selection's rows (every evaluation, kept or not) are in ``selection.json``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from rqcli.io_utils import atomic_output, atomic_write_json
from rqcli.safe_read import load_json_file

SELECT_SEED = 2_000_000  # selection episodes; the final evaluation uses 1_000_000 + i
SELECTION_FILE = "selection.json"
SELECTED = "selected_model.zip"
LAST = "last_model.zip"
PRIOR_DELIVERED = 3  # the CLI's exit code when no checkpoint kept the task

__all__ = [
    "LAST",
    "PRIOR_DELIVERED",
    "SELECTED",
    "SELECTION_FILE",
    "SELECT_SEED",
    "KeptSelection",
    "Tolerance",
    "deliver",
]


@dataclass(frozen=True)
class Tolerance:
    """How much of the task a delivered model may give up, against the prior's own score.

    :param success_points: success may fall by at most this much (0.02: 2 points)
    :param basic_share: the basic return must reach this share of the prior's (0.95)
    """

    success_points: float = 0.02
    basic_share: float = 0.95

    def kept(self, prior: dict[str, Any], row: dict[str, Any]) -> bool:
        p_s, c_s = prior.get("success"), row.get("success")
        if p_s is not None and c_s is not None and c_s < p_s - self.success_points:
            return False
        p_b, c_b = prior["basic_return"], row["basic_return"]
        return c_b >= p_b - (1.0 - self.basic_share) * abs(p_b)


def _score(policy, task, addon, episodes: int) -> dict[str, Any]:
    from rqcli.evaluation import evaluate

    summary = evaluate(policy, task, addon=addon, episodes=episodes, seed=SELECT_SEED)["summary"]
    return {
        "success": summary.get("success_rate"),
        "basic_return": summary["basic_return"]["mean"],
        "addon_return": summary["addon_return"]["mean"],
    }


class KeptSelection(BaseCallback):
    """Evaluate every ``every`` env steps (and at the end); keep the best model that kept the
    task as ``selected_model.zip`` in ``run_dir``; record every row in ``selection.json``.

    :param task: the task
    :param addon: the add-on reward whose return ranks the kept checkpoints
    :param prior: the prior (a PriorPolicy), scored once on the same episodes
    :param run_dir: where ``selected_model.zip`` and ``selection.json`` go
    :param every: env steps between evaluations
    :param episodes: episodes of each evaluation
    :param tolerance: what "kept the task" allows (:class:`Tolerance`)
    """

    def __init__(self, task, addon, prior, run_dir, every: int, episodes: int, tolerance=None):
        super().__init__()
        self.task, self.addon, self.prior = task, addon, prior
        self.run_dir, self.every, self.episodes = Path(run_dir), max(int(every), 1), int(episodes)
        self.tolerance = tolerance or Tolerance()
        path = self.run_dir / SELECTION_FILE
        self.state: dict[str, Any] = (
            load_json_file(path, "selection record") if path.exists() else {}
        )  # a resumed run continues its selection
        self._next = 0
        self.wall_s = 0.0  # seconds spent in these evaluations (their cost, reported)

    def _on_training_start(self) -> None:
        if not self.state:
            self.state = {
                "seed": SELECT_SEED,
                "episodes": self.episodes,
                "tolerance": asdict(self.tolerance),
                "prior": _score(self.prior, self.task, self.addon, self.episodes),
                "rows": [],
                "best": None,
            }
        done = [r["timesteps"] for r in self.state["rows"]]
        self._next = (max(done) // self.every + 1) * self.every if done else self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.evaluate()
        return True

    def _on_training_end(self) -> None:
        if not self.state["rows"] or self.state["rows"][-1]["timesteps"] != self.num_timesteps:
            self.evaluate()

    def evaluate(self) -> None:
        start = time.perf_counter()
        row = {"timesteps": int(self.num_timesteps)}
        row.update(_score(self.model, self.task, self.addon, self.episodes))
        row["kept"] = self.tolerance.kept(self.state["prior"], row)
        best = self.state["best"]
        if row["kept"] and (best is None or row["addon_return"] > best["addon_return"]):
            from rqcli.runs import save_model_atomic

            save_model_atomic(self.model, self.run_dir / SELECTED)
            self.state["best"] = dict(row)
        self.state["rows"].append(row)
        atomic_write_json(self.run_dir / SELECTION_FILE, self.state)
        self.logger.record("rq/select/addon_return", row["addon_return"])
        self.logger.record("rq/select/basic_return", row["basic_return"])
        self.logger.record("rq/select/kept", float(row["kept"]))
        self.wall_s += time.perf_counter() - start
        self.state["wall_s"] = round(self.state.get("wall_s", 0.0) + time.perf_counter() - start, 2)


def deliver(run_dir: Path, prior_blob: bytes) -> dict[str, Any]:
    """Make ``model.zip`` the selected checkpoint, or the prior (``prior_blob``, its zip) when
    none kept the task; the last weights become ``last_model.zip``. Returns what was
    delivered (for metrics.json)."""
    run_dir = Path(run_dir)
    state = load_json_file(run_dir / SELECTION_FILE, "selection record")
    model = run_dir / "model.zip"
    if model.exists():
        model.replace(run_dir / LAST)
    best = state.get("best")
    if best is not None:  # copied: a resumed run may deliver it again
        with atomic_output(model) as tmp:
            tmp.write_bytes((run_dir / SELECTED).read_bytes())
        kind = "checkpoint"
    else:
        with atomic_output(model) as tmp:
            tmp.write_bytes(prior_blob)
        kind = "prior"
    rows = state.get("rows") or []
    return {
        "kind": kind,
        "timesteps": best["timesteps"] if best else 0,
        "selection": {"prior": state.get("prior"), "best": best, "evaluations": len(rows)},
        "line": (
            f"delivered: the checkpoint at {best['timesteps']} steps, the most add-on "
            f"({best['addon_return']:.4g} vs the prior's {state['prior']['addon_return']:.4g}) "
            f"among the {sum(r['kept'] for r in rows)} of {len(rows)} evaluations that kept the "
            "task; the last weights are last_model.zip"
            if best
            else f"delivered: the prior itself; none of the {len(rows)} evaluations kept the task "
            "(the last weights are last_model.zip); try a larger --omega-prime"
        ),
    }


def finish_customization(
    result, model, prior, task, addon, eval_episodes: int, selecting: bool, extra: dict
) -> None:
    """After training: deliver (when ``selecting``), the final evaluation of what is delivered
    (episodes ``EVAL_SEED + i``), the kept-the-task check against the prior, metrics.json."""
    from rqcli.evaluation import EVAL_SEED, evaluate
    from rqcli.runs import write_metrics
    from rqcli.task_kept import TaskLossWarning, check_task_kept

    metrics = result.metrics
    metrics.update(extra)
    if selecting:
        metrics["delivered"] = delivered = deliver(result.run_dir, model._prior_blob)
        metrics["selection_wall_s"] = load_json_file(
            result.run_dir / SELECTION_FILE, "selection record"
        ).get("wall_s")
        if eval_episodes:
            final = evaluate(
                result.model_path, task, addon=addon, episodes=eval_episodes, seed=EVAL_SEED
            )
            metrics["eval"] = final["summary"]
            chosen = delivered["selection"]["best"] or delivered["selection"]["prior"]
            metrics["delivered"]["selection_to_final"] = {
                "basic_return": metrics["eval"]["basic_return"]["mean"] - chosen["basic_return"],
                "addon_return": metrics["eval"]["addon_return"]["mean"] - chosen["addon_return"],
            }
    if eval_episodes and prior is not None:
        # the customized policy's deterministic row is the final evaluation just made
        kept = check_task_kept(
            prior, result.model_path, task, addon, eval_episodes,
            customized_deterministic=metrics.get("eval"),
        )  # fmt: skip
        metrics["kept_task"] = kept
        for line in kept["warnings"]:
            warnings.warn(line, TaskLossWarning, stacklevel=3)
    write_metrics(result.run_dir, metrics)


def resumed_selection(config: dict, run_dir, task, addon, model) -> list:
    """The selection callback of a resumed customization (its rows continue from
    ``selection.json``); [] for runs that do not select."""
    select = config.get("select")
    if config.get("kind") != "customized" or not isinstance(select, dict):
        return []
    total = int(config["timesteps"])
    every = max(total // max(int(select.get("points", 10)), 1), 1)
    prior = getattr(model, "prior", None)
    return [KeptSelection(task, addon, prior, run_dir, every, int(select.get("episodes", 10)))]


def finish_resumed(result, model, config: dict, task, addon, eval_episodes: int) -> None:
    """metrics.json of a resumed run: a customization is delivered as a fresh one is."""
    extra = {"prior_scale": config["prior_scale"]} if config.get("prior_scale") else {}
    if config.get("kind") != "customized":
        if extra:
            from rqcli.runs import write_metrics

            result.metrics.update(extra)
            write_metrics(result.run_dir, result.metrics)
        return
    selecting = isinstance(config.get("select"), dict)
    prior = getattr(model, "prior", None) if config.get("method") != "full" else None
    finish_customization(result, model, prior, task, addon, eval_episodes, selecting, extra)


def last_weights(run_dir) -> Path:
    """A finished run's last weights: ``last_model.zip`` of a delivered customization, else
    ``model.zip``."""
    last = Path(run_dir) / LAST
    return last if last.exists() else Path(run_dir) / "model.zip"
