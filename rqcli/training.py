"""``rq train-prior`` (RL part): train a prior on the task's **basic** reward and write a run dir.

Algorithms: ``soft-dqn`` (ours, max-entropy DQN), and SB3's ``dqn``, ``ppo``, ``a2c``, ``sac``,
``td3``. Hyperparameters: ``rqcli/hyperparams/<algo>.yml`` keyed by task (appendix E.2), then
``--config`` and ``--hp``. Every resolved value is written to ``config.yaml``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from rqcli.channels import make_vec_env
from rqcli.config import algo_kwargs, resolve_hyperparams, schedule_specs, yaml_safe
from rqcli.errors import RQError
from rqcli.runs import (
    ChannelLogger,
    Checkpointer,
    RichProgress,
    new_run_dir,
    read_config,
    read_curve,
    save_model_atomic,
    write_curve,
    write_metrics,
    write_run_files,
)
from rqcli.runtime import configure_torch
from rqcli.tasks import Task, get_task

RL_ALGOS = ("soft-dqn", "dqn", "ppo", "a2c", "sac", "td3")
DISCRETE_ONLY = {"soft-dqn", "dqn"}
CONTINUOUS_ONLY = {"sac", "td3"}


@dataclass
class RunResult:
    run_dir: Path
    model_path: Path
    metrics: dict[str, Any]
    wall_time_s: float


def check_algo_fits(algo: str, task: Task) -> None:
    _, act_space = task.spaces()
    discrete = isinstance(act_space, gym.spaces.Discrete)
    if algo in DISCRETE_ONLY and not discrete:
        raise RQError(
            f"{algo} needs discrete actions, but task '{task.name}' has {act_space}; use sac, td3 or ppo"
        )
    if algo in CONTINUOUS_ONLY and discrete:
        raise RQError(
            f"{algo} needs continuous actions, but task '{task.name}' has {act_space}; use soft-dqn, dqn or ppo"
        )


def algo_class(algo: str):
    from rqcli.algos import ALGOS as classes

    if algo not in classes:
        raise RQError(
            f"unknown algorithm '{algo}'; choose one of {', '.join(RL_ALGOS)} (or --method gail/bc)"
        )
    return classes[algo]


def check_timesteps(timesteps: int | None, checkpoint_every: int | None = None) -> None:
    if timesteps is not None and int(timesteps) <= 0:
        raise RQError(f"--timesteps must be a positive number of env steps, got {timesteps}")
    if checkpoint_every is not None and int(checkpoint_every) < 1:
        raise RQError(f"--checkpoint-every must be at least 1 step, got {checkpoint_every}")


def build_callbacks(
    run_dir: Path,
    total: int,
    description: str,
    channel: str,
    progress: bool,
    checkpoint_every: int | None,
    curve: list[dict] | None = None,
    eval_env=None,
    eval_freq: int | None = None,
    eval_episodes: int = 10,
):
    from stable_baselines3.common.callbacks import CallbackList, EvalCallback

    logger_cb = ChannelLogger(curve=curve)
    cbs: list = [logger_cb]
    if progress:
        cbs.append(RichProgress(total, description, logger_cb, channel=channel))
    if checkpoint_every:
        cbs.append(Checkpointer(run_dir, checkpoint_every, logger_cb))
    if eval_env is not None and eval_freq:
        cbs.append(
            EvalCallback(
                eval_env,
                n_eval_episodes=eval_episodes,
                eval_freq=eval_freq,
                best_model_save_path=str(run_dir),
                log_path=str(run_dir / "eval"),
                deterministic=True,
                verbose=0,
            )
        )
    return CallbackList(cbs), logger_cb


def final_evaluation(
    model, task: Task, addon=None, episodes: int = 20, seed: int | None = None
) -> dict[str, Any]:
    """The run's final evaluation, on the episodes ``rq eval`` uses (``EVAL_SEED + i``)."""
    from rqcli.evaluation import EVAL_SEED, evaluate

    seed = EVAL_SEED if seed is None else seed
    result = evaluate(model, task, addon=addon, episodes=episodes, seed=seed)
    return result["summary"]


