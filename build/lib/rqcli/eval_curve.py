"""Learning curves from periodic deterministic evaluations on fixed episodes.

Training-episode returns make every method look better than its evaluated prior line (they
are sampled, on episodes that differ between methods). ``EvalCurve`` instead evaluates the live
model every ``every`` env steps on the same ``episodes`` (episode i seeded ``EVAL_SEED + i``,
deterministic actions: what ``rq eval`` reports) and appends a row to ``eval_curve.csv``:
``timesteps, wall_time_s, success, basic_return, addon_return, total_return, length`` and the
task's metrics (means over the episodes), plus ``rq/eval/*`` scalars in TensorBoard.

``steps_to_target`` reads such curves: the first evaluated step at which a run reaches a given
share of the best add-on improvement while keeping the basic task's success.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

CURVE_FILE = "eval_curve.csv"


class EvalCurve(BaseCallback):
    """Evaluate the model being trained every ``every`` env steps (and at step 0 and the end).

    :param task: the task (its basic reward, success and metrics)
    :param addon: the add-on whose return the rows record (None: 0)
    :param path: the CSV file written after every evaluation (atomically)
    :param every: env steps between evaluations (``num_timesteps``, all envs)
    :param episodes: evaluation episodes per row (the same ones every time)
    """

    def __init__(self, task, addon, path: str | Path, every: int, episodes: int = 20):
        super().__init__()
        self.task, self.addon, self.path = task, addon, Path(path)
        self.every, self.episodes = max(int(every), 1), int(episodes)
        self.rows: list[dict[str, Any]] = []
        self._next = 0
        self._t0 = time.perf_counter()

    def _evaluate(self) -> None:
        from rqcli.evaluation import EVAL_SEED, evaluate
        from rqcli.runs import write_curve

        summary = evaluate(
            self.model, self.task, addon=self.addon, episodes=self.episodes, seed=EVAL_SEED
        )["summary"]
        row: dict[str, Any] = {
            "timesteps": int(self.num_timesteps),
            "wall_time_s": round(time.perf_counter() - self._t0, 3),
            "success": summary.get("success_rate"),
        }
        for key, value in summary.items():
            if isinstance(value, dict) and "mean" in value:
                row[key] = value["mean"]
        self.rows.append(row)
        for key, value in row.items():
            if key not in ("timesteps", "wall_time_s") and value is not None:
                self.logger.record(f"rq/eval/{key}", value)
        write_curve(self.path, self.rows)

    def _on_training_start(self) -> None:
        self._next = (self.num_timesteps // self.every) * self.every
        if self.num_timesteps == 0:
            self._evaluate()
            self._next = self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._evaluate()
            self._next = (self.num_timesteps // self.every + 1) * self.every
        return True

    def _on_training_end(self) -> None:
        if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
            self._evaluate()


def steps_to_target(
    rows: Sequence[dict[str, Any]],
    metric: str,
    target: float,
    higher_is_better: bool,
    min_success: float | None,
    hold: bool = False,
) -> dict[str, Any] | None:
    """The first row whose ``metric`` reaches ``target`` (>= when higher is better, else <=)
    with ``success >= min_success`` (None: no success condition); None if none does.
    ``hold=True``: the first row from which every later row meets both conditions too (a run
    that touches the target once and falls back does not count until it stays)."""

    def meets(row) -> bool:
        value = row.get(metric)
        if value is None:
            return False
        reached = value >= target if higher_is_better else value <= target
        ok = min_success is None or (
            row.get("success") is not None and row["success"] >= min_success
        )
        return reached and ok

    rows = [r for r in rows if r.get(metric) is not None]
    for i, row in enumerate(rows):
        if meets(row) and (not hold or all(meets(r) for r in rows[i:])):
            value = row[metric]
            return {
                "timesteps": row["timesteps"],
                "wall_time_s": row.get("wall_time_s"),
                metric: value,
            }
    return None
