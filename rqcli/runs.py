"""Run directories (rl_zoo3-like) and the callbacks every training run uses.

A run directory ``runs/<task>/<algo>_<seed>[_<n>]/`` holds ``config.yaml`` (everything resolved),
``command.txt``, ``versions.txt``, ``model.zip``, ``best_model.zip`` (periodic evaluation),
``tb/`` (TensorBoard: SB3's logs plus ``rq/`` basic / add-on / total episode returns and task
metrics), ``learning_curve.csv`` (one row per training episode), ``checkpoints/`` (model +
replay buffer, for ``--resume``) and ``metrics.json`` at the end.
"""

from __future__ import annotations

import csv
import io
import platform
import shlex
import sys
import time
from collections import deque
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback

from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.progress import progress_bar

PACKAGES = (
    "rqcli",
    "torch",
    "numpy",
    "gymnasium",
    "stable_baselines3",
    "sb3_contrib",
    "highway_env",
    "mujoco",
    "imitation",
    "typer",
    "rich",
)


def versions_text() -> str:
    lines = [f"python {platform.python_version()} ({sys.platform}, {platform.machine()})"]
    for name in PACKAGES:
        try:
            lines.append(f"{name} {metadata.version(name.replace('_', '-'))}")
        except metadata.PackageNotFoundError:
            try:
                lines.append(f"{name} {metadata.version(name)}")
            except metadata.PackageNotFoundError:
                lines.append(f"{name} (not installed)")
    return "\n".join(lines) + "\n"


def new_run_dir(root: str | Path, task: str, algo: str, seed: int) -> Path:
    base = Path(root) / task
    name = f"{algo}_{seed}"
    path, n = base / name, 1
    while path.exists():
        n += 1
        path = base / f"{name}_{n}"
    path.mkdir(parents=True)
    return path


def write_run_files(
    run_dir: Path, config: dict[str, Any], command: list[str] | None = None
) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    cmd = command if command is not None else sys.argv
    atomic_write_text(run_dir / "command.txt", " ".join(shlex.quote(c) for c in cmd) + "\n")
    atomic_write_text(run_dir / "versions.txt", versions_text())


def read_config(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        from rqcli.errors import RQError

        raise RQError(f"{run_dir} is not a run directory (no config.yaml)")
    return yaml.safe_load(path.read_text())


class ChannelLogger(BaseCallback):
    """Logs every channel's episode return and the task metrics (from ``info["rq_episode"]``)
    to SB3's logger (TensorBoard ``rq/...``) and keeps a learning curve for ``learning_curve.csv``."""

    def __init__(self, window: int = 100, curve: list[dict] | None = None):
        super().__init__()
        self.window = window
        self.curve: list[dict] = curve if curve is not None else []
        self.recent: deque[dict] = deque(self.curve[-window:], maxlen=window)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            ep = info.get("rq_episode")
            if ep is None:
                continue
            row = {
                "timesteps": int(self.num_timesteps),
                "time_s": round(time.time() - self._t0, 3),
                **ep,
            }
            self.curve.append(row)
            self.recent.append(ep)
            for key, value in ep.items():
                if value is None:
                    continue
                vals = [e[key] for e in self.recent if e.get(key) is not None]
                self.logger.record(f"rq/{key}", float(sum(vals) / len(vals)))
        return True

    def _on_training_start(self) -> None:
        self._t0 = time.time() - (self.curve[-1]["time_s"] if self.curve else 0.0)

    def mean_recent(self, key: str) -> float | None:
        vals = [e[key] for e in self.recent if e.get(key) is not None]
        return sum(vals) / len(vals) if vals else None


def write_curve(path: Path, curve: list[dict]) -> None:
    if not curve:
        atomic_write_text(path, "")
        return
    keys: list[str] = []
    for row in curve:
        keys += [k for k in row if k not in keys]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(curve)
    atomic_write_text(path, buf.getvalue())


def read_curve(path: Path) -> list[dict]:
    if not Path(path).exists() or Path(path).stat().st_size == 0:
        return []
    with open(path) as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        out.append({k: (float(v) if v not in ("", "None") else None) for k, v in row.items()})
    return out


class RichProgress(BaseCallback):
    """A rich progress bar: steps, episodes, mean return of the training channel, ETA."""

    def __init__(
        self, total: int, description: str, channel_logger: ChannelLogger, channel: str = "basic"
    ):
        super().__init__()
        self.total, self.description, self.channel_logger = total, description, channel_logger
        self.channel = channel
        self._progress = None

    def _on_training_start(self) -> None:
        self._progress = progress_bar("steps", "{task.fields[episodes]} ep", "{task.fields[ret]}")
        self._progress.start()
        self._task = self._progress.add_task(
            self.description,
            total=self.total,
            completed=self.num_timesteps,
            episodes=len(self.channel_logger.curve),
            ret="",
        )

    def _on_step(self) -> bool:
        if self.n_calls % 50 == 0 or self.num_timesteps >= self.total:
            mean = self.channel_logger.mean_recent(f"{self.channel}_return")
            ret = f"{self.channel} return {mean:.2f}" if mean is not None else ""
            self._progress.update(
                self._task,
                completed=self.num_timesteps,
                episodes=len(self.channel_logger.curve),
                ret=ret,
            )
        return True

    def _on_training_end(self) -> None:
        if self._progress is not None:
            self._progress.update(self._task, completed=self.num_timesteps)
            self._progress.stop()


class Checkpointer(BaseCallback):
    """Every ``every`` steps: ``checkpoints/model.zip`` (+ replay buffer) and ``state.json``."""

    def __init__(self, run_dir: Path, every: int, channel_logger: ChannelLogger):
        super().__init__()
        self.dir, self.every, self.channel_logger = (
            Path(run_dir) / "checkpoints",
            int(every),
            channel_logger,
        )
        self._last = 0

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        # after SB3 stored the rollout's transitions, so the buffer matches num_timesteps
        if self.num_timesteps - self._last >= self.every:
            self._last = self.num_timesteps
            save_checkpoint(self.model, self.dir, self.channel_logger.curve)


def save_checkpoint(model, ckpt_dir: Path, curve: list[dict]) -> None:
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    save_model_atomic(model, ckpt_dir / "model.zip")
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        tmp_rb = ckpt_dir / ".replay_buffer.pkl.tmp"
        model.save_replay_buffer(tmp_rb)
        written = tmp_rb if tmp_rb.exists() else Path(str(tmp_rb) + ".pkl")
        written.replace(ckpt_dir / "replay_buffer.pkl")
    write_curve(ckpt_dir / "learning_curve.csv", curve)
    atomic_write_json(
        ckpt_dir / "state.json", {"num_timesteps": int(model.num_timesteps), "time": time.time()}
    )


def save_model_atomic(model, path: Path) -> None:
    tmp = path.parent / f".{path.stem}.tmp.zip"
    model.save(tmp)
    tmp.replace(path)


def write_metrics(run_dir: Path, metrics: dict[str, Any]) -> None:
    atomic_write_json(Path(run_dir) / "metrics.json", metrics)


__all__ = [
    "ChannelLogger",
    "Checkpointer",
    "RichProgress",
    "new_run_dir",
    "read_config",
    "read_curve",
    "save_checkpoint",
    "save_model_atomic",
    "versions_text",
    "write_curve",
    "write_metrics",
    "write_run_files",
]
