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

from rqcli.algos.hooked_sac import set_actor_schedule
from rqcli.channels import make_vec_env
from rqcli.checkpoints import (
    Checkpointer,
    DivergenceGuard,
    SafeInterrupt,
    check_extension,
    diverged,
    interrupted,
    read_checkpoint,
    restore_in_flight,
    verify_checkpoint,
)
from rqcli.checks import check_count, check_run_record, check_seed
from rqcli.config import algo_kwargs, resolve_hyperparams, schedule_specs, yaml_safe
from rqcli.delivery import finish_resumed, last_weights, resumed_selection
from rqcli.errors import RQError
from rqcli.periodic_eval import PeriodicEval
from rqcli.replay_store import BUFFER_FILE, load_replay_buffer
from rqcli.runs import (
    CHECKPOINTS,
    ChannelLogger,
    RichProgress,
    claim_run_dir,
    mark_started,
    read_config,
    read_curve,
    run_lock,
    save_model_atomic,
    update_config,
    write_curve,
    write_metrics,
    write_run_files,
)
from rqcli.runtime import configure_torch, resolve_device
from rqcli.tasks import Task, get_task
from rqcli.warm_start import init_from as copy_weights
from rqcli.warm_start import rewarm, warm_class

DIVERGENCE_CHECK_EVERY = 1000  # env steps between checks of losses and parameters


