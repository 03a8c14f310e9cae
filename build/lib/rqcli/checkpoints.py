"""Checkpoints of a training run, and the callbacks that stop one: divergence and Ctrl-C.

- :func:`save_checkpoint` writes ``model.zip``, ``replay_buffer.npz``, ``learning_curve.csv``
  and ``state.json`` (``num_timesteps`` and where the buffer stands) into a new directory that
  replaces ``checkpoints/`` as a whole (:func:`rqcli.io_utils.atomic_dir`): a kill at any
  moment leaves the previous checkpoint or the new one, never a model from one step with a
  buffer from another. :func:`verify_checkpoint` checks that on resume.
- :class:`Checkpointer` saves at the start of a rollout, i.e. after SB3's ``train()`` of the
  previous one, so a resumed run makes the same gradient updates as an uninterrupted one.
- :class:`DivergenceGuard` stops a run whose losses or parameters are no longer finite;
  nothing non-finite is ever checkpointed.
- :class:`SafeInterrupt` turns the first Ctrl-C into a stop at the next rollout's start;
  ``training._learn`` then saves and raises :class:`TrainingInterrupted` (exit code 130).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from rqcli.errors import RQError
from rqcli.io_utils import atomic_dir, atomic_write_json, recover_dir
from rqcli.replay_store import BUFFER_FILE, save_replay_buffer
from rqcli.resume_state import RESUME_FILE, apply_pending, capture, restore
from rqcli.run_dirs import CHECKPOINTS
from rqcli.runs import ChannelLogger, write_curve
from rqcli.safe_read import load_json_file

__all__ = [
    "Checkpointer",
    "check_extension",
    "DivergenceGuard",
    "SafeInterrupt",
    "TrainingInterrupted",
    "buffer_state",
    "diverged",
    "interrupted",
    "nonfinite",
    "read_checkpoint",
    "save_checkpoint",
    "verify_checkpoint",
]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the checkpoint was saved: the CLI exits 130. The message
    says where the run stands and how to continue."""


def nonfinite(model, parameters: bool = True) -> str | None:
    """What is not finite in ``model``: the last logged losses or entropy coefficient
    (``train/*loss*``, ``train/ent_coef``; not e.g. PPO's explained variance, NaN when the
    returns do not vary) or (``parameters``) a parameter of the policy; None when all are."""
    import torch

    logged = getattr(getattr(model, "_logger", None), "name_to_value", {}) or {}
    for key, value in logged.items():
        watched = key.startswith("train/") and ("loss" in key or key == "train/ent_coef")
        if watched and isinstance(value, int | float) and not math.isfinite(value):
            return f"{key} ({value})"
    if not parameters:
        return None
    tensors = list(model.policy.named_parameters())
    if getattr(model, "log_ent_coef", None) is not None:
        tensors.append(("log_ent_coef", model.log_ent_coef))
    for name, tensor in tensors:
        if not bool(torch.isfinite(tensor.detach()).all()):
            return f"the policy parameter {name}"
    return None


class DivergenceGuard(BaseCallback):
    """Right after the gradient updates (at the next rollout's start) checks the logged losses,
    and every ``every`` steps the parameters too (:func:`nonfinite`); on the first non-finite
    value it stops training at the next step and keeps ``reason`` / ``step``
    (``training._learn`` turns them into an RQError)."""

    def __init__(self, every: int = 1000):
        super().__init__()
        self.every = max(int(every), 1)
        self.reason: str | None = None
        self.step: int | None = None
        self._last = 0

    def _on_training_start(self) -> None:
        self._last, self._start = self.num_timesteps, time.time()

    def wall_time_s(self) -> float:
        return self.wall_before + time.time() - self._start

    def _on_rollout_start(self) -> None:
        full = self.num_timesteps - self._last >= self.every
        if full:
            self._last = self.num_timesteps
        self.check(parameters=full)

    def _on_step(self) -> bool:
        return self.reason is None

    def check(self, parameters: bool = True) -> str | None:
        """The reason training diverged (checking the model now), or None."""
        if self.reason is None:
            self.reason = nonfinite(self.model, parameters)
            self.step = self.num_timesteps if self.reason else None
        return self.reason


class SafeInterrupt(BaseCallback):
    """The first Ctrl-C stops training at the start of the next rollout (after its gradient
    updates, where model and replay buffer agree, so the checkpoint is consistent); a second
    one stops at once. ``install``/``restore`` wrap ``learn`` (main thread only)."""

    def __init__(self):
        super().__init__()
        self.requested = 0
        self._previous = None

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None

    def _handler(self, signum, frame) -> None:
        self.requested += 1
        if self.requested > 1:
            raise KeyboardInterrupt
        sys.stderr.write("\nstopping after this rollout (Ctrl-C again to stop at once)\n")

    def _on_rollout_start(self) -> None:
        if self.requested:
            raise KeyboardInterrupt

    def _on_step(self) -> bool:
        return True

    @property
    def at_once(self) -> bool:
        """Whether training stopped anywhere (second Ctrl-C), not at a rollout's start."""
        return self.requested > 1 or self.requested == 0


