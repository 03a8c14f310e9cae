"""Policy evaluation: N seeded episodes on a task, per-episode records and a JSON summary.

``evaluate(model, task, addon, episodes=200, seed=0)`` runs episode ``i`` on an env reset
with ``seed + i`` (its action space seeded with ``seed + i`` too), so an episode's result
depends only on its seed, never on which env slot ran it or on ``n_envs``. Several envs run
side by side and one batched ``model.predict`` call serves all running envs at each step;
when an env's episode ends, it is reset with the seed of the next episode index. Cheap envs
(classic control, MuJoCo) run in this process; slow ones (highway-env: ``Task.family ==
"highway"``) in one worker process per env.

Batch-size invariance: CPU matrix products give results that depend (in the last bits) on
the batch size, which would make a batched run drift from a serial one on chaotic tasks.
``predict`` is therefore always called on batches of exactly ``PREDICT_BATCH`` rows (the
running envs' observations, padded with copies of the first one), so a row's action is
the same whichever and however many envs run beside it, and ``n_envs=K`` gives
bit-identical per-episode results to ``n_envs=1``. Stochastic evaluation
(``deterministic=False``) seeds numpy/torch/random with ``seed`` (and restores their state
afterwards): it is reproducible for a fixed ``n_envs``, but the random draws are shared
across envs, so its per-episode results do depend on ``n_envs``.

Per-episode record: ``RewardChannels``' ``info["rq_episode"]`` (``basic_return``,
``addon_return``, ``total_return``, ``length``, ``success``, the task's metrics) plus
``seed``. ``summarize`` reduces records to the JSON shape scripts rely on (see its doc).
"""

from __future__ import annotations

import csv
import io
import os
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.addons import AddOn, load_addon
from rqcli.checks import check_count, check_optional_count, check_seed
from rqcli.errors import RQError
from rqcli.eval_slots import EnvFactory, LocalSlot, RemoteSlot, mp_context, reset_seeded
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.normalization import ObsNormalizer
from rqcli.run_dirs import check_new_output
from rqcli.runtime import configure_torch
from rqcli.tasks import Task, get_task

__all__ = [
    "EVAL_SEED",
    "PREDICT_BATCH",
    "Policy",
    "as_policy",
    "evaluate",
    "rollout",
    "summarize",
    "summary_table",
    "write_eval_outputs",
]

PREDICT_BATCH = 16  # rows per predict call (see the module doc: batch-size invariance)
DEFAULT_LOCAL_ENVS = 16
# The evaluation episodes of rq eval, customize's final evaluation and rq compare: episode i is
# reset with EVAL_SEED + i, so every number rq prints for a model comes from the same episodes.
EVAL_SEED = 1_000_000
RETURN_KEYS = ("basic_return", "addon_return", "total_return", "length")

ProgressFn = Callable[[int, int], Any]  # progress(episodes_done, episodes_total)


# ---- the policy ------------------------------------------------------------------------------
class Policy:
    """A model with SB3's ``predict``, called on fixed-size batches (and optional obs normalization).

    ``act(observations, deterministic)`` takes a list of single observations and returns the
    list of their actions. ``obs_norm`` (VecNormalize statistics) is applied first.
    """

    def __init__(self, model, obs_norm: ObsNormalizer | None = None, source: str = ""):
        if not callable(getattr(model, "predict", None)):
            raise RQError(f"{type(model).__name__} has no predict(obs, deterministic=...) method")
        self.model, self.obs_norm, self.source = model, obs_norm, source

    def _normalize(self, obs):
        return obs if self.obs_norm is None else self.obs_norm(obs)

    def act(self, observations: list, deterministic: bool = True) -> list:
        actions: list = []
        for start in range(0, len(observations), PREDICT_BATCH):
            chunk = observations[start : start + PREDICT_BATCH]
            padded = chunk + [chunk[0]] * (PREDICT_BATCH - len(chunk))
            batch = self._normalize(_stack(padded))
            out = self.model.predict(batch, deterministic=deterministic)
            out = out[0] if isinstance(out, tuple) else out
            out = np.asarray(out)
            actions.extend(out[i] for i in range(len(chunk)))
        return actions


def _stack(observations: list):
    first = observations[0]
    if isinstance(first, dict):
        return {k: np.stack([o[k] for o in observations]) for k in first}
    return np.stack(observations)


def as_policy(model, task: Task) -> Policy:
    """A model object or a path to a zip (loaded with ``load_model``, space-checked) -> Policy.

    A ``vecnormalize.pkl`` next to the zip (as rl_zoo3 and SB3 write it) is applied to the
    observations, as :mod:`rqcli.priors` does for log-probabilities.
    """
    if isinstance(model, Policy):
        return model
    if isinstance(model, str | os.PathLike):
        from rqcli.serialization import load_model, model_stats
        from rqcli.sources import resolve_source

        source = resolve_source(model)
        loaded = load_model(source.zip, task)
        return Policy(loaded, obs_norm=model_stats(source.stats, loaded), source=str(source.zip))
    return Policy(model, source=type(model).__name__)


