"""Imitation priors with the ``imitation`` library: demonstrations, GAIL and BC.

- ``collect_demos``: roll out an expert zip on the task (basic channel) and save the
  trajectories in imitation's format (a HuggingFace dataset dir; read back without pickles by
  ``rqcli.demos_io``).
- ``train_gail``: GAIL (appendix E.2, Table 3 defaults) whose generator is the expert's
  algorithm family (SAC, PPO or soft-DQN) with that family's hyperparameters for the task.
- ``train_bc``: imitation's BC on a PPO policy, so the result is a PPO zip.

Every output is an SB3 zip (``model.zip``) that ``rq customize`` uses as a prior.

Variable-length episodes (CartPole, MountainCar, parking end early): we pass imitation's
``allow_variable_horizon=True`` rather than a fixed-horizon (absorbing-state) wrapper, which
would change the env the prior acts in, its episode ends and so our success criteria and
metrics. What variable horizons do bias is the sign of GAIL's per-step reward (D = the
discriminator's probability that (s, a) is the expert's):

- ``-log(1 - D)`` (imitation's default) is >= 0, so every extra step pays: right when an
  episode ends on *failure* (CartPole falls, a crash, a MuJoCo fall), fatal when it ends at the
  *goal* -- measured: the MountainCar GAIL prior learned to push left for all 999 steps (0%).
- ``log D`` (the original GAIL paper's cost) is <= 0, so every extra step costs and ending
  at the goal pays, which is right for goal-terminated tasks (MountainCar, parking).

Both are increasing in D, so they imitate the same occupancy; the task's ``terminates_at``
picks one (``gail_reward: positive|negative`` in the GAIL hyperparameters overrides it).
"""

from __future__ import annotations

import contextlib
import time
import types
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.channels import make_vec_env
from rqcli.checks import check_count, check_seed
from rqcli.config import algo_kwargs, resolve_hyperparams, schedule_specs, yaml_safe
from rqcli.demos_io import load_demos, save_demos
from rqcli.errors import RQError
from rqcli.run_dirs import check_new_output
from rqcli.runs import new_run_dir, save_model_atomic, write_metrics, write_run_files
from rqcli.serialization import detect_algo, load_model, read_zip_data
from rqcli.tasks import Task, get_task
from rqcli.training import RunResult, check_timesteps, final_evaluation

GEN_FAMILIES = {
    "soft-dqn": "soft-dqn",
    "dqn": "soft-dqn",
    "sac": "sac",
    "ppo": "ppo",
    "a2c": "ppo",
    "td3": "sac",
    "residual-dqn": "soft-dqn",
    "residual-sac": "sac",
}


def collect_demos(
    expert: str | Path,
    task: str | Task,
    episodes: int,
    seed: int = 0,
    deterministic: bool = True,
    out: str | Path | None = None,
):
    """Roll out ``expert`` for ``episodes`` episodes; returns imitation TrajectoryWithRew list."""
    from imitation.data import rollout

    task = get_task(task) if isinstance(task, str) else task
    episodes = check_count(episodes, "--episodes (demonstration episodes)")
    seed = check_seed(seed)
    if out is not None:
        check_new_output(out, "rq demos")  # before the rollouts, not after
    model = load_model(expert, task)
    venv = make_vec_env(task, channel="basic", n_envs=1, seed=seed)
    trajs = rollout.rollout(
        model,
        venv,
        rollout.make_sample_until(min_episodes=episodes),
        rng=np.random.default_rng(seed),
        unwrap=False,
        exclude_infos=True,
        deterministic_policy=deterministic,
        verbose=False,
    )
    trajs = list(trajs)[:episodes]
    if out is not None:
        save_demos(trajs, out)
    return trajs