@dataclass
class RunResult:
    run_dir: Path
    model_path: Path
    metrics: dict[str, Any]
    wall_time_s: float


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
    wall_before: float = 0.0,
):
    """Channel logging, progress, the divergence guard, Ctrl-C at a rollout's start,
    checkpoints and periodic evaluation (in the order SB3 calls them)."""
    from stable_baselines3.common.callbacks import CallbackList

    logger_cb = ChannelLogger(curve=curve)
    guard = DivergenceGuard(DIVERGENCE_CHECK_EVERY)
    cbs: list = [logger_cb]
    if progress:
        cbs.append(RichProgress(total, description, logger_cb, channel=channel))
    cbs += [guard, SafeInterrupt()]
    if checkpoint_every:
        cbs.append(
            Checkpointer(run_dir, checkpoint_every, logger_cb, guard=guard, wall_before=wall_before)
        )
    if eval_env is not None and eval_freq:
        cbs.append(
            PeriodicEval(  # SB3's EvalCallback, continued across --resume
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
    device: str = "cpu",
    init_from: str | Path | None = None,
) -> RunResult:
    """Train an RL prior on the basic reward; returns the run directory and final metrics.

    ``device``: torch device of the networks (``cpu``, ``cuda[:N]``, ``mps``, ``auto``).
    ``init_from``: a zip (or run directory) of the same algorithm whose weights start this run
    (rqcli/warm_start.py); recorded in config.yaml as ``init_from``."""
    configure_torch()
    seed = check_seed(seed)
    eval_episodes = check_count(eval_episodes, "--eval-episodes", minimum=0)
    device = resolve_device(device)
    task = get_task(task) if isinstance(task, str) else task
    from rqcli.algos import RL_ALGOS, algo_class, check_algo_fits

    cls = algo_class(algo)
    if init_from is not None:
        cls = warm_class(cls)
    if algo not in RL_ALGOS:
        raise RQError(f"'{algo}' is not a prior algorithm; choose one of {', '.join(RL_ALGOS)}")
    check_algo_fits(algo, task)
    check_timesteps(timesteps, checkpoint_every)
    hp_resolved = resolve_hyperparams(algo, task.name, config_file, hp)
    total = int(timesteps if timesteps is not None else hp_resolved.get("n_timesteps", 1e5))
    hp_resolved["n_timesteps"] = total
    n_envs = int(hp_resolved.get("n_envs", 1))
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
        "device": device,
    }
    with claim_run_dir(out, runs_root, task.name, algo, seed, command) as run_dir:
        # a set-up failure (bad --hp) removes what the claim made
        write_run_files(run_dir, config, command)
        env = make_vec_env(
            task, channel="basic", n_envs=n_envs, seed=seed, subprocess=task.family == "highway"
        )
        action_dim = (
            env.action_space.shape[0] if isinstance(env.action_space, gym.spaces.Box) else None
        )
        kwargs = algo_kwargs(hp_resolved, action_dim)
        policy = hp_resolved.get("policy", "MlpPolicy")
        try:
            model = cls(
                policy,
                env,
                seed=seed,
                verbose=0,
                tensorboard_log=str(run_dir / "tb"),
                device=device,
                **kwargs,
            )
        except (TypeError, ValueError, AssertionError) as exc:
            # SB3's own checks of its arguments (an unknown keyword, a value it rejects)
            raise RQError(f"bad hyperparameter for {algo}: {exc}; check --hp / --config") from None
        # the periodic evaluation's settings (rl_zoo3's --eval-freq / --eval-episodes)
        model.rq_hyperparams = {
            k: hp_resolved[k] for k in ("eval_freq", "eval_episodes") if k in hp_resolved
        }
        # schedules rebuilt from text on load; the zip names its task (rq eval needs no --task)
        model.rq_schedules, model.rq_task = schedule_specs(hp_resolved), task.name
        set_actor_schedule(model, hp_resolved, "SAC runs started with --init-from")
        if init_from is not None:
            config["init_from"] = copy_weights(model, init_from, task, algo)
            write_run_files(run_dir, config, command)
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
    extra_callbacks: list | None = None,
    wall_before: float = 0.0,
) -> RunResult:
    """Train ``model`` to ``total`` steps in ``run_dir`` (locked), then write model.zip, the
    learning curve and metrics.json. Ctrl-C saves a checkpoint and raises TrainingInterrupted
    (a KeyboardInterrupt: exit 130); a diverging run raises RQError, keeping the last good
    checkpoint (rqcli/checkpoints.py)."""
    with run_lock(run_dir, ends_claim=True):
        mark_started(run_dir)  # from here on a failure keeps the directory
        eval_env, eval_freq, periodic_episodes = None, None, 5
        if best_model:
            eval_env = make_vec_env(task, addon, channel=channel, n_envs=1, seed=seed + 100_000)
            n_envs = model.get_env().num_envs
            hp = getattr(model, "rq_hyperparams", {}) or {}
            # env steps between evaluations
            every = int(hp.get("eval_freq", max(total // 10, 5000)))
            eval_freq = max(every // n_envs, 1)
            periodic_episodes = int(hp.get("eval_episodes", 5))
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
            eval_episodes=periodic_episodes,
            wall_before=wall_before,
        )
        callbacks.callbacks.extend(extra_callbacks or [])  # e.g. EvalCurve (rqcli/eval_curve.py)
        freq = getattr(model, "train_freq", None)
        # JSON copy: the zip's pickled one is never read
        if freq is not None and hasattr(freq, "unit"):
            model.rq_train_freq = [int(freq.frequency), str(freq.unit.value)]
        guard, safe = (
            next(cb for cb in callbacks.callbacks if isinstance(cb, kind))
            for kind in (DivergenceGuard, SafeInterrupt)
        )
        start = time.time()
        remaining = total - (0 if reset else model.num_timesteps)
        safe.install()
        try:
            model.learn(
                total_timesteps=max(remaining, 0),
                callback=callbacks,
                reset_num_timesteps=reset,
                tb_log_name=algo,
                progress_bar=False,
            )
        except KeyboardInterrupt:
            wall = wall_before + time.time() - start
            raise interrupted(model, run_dir, logger_cb.curve, guard, safe.at_once, wall) from None
        except Exception:
            if guard.check() is None:  # e.g. sampling from NaN probabilities fails before a check
                raise
        finally:
            safe.restore()
            for cb in callbacks.callbacks:
                if isinstance(cb, RichProgress):
                    cb.close()
        if guard.check() is not None:
            raise diverged(guard, run_dir) from None
        wall = time.time() - start
        model_path = run_dir / "model.zip"
        save_model_atomic(model, model_path)
        write_curve(run_dir / "learning_curve.csv", logger_cb.curve)
        metrics = {
            "task": task.name,
            "algo": algo,
            "seed": seed,
            "timesteps": int(model.num_timesteps),
            # the run's, over every resumed segment (a resume reads it from the checkpoint)
            "train_wall_time_s": round(wall_before + wall, 2),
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
    prior: str | Path | None = None,
    addon: str | Path | None = None,
    command: list[str] | None = None,
) -> RunResult:
    """Continue an interrupted run from ``checkpoints/`` (model + replay buffer of one save,
    checked against ``state.json``). Refused: a finished run (it has model.zip) unless
    ``extra_timesteps`` extends it from its final checkpoint; a ``prior`` or ``addon`` other
    than the run's (by sha256 / definition); a recorded add-on file that changed since."""
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    check_run_record(config, f"{run_dir}/config.yaml")  # the fields below, of the right types
    if extra_timesteps is not None and int(extra_timesteps) < 0:
        raise RQError(f"extra timesteps must be >= 0, got {extra_timesteps}")
    with run_lock(run_dir, command):
        ckpt = run_dir / CHECKPOINTS
        state = read_checkpoint(ckpt)
        if state is None:
            raise RQError(
                f"{run_dir} has no checkpoint to resume from (train with --checkpoint-every N)"
            )
        task = get_task(config.get("task"), recorded_in=f"{run_dir / 'config.yaml'}")
        addon_obj = _resume_inputs(run_dir, config, task, prior, addon)
        if (run_dir / "model.zip").exists():  # finished: its last weights (a delivered run's too)
            from rqcli.zipdata import read_zip_data

            done = read_zip_data(last_weights(run_dir)).get("num_timesteps")
            check_extension(run_dir, state, done, extra_timesteps)
        total = int(config["timesteps"]) + int(extra_timesteps or 0)
        if extra_timesteps:
            update_config(run_dir, {**config, "timesteps": total}, command)
        hyperparams = config.get("hyperparams") or {}
        n_envs = int(hyperparams.get("n_envs", 1))
        channel = config.get("channel", "basic")
        # the same reward as before the interruption: omega r + r_R (full), r_R + c (residual)
        env = make_vec_env(
            task,
            addon_obj,
            channel=channel,
            n_envs=n_envs,
            seed=int(config["seed"]),
            subprocess=task.family == "highway",
            omega=float(config.get("omega") or 1.0),
            addon_offset=float(hyperparams.get("addon_offset") or 0.0),
        )
        from rqcli.serialization import load_model

        model = load_model(
            ckpt / "model.zip",
            task,
            algo=config["algo"],
            env=env,
            tensorboard_log=str(run_dir / "tb"),
        )
        if getattr(model, "replay_buffer", None) is not None:
            if not (ckpt / BUFFER_FILE).exists():
                raise RQError(
                    f"{ckpt} has no {BUFFER_FILE} (an older rq pickled it, which rq no longer "
                    "reads); start the run again with another --out"
                )
            load_replay_buffer(model.replay_buffer, ckpt / BUFFER_FILE)
        verify_checkpoint(model, state, ckpt)
        restore_in_flight(model, ckpt)
        if config.get("init_from"):
            model = rewarm(model)
        result = _learn(
            model,
            run_dir,
            task,
            total,
            int(config["seed"]),
            config["algo"],
            progress,
            config.get("checkpoint_every"),
            0 if config.get("select") else eval_episodes,  # then the delivered one is evaluated
            reset=False,
            curve=read_curve(ckpt / "learning_curve.csv"),
            addon=addon_obj,
            channel=channel,
            best_model=config.get("kind") == "prior",
            extra_callbacks=resumed_selection(config, run_dir, task, addon_obj, model),
            wall_before=float(state.get("train_wall_time_s") or 0.0),
        )
        finish_resumed(result, model, config, task, addon_obj, eval_episodes)
        return result


def _resume_inputs(run_dir: Path, config: dict, task: Task, prior, addon):
    """The run's add-on (loaded), after checking ``prior``/``addon`` (when given) and the
    recorded add-on file against what the run was trained with."""
    from rqcli.addons import load_recorded_addon
    from rqcli.serialization import file_hash

    new_run = "resume with the run's own, or start a new run with another --out"
    if prior is not None and not Path(prior).is_file():
        raise RQError(f"prior not found: {prior}")
    if prior is not None and file_hash(prior) != config.get("prior_sha256"):
        raise RQError(
            f"{prior} is not the prior of {run_dir} ({config.get('prior') or 'none'}, "
            f"sha256 {str(config.get('prior_sha256'))[:12]}); {new_run}"
        )
    if not config.get("addon"):
        if addon is not None:
            raise RQError(f"{run_dir} was trained without an add-on; resume it without one")
        return None
    addon_obj = load_recorded_addon(config["addon"], task, str(run_dir / "config.yaml"), addon)
    sha, definition = config.get("addon_sha256"), config.get("addon_definition")
    if (sha and file_hash(addon_obj.path) != sha) or (
        definition and addon_obj.describe() != definition
    ):
        raise RQError(
            f"the add-on {addon_obj.path} ({addon_obj.describe()}) is not the one {run_dir} was "
            f"trained with ({config['addon']}: {definition}); {new_run}"
        )
    return addon_obj
