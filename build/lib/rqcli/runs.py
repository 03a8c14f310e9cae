"""Run directories (rl_zoo3-like) and the callbacks every training run uses.

A run directory ``runs/<task>/<algo>_<seed>[_<n>]/`` holds ``config.yaml`` (everything resolved),
``command.txt``, ``versions.txt``, ``model.zip``, ``best_model.zip`` (periodic evaluation),
``tb/`` (TensorBoard: SB3's logs plus ``rq/`` basic / add-on / total episode returns and task
metrics), ``learning_curve.csv`` (one row per training episode), ``checkpoints/`` (model +
replay buffer, for ``--resume``) and ``metrics.json`` at the end.

Who owns a run directory (the lock, a new run's claim, ``--out`` checks) is
:mod:`rqcli.run_dirs`, re-exported here; checkpoints, the divergence guard and Ctrl-C are
:mod:`rqcli.checkpoints`.
"""

from __future__ import annotations

import csv
import io
import platform
import sys
import time
from collections import deque
from importlib import metadata
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.callbacks import BaseCallback

from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.progress import progress_bar
from rqcli.run_dirs import (
    CHECKPOINTS,
    LOCK_NAME,
    check_out_dir,
    claim_implicitly,
    claim_run_dir,
    command_text,
    holds_run,
    lock_holder,
    mark_started,
    new_run_dir,
    release_run_lock,
    run_lock,
)
from rqcli.safe_read import load_yaml_file, read_text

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


def write_run_files(
    run_dir: Path, config: dict[str, Any], command: list[str] | None = None
) -> None:
    """config.yaml, command.txt, versions.txt of a new run. Outside :func:`claim_run_dir` this
    claims ``run_dir`` itself (refusing one that holds a run), until :func:`write_metrics`."""
    run_dir = Path(run_dir)
    claim_implicitly(run_dir, command)
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    atomic_write_text(run_dir / "command.txt", command_text(command) + "\n")
    atomic_write_text(run_dir / "versions.txt", versions_text())


def update_config(run_dir: str | Path, config: dict[str, Any], command: list[str] | None) -> None:
    """Rewrite config.yaml of a resumed run and add the resuming command to command.txt."""
    run_dir = Path(run_dir)
    atomic_write_text(run_dir / "config.yaml", yaml.safe_dump(config, sort_keys=False))
    old = (run_dir / "command.txt").read_text() if (run_dir / "command.txt").exists() else ""
    atomic_write_text(run_dir / "command.txt", old + f"# resumed: {command_text(command)}\n")


def read_config(run_dir: str | Path) -> dict[str, Any]:
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        raise RQError(f"{run_dir} is not a run directory (no config.yaml)")
    config = load_yaml_file(path, "run config")
    if not isinstance(config, dict):
        raise RQError(f"{path} is not a run's config (not a YAML mapping)")
    return config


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


def _curve_value(text: str | None, path: Path) -> int | float | None:
    """A learning-curve cell as written: ``11`` stays an int, ``0.5`` a float, empty is None."""
    if text in ("", "None", None):
        return None
    try:
        return int(text) if text.lstrip("-").isdigit() else float(text)
    except ValueError:
        raise RQError(
            f"{path}: {text[:40]!r} is not a number; the learning curve is damaged"
        ) from None


def read_curve(path: Path) -> list[dict]:
    if not Path(path).exists() or Path(path).stat().st_size == 0:
        return []
    text = read_text(path, "learning curve", limit=512 * 1024 * 1024)
    rows = list(csv.DictReader(io.StringIO(text)))
    return [{k: _curve_value(v, path) for k, v in row.items() if k is not None} for row in rows]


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
        self.close()

    def close(self) -> None:
        """Stop the bar (also when training ended with an exception)."""
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def save_model_atomic(model, path: Path) -> None:
    tmp = path.parent / f".{path.stem}.tmp.zip"
    model.save(tmp)
    tmp.replace(path)


def write_metrics(run_dir: Path, metrics: dict[str, Any]) -> None:
    """``metrics.json``, the end of a run: a claim taken by :func:`write_run_files` ends here."""
    atomic_write_json(Path(run_dir) / "metrics.json", metrics)
    release_run_lock(run_dir)


__all__ = [
    "CHECKPOINTS",
    "LOCK_NAME",
    "ChannelLogger",
    "RichProgress",
    "check_out_dir",
    "claim_run_dir",
    "holds_run",
    "lock_holder",
    "mark_started",
    "new_run_dir",
    "read_config",
    "read_curve",
    "release_run_lock",
    "run_lock",
    "save_model_atomic",
    "update_config",
    "versions_text",
    "write_curve",
    "write_metrics",
    "write_run_files",
]