def demo_stats(trajs) -> dict[str, Any]:
    lengths = [len(t.acts) for t in trajs]
    returns = [float(np.sum(t.rews)) for t in trajs]
    return {
        "episodes": len(trajs),
        "transitions": int(sum(lengths)),
        "mean_length": float(np.mean(lengths)),
        "mean_return": float(np.mean(returns)),
    }


def _check_demo_spaces(trajs, task: Task, source: str) -> None:
    obs_space, act_space = task.spaces()
    obs_shape = np.asarray(trajs[0].obs).shape[1:]
    if tuple(obs_shape) != tuple(obs_space.shape):
        raise RQError(
            f"demonstrations {source} have observations of shape {obs_shape}, task '{task.name}' needs {obs_space.shape}"
        )


def _demos(task: Task, expert, demos, demo_episodes: int, seed: int):
    if demos is not None:
        trajs = load_demos(demos)
        source = str(demos)
    elif expert is not None:
        trajs = collect_demos(expert, task, demo_episodes, seed=seed)
        source = str(expert)
    else:
        raise RQError("imitation needs --expert EXPERT.zip or --demos FILE")
    _check_demo_spaces(trajs, task, source)
    return trajs


def _start_run(task, method, seed, out, runs_root, config, command) -> Path:
    run_dir = Path(out) if out else new_run_dir(runs_root, task.name, method, seed)
    if out and (run_dir / "model.zip").exists():
        raise RQError(f"{run_dir} already holds a model.zip; choose another --out")
    write_run_files(run_dir, config, command)
    return run_dir