# ---- evaluation --------------------------------------------------------------------------
def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS, Windows)
        return os.cpu_count() or 1


def _resolve(task, addon) -> tuple[Task, AddOn | None]:
    task_obj = get_task(task) if isinstance(task, str) else task
    if not isinstance(task_obj, Task):
        raise RQError(f"expected a task name or Task, got {type(task).__name__}")
    if isinstance(addon, str | os.PathLike):
        addon = load_addon(addon, task_obj)
    return task_obj, addon


class _SeededRNG:
    """Seed random/numpy/torch for a block and restore their previous state afterwards."""

    def __init__(self, seed: int):
        self.seed = seed

    def __enter__(self):
        import torch

        self._state = (random.getstate(), np.random.get_state(), torch.random.get_rng_state())
        random.seed(self.seed)
        np.random.seed(self.seed)
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        import torch

        py, npy, th = self._state
        random.setstate(py)
        np.random.set_state(npy)
        torch.random.set_rng_state(th)
        return False


def evaluate(
    model,
    task: Task | str,
    addon: AddOn | str | os.PathLike | None = None,
    episodes: int = 200,
    seed: int = EVAL_SEED,
    n_envs: int | None = None,
    deterministic: bool = True,
    subprocess: bool | None = None,
    progress: ProgressFn | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes (episode ``i`` seeded ``seed + i``) and summarize them.

    ``model``: anything with SB3's ``predict(obs, deterministic=...)`` or a path to a zip.
    ``addon``: an AddOn, a path to an add-on file, or None (add-on return 0).
    ``n_envs``: envs run side by side (default: 16 in-process, one per CPU core in workers).
    ``subprocess``: None = auto (worker processes for the highway family), True/False forces.
    ``progress(done, total)`` is called after each finished episode.

    Returns ``{"summary": summarize(...), "episodes": [records ordered by seed],
    "settings": {...how it ran...}, "wall_time_s": float}``.
    """
    configure_torch()
    task_obj, addon_obj = _resolve(task, addon)
    episodes = check_count(episodes, "--episodes")
    seed = check_seed(seed)
    n_envs = check_optional_count(n_envs, "--n-envs")
    policy = as_policy(model, task_obj)

    use_workers = (task_obj.family == "highway") if subprocess is None else bool(subprocess)
    if n_envs is None:
        n_envs = _cpu_count() if use_workers else DEFAULT_LOCAL_ENVS
    n_envs = min(int(n_envs), episodes)
    use_workers = use_workers and n_envs > 1

    factory = EnvFactory(task_obj, addon_obj)
    start = time.perf_counter()
    slots: list = []
    try:
        ctx = mp_context() if use_workers else None
        for _ in range(n_envs):
            slots.append(RemoteSlot(factory, ctx) if use_workers else LocalSlot(factory))
        with _SeededRNG(seed):
            records = _run(slots, policy, episodes, seed, deterministic, progress)
    finally:
        for slot in slots:
            slot.close()
    wall = time.perf_counter() - start

    settings = {
        "task": task_obj.name,
        "env_id": task_obj.env_id,
        "addon": str(addon_obj.path) if addon_obj is not None else None,
        "model": policy.source,
        "obs_normalization": policy.obs_norm is not None,
        "episodes": episodes,
        "seed": seed,
        "seeds": [seed, seed + episodes - 1],
        "deterministic": bool(deterministic),
        "n_envs": n_envs,
        "subprocess": use_workers,
    }
    summary = summarize(records, task_obj)
    # how the numbers were obtained, printed with every table (rq eval, customize, compare)
    summary.update(
        seeds=settings["seeds"],
        deterministic=bool(deterministic),
        obs_normalization=settings["obs_normalization"],
    )
    return {
        "summary": summary,
        "episodes": records,
        "settings": settings,
        "wall_time_s": wall,
    }


def _run(
    slots: list,
    policy: Policy,
    episodes: int,
    seed: int,
    deterministic: bool,
    progress: ProgressFn | None,
) -> list[dict]:
    records: list[dict | None] = [None] * episodes
    episode_of: dict[int, int] = {}  # slot -> episode index it is running
    obs: dict[int, Any] = {}
    next_episode = 0
    done_count = 0

    def start(slot_ids: list[int]) -> None:
        nonlocal next_episode
        started = []
        for j in slot_ids:
            if next_episode < episodes:
                episode_of[j] = next_episode
                slots[j].reset_async(seed + next_episode)
                next_episode += 1
                started.append(j)
        for j in started:
            obs[j] = slots[j].wait()

    start(list(range(len(slots))))
    while episode_of:
        running = sorted(episode_of)
        actions = policy.act([obs[j] for j in running], deterministic)
        for j, action in zip(running, actions, strict=True):
            slots[j].step_async(action)
        finished = []
        for j in running:
            next_obs, done, summary = slots[j].wait()
            obs[j] = next_obs
            if done:
                i = episode_of.pop(j)
                records[i] = {"seed": seed + i, **(summary or {})}
                finished.append(j)
                done_count += 1
                if progress is not None:
                    progress(done_count, episodes)
        if finished:
            start(finished)
    return [r for r in records if r is not None]


def rollout(
    policy: Policy,
    env: gym.Env,
    seed: int,
    deterministic: bool = True,
    max_steps: int | None = None,
    on_step: Callable[[gym.Env, Any, dict | None], Any] | None = None,
) -> dict | None:
    """One episode on ``env`` reset with ``seed`` (same actions as ``evaluate``'s episode).

    ``on_step(env, obs, info)`` is called after the reset (``info`` None) and after every step.
    Returns the episode record, or None when ``max_steps`` cut the episode short.
    """
    obs = reset_seeded(env, seed)
    if on_step is not None:
        on_step(env, obs, None)
    steps = 0
    while max_steps is None or steps < max_steps:
        action = policy.act([obs], deterministic)[0]
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(env, obs, info)
        if terminated or truncated:
            return {"seed": seed, **info.get("rq_episode", {})}
    return None


# ---- summaries and outputs ---------------------------------------------------------------
def _stat(values: list) -> dict[str, float | None]:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None}
    arr = np.asarray(vals, dtype=np.float64)
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=0))}


def summarize(records: list[dict], task: Task | str) -> dict[str, Any]:
    """Per-episode records -> the summary JSON scripts rely on.

    ``{"task": name, "episodes": N, "success_rate": float | None, "basic_return": {"mean",
    "std"}, "addon_return": {...}, "total_return": {...}, "length": {...}, <metric>: {...}}``
    with one entry per task metric (``task.metrics``); std is the population std (ddof=0).
    ``success_rate`` is the mean of the records' ``success`` values that are not None, and
    None when the task defines no success (or there are no records); a statistic over no
    values is ``{"mean": None, "std": None}``.
    """
    task_obj = get_task(task) if isinstance(task, str) else task
    successes = [r.get("success") for r in records if r.get("success") is not None]
    out: dict[str, Any] = {
        "task": task_obj.name,
        "episodes": len(records),
        "success_rate": float(np.mean([float(s) for s in successes])) if successes else None,
    }
    for key in RETURN_KEYS:
        out[key] = _stat([r.get(key) for r in records])
    for metric in task_obj.metrics:
        out[metric.name] = _stat([r.get(metric.name) for r in records])
    return out


def _csv_columns(records: list[dict]) -> list[str]:
    columns = ["seed", *RETURN_KEYS, "success"]
    for r in records:
        columns += [k for k in r if k not in columns]
    return columns


def episodes_csv(records: list[dict]) -> str:
    """The records as CSV text (one row per episode; None as an empty cell)."""
    buf = io.StringIO()
    columns = _csv_columns(records)
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for r in records:
        writer.writerow({k: ("" if r.get(k) is None else r[k]) for k in columns})
    return buf.getvalue()


def write_eval_outputs(result: dict[str, Any], out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``metrics.json`` (the summary, exactly) and ``episodes.csv`` atomically to ``out_dir``."""
    out = check_new_output(out_dir, "rq eval")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RQError(f"cannot create --out {out}: {exc.strerror or exc}") from None
    metrics = atomic_write_json(out / "metrics.json", result["summary"])
    csv_path = atomic_write_text(out / "episodes.csv", episodes_csv(result["episodes"]))
    return {"metrics": metrics, "episodes": csv_path}


def summary_table(summary: dict[str, Any]):
    """A rich Table of a summary: one row per statistic, mean and std."""
    from rich.table import Table

    title = f"{summary['task']}: {summary['episodes']} episodes"
    if summary.get("success_rate") is not None:
        title += f", success {100 * summary['success_rate']:.1f}%"
    if summary.get("seeds"):
        first, last = summary["seeds"]
        mode = "deterministic" if summary.get("deterministic", True) else "stochastic"
        title += f"\n(episodes seeded {first}..{last}, {mode})"
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("std", justify="right")
    for key, value in summary.items():
        if isinstance(value, dict) and "mean" in value:
            mean, std = value["mean"], value["std"]
            table.add_row(
                key, "-" if mean is None else f"{mean:.4g}", "-" if std is None else f"{std:.4g}"
            )
    return table