def train_prior(
    task: str | Task,
    algo: str,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    hp: list[str] | dict | None = None,
    config_file: str | Path | None = None,
    checkpoint_every: int | None = None,
    eval_episodes: int = 20,
    progress: bool = True,
    command: list[str] | None = None,
) -> RunResult:
    """Train an RL prior on the basic reward; returns the run directory and final metrics."""
    configure_torch()
    task = get_task(task) if isinstance(task, str) else task
    cls = algo_class(algo)
    if algo not in RL_ALGOS:
        raise RQError(f"'{algo}' is not a prior algorithm; choose one of {', '.join(RL_ALGOS)}")
    check_algo_fits(algo, task)
    check_timesteps(timesteps, checkpoint_every)
    hp_resolved = resolve_hyperparams(algo, task.name, config_file, hp)
    total = int(timesteps if timesteps is not None else hp_resolved.get("n_timesteps", 1e5))
    hp_resolved["n_timesteps"] = total
    n_envs = int(hp_resolved.get("n_envs", 1))
    run_dir = Path(out) if out else new_run_dir(runs_root, task.name, algo, seed)
    if out and (run_dir / "model.zip").exists():
        raise RQError(
            f"{run_dir} already holds a model.zip; choose another --out or use --resume {run_dir}"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    config = {
        "kind": "prior",
        "method": "rl",
        "task": task.name,
        "env_id": task.env_id,
        "algo": algo,
        "seed": seed,
        "timesteps": total,
        "channel": "basic",
        "hyperparams": yaml_safe(hp_resolved),
        "env_config": yaml_safe(task.config) if task.config else None,
        "checkpoint_every": checkpoint_every,
    }
    write_run_files(run_dir, config, command)
    env = make_vec_env(
        task, channel="basic", n_envs=n_envs, seed=seed, subprocess=task.family == "highway"
    )
    action_dim = env.action_space.shape[0] if isinstance(env.action_space, gym.spaces.Box) else None
    kwargs = algo_kwargs(hp_resolved, action_dim)
    policy = hp_resolved.get("policy", "MlpPolicy")
    try:
        model = cls(
            policy,
            env,
            seed=seed,
            verbose=0,
            tensorboard_log=str(run_dir / "tb"),
            device="cpu",
            **kwargs,
        )
    except TypeError as exc:
        raise RQError(f"bad hyperparameter for {algo}: {exc}") from None
    model.rq_hyperparams = (
        {"eval_freq": hp_resolved["eval_freq"]} if "eval_freq" in hp_resolved else {}
    )
    model.rq_schedules = schedule_specs(hp_resolved)
    return _learn(
        model,
        run_dir,
        task,
        total,
        seed,
        algo,
        progress,
        checkpoint_every,
        eval_episodes,
        reset=True,
        curve=None,
        addon=None,
        channel="basic",
    )


def _learn(
    model,
    run_dir: Path,
    task: Task,
    total: int,
    seed: int,
    algo: str,
    progress: bool,
    checkpoint_every: int | None,
    eval_episodes: int,
    reset: bool,
    curve: list[dict] | None,
    addon,
    channel: str,
    best_model: bool = True,
) -> RunResult:
    eval_env = None
    eval_freq = None
    if best_model:
        eval_env = make_vec_env(task, addon, channel=channel, n_envs=1, seed=seed + 100_000)
        n_envs = model.get_env().num_envs
        hp = getattr(model, "rq_hyperparams", {}) or {}
        every = int(hp.get("eval_freq", max(total // 10, 5000)))  # env steps between evaluations
        eval_freq = max(every // n_envs, 1)
    callbacks, logger_cb = build_callbacks(
        run_dir,
        total,
        f"{task.name} {algo}",
        channel,
        progress,
        checkpoint_every,
        curve=curve,
        eval_env=eval_env,
        eval_freq=eval_freq,
        eval_episodes=5,
    )
    freq = getattr(model, "train_freq", None)
    if freq is not None and hasattr(freq, "unit"):  # JSON copy: the zip's pickled one is never read
        model.rq_train_freq = [int(freq.frequency), str(freq.unit.value)]
    start = time.time()
    remaining = total - (0 if reset else model.num_timesteps)
    try:
        model.learn(
            total_timesteps=max(remaining, 0),
            callback=callbacks,
            reset_num_timesteps=reset,
            tb_log_name=algo,
            progress_bar=False,
        )
    except KeyboardInterrupt:
        from rqcli.runs import save_checkpoint

        save_checkpoint(model, run_dir / "checkpoints", logger_cb.curve)
        raise RQError(
            f"interrupted at {model.num_timesteps} steps; checkpoint saved, continue with --resume {run_dir}"
        ) from None
    wall = time.time() - start
    model_path = run_dir / "model.zip"
    save_model_atomic(model, model_path)
    write_curve(run_dir / "learning_curve.csv", logger_cb.curve)
    metrics = {
        "task": task.name,
        "algo": algo,
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "train_wall_time_s": round(wall, 2),
        "train_episodes": len(logger_cb.curve),
        "eval": final_evaluation(model, task, addon=addon, episodes=eval_episodes)
        if eval_episodes
        else None,
    }
    write_metrics(run_dir, metrics)
    return RunResult(run_dir, model_path, metrics, wall)


def resume(
    run_dir: str | Path,
    progress: bool = True,
    extra_timesteps: int | None = None,
    eval_episodes: int = 20,
) -> RunResult:
    """Continue an interrupted run from ``checkpoints/`` (model + replay buffer)."""
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    ckpt = run_dir / "checkpoints"
    if not (ckpt / "model.zip").exists():
        raise RQError(
            f"{run_dir} has no checkpoint to resume from (train with --checkpoint-every N)"
        )
    task = get_task(config["task"])
    algo = config["algo"]
    total = int(config["timesteps"]) + int(extra_timesteps or 0)
    if extra_timesteps:
        from rqcli.runs import write_run_files

        write_run_files(run_dir, {**config, "timesteps": total})
    n_envs = int(config.get("hyperparams", {}).get("n_envs", 1))
    addon = None
    if config.get("addon"):
        from rqcli.addons import load_addon

        addon = load_addon(config["addon"], task)
    channel = config.get("channel", "basic")
    env = make_vec_env(
        task,
        addon,
        channel=channel,
        n_envs=n_envs,
        seed=int(config["seed"]),
        subprocess=task.family == "highway",
    )
    from rqcli.serialization import load_model

    model = load_model(
        ckpt / "model.zip", task, algo=algo, env=env, tensorboard_log=str(run_dir / "tb")
    )
    if (ckpt / "replay_buffer.pkl").exists() and hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(ckpt / "replay_buffer.pkl")
    curve = read_curve(ckpt / "learning_curve.csv")
    result = _learn(
        model,
        run_dir,
        task,
        total,
        int(config["seed"]),
        algo,
        progress,
        config.get("checkpoint_every"),
        eval_episodes,
        reset=False,
        curve=curve,
        addon=addon,
        channel=channel,
        best_model=config.get("kind") == "prior",
    )
    if config.get("prior_scale"):
        result.metrics["prior_scale"] = config["prior_scale"]
        write_metrics(run_dir, result.metrics)
    return result