class Checkpointer(BaseCallback):
    """``checkpoints/`` (:func:`save_checkpoint`) every ``every`` steps, at the start of the
    next rollout: SB3's ``learn`` runs collect_rollouts -> train -> collect_rollouts, and
    ``_on_rollout_end`` comes *before* ``train``, so saving there would drop one round of
    gradient updates on resume. At the end of training, a checkpoint that is due is saved too.
    Nothing is saved while ``guard`` finds a non-finite value (the last good one is kept)."""

    def __init__(
        self,
        run_dir: Path,
        every: int,
        channel_logger: ChannelLogger,
        guard: DivergenceGuard | None = None,
        wall_before: float = 0.0,
    ):
        super().__init__()
        # training seconds of the run before this process (a resumed run's checkpoint records
        # them), so a checkpoint's train_wall_time_s is the run's, not the segment's
        self.wall_before, self._start = float(wall_before), time.time()
        self.dir, self.every, self.channel_logger = (
            Path(run_dir) / CHECKPOINTS,
            int(every),
            channel_logger,
        )
        self.guard = guard
        self._last = 0

    def _on_training_start(self) -> None:
        self._last, self._start = self.num_timesteps, time.time()

    def wall_time_s(self) -> float:
        return self.wall_before + time.time() - self._start

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        apply_pending(self.model)  # a resumed run's generators, where the save took them
        if self.num_timesteps - self._last >= self.every:
            self.save()

    def _on_training_end(self) -> None:
        if self.num_timesteps - self._last >= self.every:
            self.save()

    def save(self) -> bool:
        if (self.guard.check() if self.guard else nonfinite(self.model)) is not None:
            return False
        self._last = self.num_timesteps
        save_checkpoint(self.model, self.dir, self.channel_logger.curve, self.wall_time_s())
        return True


def buffer_state(model) -> dict[str, Any] | None:
    """Where the replay buffer stands (None without one): what state.json records of it."""
    rb = getattr(model, "replay_buffer", None)
    if rb is None:
        return None
    return {
        "pos": int(rb.pos),
        "full": bool(rb.full),
        "buffer_size": int(rb.buffer_size),
        "n_envs": int(rb.n_envs),
    }


def save_checkpoint(
    model, ckpt_dir: Path, curve: list[dict], wall_time_s: float | None = None
) -> None:
    """``model.zip``, ``replay_buffer.npz``, ``learning_curve.csv`` and ``state.json``
    (``num_timesteps``, :func:`buffer_state` and the run's training seconds so far), written
    into a new directory that replaces ``ckpt_dir`` as a whole, so model and buffer always come
    from the same step."""
    with atomic_dir(ckpt_dir) as tmp:
        model.save(tmp / "model.zip")
        if getattr(model, "replay_buffer", None) is not None:
            save_replay_buffer(model.replay_buffer, tmp / BUFFER_FILE)
        write_curve(tmp / "learning_curve.csv", curve)
        atomic_write_json(tmp / RESUME_FILE, capture(model))
        state = {
            "num_timesteps": int(model.num_timesteps),
            "replay_buffer": buffer_state(model),
            "time": time.time(),
            "train_wall_time_s": None if wall_time_s is None else round(wall_time_s, 2),
        }
        atomic_write_json(tmp / "state.json", state)


def read_checkpoint(ckpt_dir: Path) -> dict[str, Any] | None:
    """``state.json`` of the newest complete checkpoint (after :func:`recover_dir`), or None
    when there is none. Call it while holding the run's lock."""
    ckpt_dir = Path(ckpt_dir)
    recover_dir(ckpt_dir)
    state_file = ckpt_dir / "state.json"
    if not (ckpt_dir / "model.zip").exists() or not state_file.exists():
        return None
    try:
        state = load_json_file(state_file, "checkpoint state")
    except RQError as exc:
        raise RQError(f"{exc}; the checkpoint cannot be used") from None
    if not isinstance(state, dict):
        raise RQError(f"{state_file} is not a checkpoint's state (not a JSON object)")
    return state


def _buffer_steps(state: dict[str, Any]) -> str:
    """The env steps a recorded buffer state holds, as text."""
    if state.get("full"):
        return f"a full buffer at slot {state.get('pos')}"
    return f"{int(state.get('pos', 0)) * int(state.get('n_envs', 1))} steps"