def train_gail(
    task: str | Task,
    expert: str | Path | None = None,
    demos: str | Path | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    out=None,
    runs_root="runs",
    hp=None,
    config_file=None,
    gen_algo: str | None = None,
    progress: bool = True,
    eval_episodes: int = 20,
    command=None,
) -> RunResult:
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util.networks import RunningNorm

    task = get_task(task) if isinstance(task, str) else task
    check_timesteps(timesteps)
    seed = check_seed(seed)
    ghp = resolve_hyperparams("gail", task.name, config_file, hp)
    total = int(timesteps if timesteps is not None else ghp.get("n_timesteps", 1e5))
    if gen_algo is None:
        if expert is None:
            raise RQError("with --demos, say which generator to use: --gen-algo soft-dqn|sac|ppo")
        gen_algo = GEN_FAMILIES.get(detect_algo(read_zip_data(expert)), "ppo")
    from rqcli.algos import algo_class

    cls = algo_class(gen_algo)
    gen_hp = resolve_hyperparams(gen_algo, task.name)
    if gen_algo == "sac" and gen_hp.get("use_sde"):
        # imitation 1.0.1's adversarial trainer asserts a plain squashed-Gaussian SAC actor
        # (it evaluates generator log-probs every discriminator batch), so no gSDE here.
        gen_hp["use_sde"] = False
    trajs = _demos(task, expert, demos, int(ghp.get("demo_episodes", 100)), seed)
    venv = make_vec_env(task, channel="basic", n_envs=int(gen_hp.get("n_envs", 1)), seed=seed)
    action_dim = (
        venv.action_space.shape[0] if isinstance(venv.action_space, gym.spaces.Box) else None
    )
    gen = cls(
        gen_hp.get("policy", "MlpPolicy"),
        venv,
        seed=seed,
        verbose=0,
        device="cpu",
        **algo_kwargs(gen_hp, action_dim),
    )
    on_policy = gen_algo in ("ppo", "a2c")
    # imitation trains whole rounds (one generator rollout each, n_steps x n_envs for PPO/A2C):
    # the budget is rounded up to whole rounds, and the steps trained are the ones recorded.
    round_steps = (
        gen.n_steps * venv.num_envs if on_policy else int(ghp.get("gen_train_timesteps", 2048))
    )
    trained = -(-total // round_steps) * round_steps
    config = {
        "kind": "prior",
        "method": "gail",
        "task": task.name,
        "env_id": task.env_id,
        "algo": gen_algo,
        "seed": seed,
        "timesteps": trained,
        "timesteps_requested": total,
        "gail_round_steps": round_steps,
        "expert": str(expert) if expert else None,
        "demos": str(demos) if demos else None,
        "demo_stats": demo_stats(trajs),
        "gail": yaml_safe(ghp),
        "generator_hyperparams": yaml_safe(gen_hp),
        "variable_horizon": "imitation allow_variable_horizon=True (see rqcli/imitation_priors.py)",
    }
    reward_sign = gail_reward_sign(task, ghp)
    config["gail_reward"] = reward_sign
    run_dir = _start_run(task, "gail", seed, out, runs_root, config, command)
    gen.rq_schedules = schedule_specs(gen_hp)  # rebuilt from text on load
    reward_net = BasicRewardNet(
        venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm
    )
    # a batch can't exceed the demonstrations (tiny test runs); recorded in metrics.json
    demo_batch_size = min(int(ghp.get("demo_batch_size", 1024)), demo_stats(trajs)["transitions"])
    import logging

    logging.getLogger("imitation").setLevel(logging.ERROR)
    gail = _gail_class(reward_sign)(
        demonstrations=trajs,
        demo_batch_size=demo_batch_size,
        gen_replay_buffer_capacity=int(ghp.get("gen_replay_buffer_capacity", 2048)),
        n_disc_updates_per_round=int(ghp.get("n_disc_updates_per_round", 4)),
        venv=venv,
        gen_algo=gen,
        reward_net=reward_net,
        allow_variable_horizon=True,
        gen_train_timesteps=None if on_policy else round_steps,
        log_dir=str(run_dir / "gail_logs"),
        init_tensorboard=False,
        custom_logger=_quiet_logger(run_dir / "gail_logs"),
    )
    bar = _RoundProgress(trained, f"{task.name} gail/{gen_algo}") if progress else None
    start = time.time()
    with _without_imitation_tqdm():  # rq's bar replaces imitation's per-round tqdm bar
        gail.train(trained, callback=(lambda rnd: bar.update(gen.num_timesteps)) if bar else None)
    if bar:
        bar.close()
    wall = time.time() - start
    model_path = run_dir / "model.zip"
    save_model_atomic(gen, model_path)
    metrics = {
        "task": task.name,
        "method": "gail",
        "algo": gen_algo,
        "seed": seed,
        "timesteps": int(gen.num_timesteps),
        "train_wall_time_s": round(wall, 2),
        "demo_stats": demo_stats(trajs),
        "demo_batch_size": demo_batch_size,
        "gail_reward": reward_sign,
        "eval": final_evaluation(gen, task, episodes=eval_episodes) if eval_episodes else None,
    }
    write_metrics(run_dir, metrics)
    return RunResult(run_dir, model_path, metrics, wall)


def gail_reward_sign(task: Task, ghp: dict) -> str:
    """'positive' = -log(1 - D) >= 0 (failure-terminated tasks), 'negative' = log D <= 0 (goal)."""
    sign = ghp.get("gail_reward") or ("negative" if task.terminates_at == "goal" else "positive")
    if sign not in ("positive", "negative"):
        raise RQError(f"gail_reward must be 'positive' or 'negative', got {sign!r}")
    return sign


def _gail_class(sign: str):
    """imitation's GAIL, or a subclass whose generator reward is log D instead of -log(1 - D)."""
    from imitation.algorithms.adversarial.gail import GAIL

    if sign == "positive":
        return GAIL
    import torch.nn.functional as F
    from imitation.rewards.reward_nets import RewardNet

    class LogDReward(RewardNet):
        # r = log D = log sigmoid(logit): <= 0, so a longer episode never pays by itself
        def __init__(self, base: RewardNet):
            super().__init__(base.observation_space, base.action_space, base.normalize_images)
            self.base = base

        def forward(self, state, action, next_state, done):
            return F.logsigmoid(self.base.forward(state, action, next_state, done))

    class GoalGAIL(GAIL):
        @property
        def reward_train(self) -> RewardNet:
            if not hasattr(self, "_log_d_reward"):
                self._log_d_reward = LogDReward(self._processed_reward.base)
            return self._log_d_reward

        @property
        def reward_test(self) -> RewardNet:
            return self.reward_train

    return GoalGAIL


@contextlib.contextmanager
def _without_imitation_tqdm():
    """imitation's adversarial trainer draws its own tqdm bar per round; silence it there only."""
    from imitation.algorithms.adversarial import common

    real = common.tqdm
    common.tqdm = types.SimpleNamespace(tqdm=lambda iterable, **_: iterable)
    try:
        yield
    finally:
        common.tqdm = real


def train_bc(
    task: str | Task,
    expert=None,
    demos=None,
    seed: int = 0,
    out=None,
    runs_root="runs",
    hp=None,
    config_file=None,
    progress: bool = True,
    eval_episodes: int = 20,
    command=None,
) -> RunResult:
    from imitation.algorithms.bc import BC
    from stable_baselines3 import PPO

    task = get_task(task) if isinstance(task, str) else task
    seed = check_seed(seed)
    bhp = resolve_hyperparams("bc", task.name, config_file, hp)
    trajs = _demos(task, expert, demos, int(bhp.get("demo_episodes", 100)), seed)
    config = {
        "kind": "prior",
        "method": "bc",
        "task": task.name,
        "env_id": task.env_id,
        "algo": "ppo",
        "seed": seed,
        "expert": str(expert) if expert else None,
        "demos": str(demos) if demos else None,
        "demo_stats": demo_stats(trajs),
        "bc": yaml_safe(bhp),
    }
    run_dir = _start_run(task, "bc", seed, out, runs_root, config, command)
    venv = make_vec_env(task, channel="basic", n_envs=1, seed=seed)
    kwargs = algo_kwargs({k: v for k, v in bhp.items() if k == "policy_kwargs"})
    # BC trains an SB3 ActorCriticPolicy in place: wrap it in PPO so the output is a PPO zip
    ppo = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    from imitation.data import rollout

    bc = BC(
        observation_space=venv.observation_space,
        action_space=venv.action_space,
        rng=np.random.default_rng(seed),
        policy=ppo.policy,
        demonstrations=rollout.flatten_trajectories(trajs),
        batch_size=min(int(bhp.get("batch_size", 64)), demo_stats(trajs)["transitions"]),
        device="cpu",
        custom_logger=_quiet_logger(run_dir / "bc_logs"),
    )
    start = time.time()
    bc.train(n_epochs=int(bhp.get("n_epochs", 10)), progress_bar=progress, log_interval=10**9)
    wall = time.time() - start
    model_path = run_dir / "model.zip"
    save_model_atomic(ppo, model_path)
    metrics = {
        "task": task.name,
        "method": "bc",
        "algo": "ppo",
        "seed": seed,
        "train_wall_time_s": round(wall, 2),
        "demo_stats": demo_stats(trajs),
        "eval": final_evaluation(ppo, task, episodes=eval_episodes) if eval_episodes else None,
    }
    write_metrics(run_dir, metrics)
    return RunResult(run_dir, model_path, metrics, wall)


def _quiet_logger(folder: Path):
    """imitation's logger writing CSV + TensorBoard to the run dir instead of tables on stdout."""
    from imitation.util import logger as imit_logger

    return imit_logger.configure(str(folder), format_strs=["csv", "tensorboard"])


class _RoundProgress:
    def __init__(self, total: int, description: str):
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self._p = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("steps ETA"),
            TimeRemainingColumn(),
        )
        self._p.start()
        self._t = self._p.add_task(description, total=total)

    def update(self, steps: int) -> None:
        self._p.update(self._t, completed=steps)

    def close(self) -> None:
        self._p.stop()
