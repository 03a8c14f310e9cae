"""Periodic evaluation of a training run that may be resumed: SB3's ``EvalCallback``, continued.

SB3's callback keeps its history in memory and rewrites ``eval/evaluations.npz`` from it, counts
its schedule from the process's first step and starts ``best_mean_reward`` at -inf. A run resumed
with ``rq train-prior --resume`` is a new process: without this class its first evaluation
replaces the file (the earlier evaluations are lost) and replaces ``best_model.zip`` whatever it
scored, and later evaluations fall at ``resume step + k eval_freq`` instead of the run's grid.
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import EvalCallback


class PeriodicEval(EvalCallback):
    """SB3's ``EvalCallback`` (``eval/evaluations.npz``, ``best_model.zip``, ``eval/*`` in the
    logger) that continues the record of a resumed run.

    At the start of each ``learn`` call the evaluations already in ``evaluations.npz`` (read
    with ``allow_pickle=False``) are kept, those after the model's step dropped (a checkpoint
    older than the last evaluation: they are redone); ``best_mean_reward`` is the best mean of
    those kept, so ``best_model.zip`` is replaced only by a better evaluation; and evaluations
    fall at multiples of ``eval_freq`` calls of the whole run (``num_timesteps // n_envs``).
    On a fresh run (no file, step 0) it is SB3's callback unchanged.

    Parameters are SB3's ``EvalCallback``'s.
    """

    def _init_callback(self) -> None:
        super()._init_callback()
        step = int(self.model.num_timesteps)
        # the schedule of the whole run: BaseCallback.on_step increments n_calls before _on_step
        self.n_calls = step // self.model.n_envs
        if self.log_path is None:
            return
        history = read_history(Path(self.log_path + ".npz"), up_to=step)
        self.evaluations_timesteps = history["timesteps"]
        self.evaluations_results = history["results"]
        self.evaluations_length = history["ep_lengths"]
        self.evaluations_successes = history["successes"]
        if history["results"]:
            self.best_mean_reward = max(float(np.mean(r)) for r in history["results"])


def read_history(path: Path, up_to: int) -> dict[str, list]:
    """The evaluations recorded in ``path`` at steps <= ``up_to``, as the lists
    ``EvalCallback`` keeps (empty where there is no file; a warning where it cannot be read)."""
    empty: dict[str, list] = {"timesteps": [], "results": [], "ep_lengths": [], "successes": []}
    if not path.exists():
        return empty
    try:
        with np.load(path, allow_pickle=False) as d:
            steps = [int(t) for t in d["timesteps"]]
            keep = [i for i, t in enumerate(steps) if t <= up_to]
            out = {
                "timesteps": [steps[i] for i in keep],
                "results": [d["results"][i].tolist() for i in keep],
                "ep_lengths": [d["ep_lengths"][i].tolist() for i in keep],
                "successes": [d["successes"][i].tolist() for i in keep] if "successes" in d else [],
            }
    except (OSError, ValueError, KeyError, IndexError, zipfile.BadZipFile) as exc:
        warnings.warn(
            f"{path} cannot be read ({exc}); the run's periodic evaluations start anew",
            stacklevel=2,
        )
        return empty
    return out
