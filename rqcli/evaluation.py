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
import multiprocessing as mp
import os
import random
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.tasks import Task, get_task

__all__ = [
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
RETURN_KEYS = ("basic_return", "addon_return", "total_return", "length")

ProgressFn = Callable[[int, int], Any]  # progress(episodes_done, episodes_total)


# ---- the policy ------------------------------------------------------------------------------
class Policy:
    """A model with SB3's ``predict``, called on fixed-size batches (and optional obs normalization).

    ``act(observations, deterministic)`` takes a list of single observations and returns the
    list of their actions. ``obs_rms``/``clip_obs`` apply VecNormalize statistics first.
    """

    def __init__(self, model, obs_rms=None, clip_obs: float = 10.0, source: str = ""):
        if not callable(getattr(model, "predict", None)):
            raise RQError(f"{type(model).__name__} has no predict(obs, deterministic=...) method")
        self.model, self.obs_rms, self.clip_obs, self.source = (
            model,
            obs_rms,
            float(clip_obs),
            source,
        )

    def _normalize(self, obs):
        if self.obs_rms is None:
            return obs
        # same formula as SB3's VecNormalize.normalize_obs
        return np.clip(
            (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8),
            -self.clip_obs,
            self.clip_obs,
        )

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
        from rqcli.models import load_model
        from rqcli.priors import _load_vecnormalize

        path = Path(model)
        loaded = load_model(path, task)
        obs_rms, clip = _load_vecnormalize(path)
        return Policy(loaded, obs_rms=obs_rms, clip_obs=clip, source=str(path))
    return Policy(model, source=type(model).__name__)


# ---- env slots: one env, stepped here or in a worker process ---------------------------------
class _EnvFactory:
    """Builds the channel-wrapped eval env; picklable by task name / add-on path (spawn)."""

    def __init__(self, task: Task, addon: AddOn | None, render_mode: str | None = None):
        self.task, self.addon, self.render_mode = task, addon, render_mode
        self.task_name = task.name
        self.addon_path = str(addon.path) if addon is not None else None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["task"] = state["addon"] = None  # Task holds lambdas: rebuild from names
        return state

    def __call__(self) -> gym.Env:
        task = self.task or get_task(self.task_name)
        addon = self.addon
        if addon is None and self.addon_path is not None:
            addon = load_addon(self.addon_path, task)
        return make_env(
            task,
            addon,
            channel="total" if addon else "basic",
            monitor=False,
            render_mode=self.render_mode,
        )


def _reset(env: gym.Env, seed: int):
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    return obs


def _step(env: gym.Env, action):
    obs, _, terminated, truncated, info = env.step(action)
    done = bool(terminated or truncated)
    return obs, done, (info.get("rq_episode") if done else None)


class _LocalSlot:
    def __init__(self, factory: _EnvFactory):
        self.env = factory()
        self._pending: Any = None

    def reset_async(self, seed: int) -> None:
        self._pending = ("reset", seed)

    def step_async(self, action) -> None:
        self._pending = ("step", action)

    def wait(self):
        cmd, arg = self._pending
        self._pending = None
        return _reset(self.env, arg) if cmd == "reset" else _step(self.env, arg)

    def close(self) -> None:
        self.env.close()


def _worker(conn, factory: _EnvFactory) -> None:
    env = None
    try:
        env = factory()
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            result = _reset(env, arg) if cmd == "reset" else _step(env, arg)
            conn.send(("ok", result))
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception as exc:  # noqa: BLE001  (sent to the parent, raised there)
        tb = traceback.format_exc()
        try:
            conn.send(("error", (exc, tb)))
        except Exception:  # noqa: BLE001  (the exception itself does not pickle)
            conn.send(("error", (None, tb)))
    finally:
        if env is not None:
            env.close()
        conn.close()


class _RemoteSlot:
    def __init__(self, factory: _EnvFactory, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, factory), daemon=True)
        self.proc.start()
        child.close()
        self._started = False

    def _recv(self):
        try:
            status, payload = self.conn.recv()
        except EOFError:
            raise RuntimeError(
                f"env worker process {self.proc.pid} died (exit code {self.proc.exitcode})"
            ) from None
        if status == "error":
            exc, tb = payload
            if isinstance(exc, RQError):
                raise exc
            raise RuntimeError(f"env worker process failed:\n{tb}")
        return payload

    def _ensure_started(self) -> None:
        if not self._started:
            self._recv()  # the worker's "env built" message (or its error)
            self._started = True

    def reset_async(self, seed: int) -> None:
        self._ensure_started()
        self.conn.send(("reset", seed))

    def step_async(self, action) -> None:
        self.conn.send(("step", action))

    def wait(self):
        return self._recv()

    def close(self) -> None:
        try:
            if self.proc.is_alive():
                self.conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=5)
        self.conn.close()


def _mp_context():
    # fork: workers inherit the task and add-on objects (no re-import, no pickling); they only
    # step envs (numpy), never torch. Elsewhere spawn, rebuilding the env from names.
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")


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
    seed: int = 0,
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
    task_obj, addon_obj = _resolve(task, addon)
    if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer) or episodes < 1:
        raise RQError(f"--episodes must be a positive integer, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise RQError(f"--seed must be a non-negative integer, got {seed!r}")
    if n_envs is not None and (
        isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1
    ):
        raise RQError(f"--n-envs must be a positive integer, got {n_envs!r}")
    episodes, seed = int(episodes), int(seed)
    policy = as_policy(model, task_obj)

    use_workers = (task_obj.family == "highway") if subprocess is None else bool(subprocess)
    if n_envs is None:
        n_envs = _cpu_count() if use_workers else DEFAULT_LOCAL_ENVS
    n_envs = min(int(n_envs), episodes)
    use_workers = use_workers and n_envs > 1

    factory = _EnvFactory(task_obj, addon_obj)
    start = time.perf_counter()
    slots: list = []
    try:
        ctx = _mp_context() if use_workers else None
        for _ in range(n_envs):
            slots.append(_RemoteSlot(factory, ctx) if use_workers else _LocalSlot(factory))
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
        "obs_normalization": policy.obs_rms is not None,
        "episodes": episodes,
        "seed": seed,
        "seeds": [seed, seed + episodes - 1],
        "deterministic": bool(deterministic),
        "n_envs": n_envs,
        "subprocess": use_workers,
    }
    return {
        "summary": summarize(records, task_obj),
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
    obs = _reset(env, seed)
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
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RQError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    metrics = atomic_write_json(out / "metrics.json", result["summary"])
    csv_path = atomic_write_text(out / "episodes.csv", episodes_csv(result["episodes"]))
    return {"metrics": metrics, "episodes": csv_path}


def summary_table(summary: dict[str, Any]):
    """A rich Table of a summary: one row per statistic, mean and std."""
    from rich.table import Table

    title = f"{summary['task']}: {summary['episodes']} episodes"
    if summary.get("success_rate") is not None:
        title += f", success {100 * summary['success_rate']:.1f}%"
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