def restore_in_flight(model, ckpt_dir: Path) -> None:
    """The generators and episodes in progress of the checkpoint (``resume.json``), so the
    resumed run makes the updates the unbroken one makes; a warning names what was not kept."""
    path = Path(ckpt_dir) / RESUME_FILE
    if not path.exists():
        missed = ["the random generators and the episodes in progress (an older checkpoint)"]
    else:
        missed = restore(model, load_json_file(path, "checkpoint's resume state"))
    if missed:
        import warnings

        warnings.warn(
            f"resuming without {' and '.join(missed)}: the run continues, but not exactly as "
            "an uninterrupted one would",
            stacklevel=2,
        )


def verify_checkpoint(model, state: dict[str, Any], ckpt_dir: Path) -> None:
    """RQError unless the loaded ``model`` (with its replay buffer) is the one ``state.json``
    describes: the same ``num_timesteps``, and the buffer where the save left it."""
    fix = "it was cut off while being written; start the run again with another --out"
    recorded = state.get("num_timesteps")
    if recorded != model.num_timesteps:
        raise RQError(
            f"the checkpoint in {ckpt_dir} is inconsistent: model.zip is at "
            f"{model.num_timesteps} steps, state.json records {recorded}; {fix}"
        )
    now = buffer_state(model)
    if now is None:
        return
    saved = state.get("replay_buffer")
    if saved is None:  # written by an older rq: the buffer must hold num_timesteps steps
        if now["full"] or now["pos"] * now["n_envs"] == model.num_timesteps:
            return
        saved = {**now, "pos": model.num_timesteps // max(now["n_envs"], 1), "full": False}
    if (now["pos"], now["full"]) != (saved.get("pos"), saved.get("full")):
        raise RQError(
            f"the checkpoint in {ckpt_dir} is inconsistent: model.zip is at {model.num_timesteps} "
            f"steps with {_buffer_steps(saved)} recorded, but replay_buffer.npz holds "
            f"{_buffer_steps(now)}; {fix}"
        )


def _buffer_consistent(model) -> bool:
    """Whether the replay buffer holds exactly ``num_timesteps`` steps (or is full)."""
    now = buffer_state(model)
    return now is None or now["full"] or now["pos"] * now["n_envs"] == model.num_timesteps


def interrupted(
    model,
    run_dir: Path,
    curve: list[dict],
    guard: DivergenceGuard,
    at_once: bool,
    wall_time_s: float | None = None,
) -> TrainingInterrupted:
    """Save the checkpoint of a run stopped by Ctrl-C, unless its model is not finite or it
    stopped in the middle of a step (``at_once`` with the buffer one transition behind): then
    the last checkpoint stands. The exception to raise says which."""
    ckpt, steps = Path(run_dir) / CHECKPOINTS, model.num_timesteps
    if guard.check() is None and (not at_once or _buffer_consistent(model)):
        save_checkpoint(model, ckpt, curve, wall_time_s)
        return TrainingInterrupted(
            f"interrupted at {steps} steps; checkpoint saved, continue with --resume {run_dir}"
        )
    state = read_checkpoint(ckpt)
    if state is None:
        return TrainingInterrupted(f"interrupted at {steps} steps; no checkpoint was saved")
    return TrainingInterrupted(
        f"interrupted at {steps} steps; the checkpoint of step {state['num_timesteps']} is "
        f"kept, continue with --resume {run_dir}"
    )


def diverged(guard: DivergenceGuard, run_dir: Path) -> RQError:
    """The error of a run the guard stopped: where, what, and the last good checkpoint."""
    ckpt = Path(run_dir) / CHECKPOINTS
    state = read_checkpoint(ckpt)
    good = (
        f"the last good checkpoint is {ckpt} (step {state['num_timesteps']})"
        if state
        else "there is no good checkpoint (--checkpoint-every N saves them)"
    )
    return RQError(
        f"training diverged at step {guard.step}: {guard.reason} is not finite; {good}; "
        "lower the learning rate or rescale the reward"
    )


def check_extension(run_dir: Path, state: dict, done: int | None, extra: int | None) -> None:
    """A finished run (its model.zip is at ``done`` steps) is only extended (``extra`` > 0),
    and only from a checkpoint of that final model."""
    if not extra:
        raise RQError(
            f"{run_dir} is finished ({done} steps, model.zip); resuming would replace its model: "
            "extend it with extra timesteps, or start a new run with another --out"
        )
    if state.get("num_timesteps") != done:
        raise RQError(
            f"{run_dir}: its last checkpoint (step {state.get('num_timesteps')}) is older than its "
            f"finished model (step {done}); extending it would drop those steps: start a new run"
        )
