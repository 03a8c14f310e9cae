"""``rq customize``: residual Q-learning on any SB3 prior, trained on the add-on channel only.

Discrete actions -> :class:`~rqcli.algos.residual_dqn.ResidualSoftDQN`; continuous ->
:class:`~rqcli.algos.residual_sac.ResidualSAC`. Defaults: appendix Table 4 (``residual.yml``)
for omega', alpha_hat and the warm start; every other hyperparameter is the prior's (its run
directory's ``config.yaml`` when it was trained by ``rq``, else the task's entry for the
algorithm family in ``rqcli/hyperparams``).

Prior-term scale. The customized policy is pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat);
equivalently it maximizes the return of ``r_R + omega' log pi`` (appendix F.3). Before
training we measure on states visited by the prior:

- ``prior_gap``: median over states of ``log pi(best|s) - mean_{a != best} log pi(a|s)``
  (continuous: the prior's mode against uniform actions in [-1, 1]);
- ``addon_range``: the 5-95 % range of the per-step add-on reward on those rollouts
  (prior actions mixed with 30 % uniform actions, so alternatives are seen).

``ratio = omega' * prior_gap / addon_range``. Above 10 the prior term dominates any add-on
signal and customization will barely move the policy: we warn. Below 0.3 the add-on outweighs
what the prior knows of the basic task and the policy may give it up: we warn too (measured on
parking at a tenth of the paper's budget: ratio 0.16 lost the basic task, 21.5 % success vs the
prior's 100 %; ratio 1 kept it; benchmarks/results/reproduce-parking*.md). ``--omega-prime auto`` picks
``omega' = AUTO_RATIO * addon_range / prior_gap`` (capped at alpha_hat), i.e. the prior's
preference between actions is worth ``AUTO_RATIO`` (= 1) step of the add-on's range. Measured
(benchmarks/results/customize.md, plain SB3 PPO CartPole prior, 5e4 steps): at ratio 134, 13
and 5 the policy did not move; at ratio 1.3 it did. Soft-DQN priors customized well at 3-14.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env, make_vec_env
from rqcli.config import algo_kwargs, resolve_hyperparams, yaml_safe
from rqcli.errors import RQError
from rqcli.models import file_hash
from rqcli.priors import PriorPolicy, load_prior
from rqcli.runs import new_run_dir, write_run_files
from rqcli.tasks import Task, get_task
from rqcli.training import RunResult, _learn, check_timesteps

AUTO_RATIO = 1.0
WARN_RATIO = 10.0
WEAK_RATIO = 0.3
DQN_FAMILY = {"soft-dqn", "dqn", "residual-dqn"}
SAC_FAMILY = {"sac", "residual-sac"}
_DROP_FROM_PRIOR = {"alpha", "ent_coef", "n_envs", "n_timesteps", "eval_freq"}


@dataclass
class PriorScale:
    prior_gap: float
    addon_range: float
    omega_prime: float
    ratio: float
    states: int
    auto: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "prior_gap": self.prior_gap,
            "addon_range": self.addon_range,
            "omega_prime": self.omega_prime,
            "prior_term": self.omega_prime * self.prior_gap,
            "ratio": self.ratio,
            "states": self.states,
            "auto": self.auto,
            "auto_ratio": AUTO_RATIO,
            "warn_ratio": WARN_RATIO,
            "weak_ratio": WEAK_RATIO,
        }

    @property
    def dominated(self) -> bool:
        """The prior term swamps the add-on: customization will barely move the policy."""
        return self.ratio > WARN_RATIO

    @property
    def weak(self) -> bool:
        """The add-on swamps the prior term: the basic task may be given up."""
        return self.ratio < WEAK_RATIO


def infer_task(prior_path: Path, addon_path: str | Path | None, task: str | None) -> Task:
    if task:
        return get_task(task)
    cfg = prior_path.parent / "config.yaml"
    if cfg.exists():
        import yaml

        name = (yaml.safe_load(cfg.read_text()) or {}).get("task")
        if name:
            return get_task(name)
    if addon_path is not None:
        addon = load_addon(addon_path)
        if addon.task:
            return get_task(addon.task)
    raise RQError("cannot tell the task: pass --task T (or --env ID)")


def prior_run_hyperparams(prior_path: Path) -> tuple[str | None, dict]:
    cfg = prior_path.parent / "config.yaml"
    if not cfg.exists():
        return None, {}
    import yaml

    data = yaml.safe_load(cfg.read_text()) or {}
    algo = data.get("algo")
    hp = data.get("hyperparams") or data.get("generator_hyperparams") or {}
    return algo, dict(hp)


def measure_prior_scale(
    prior: PriorPolicy,
    task: Task,
    addon: AddOn,
    omega_prime: float | str,
    alpha_hat: float | str,
    steps: int = 1000,
    seed: int = 0,
) -> PriorScale:
    """Sample states with the prior (30 % uniform actions) and compare omega' log pi to r_R."""
    env = make_env(task, addon, channel="addon", monitor=False)
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    states, addons = [], []
    steps = min(steps, 200) if task.family == "highway" else steps
    for _ in range(steps):
        states.append(np.asarray(obs))
        if rng.random() < 0.3:
            action = env.action_space.sample()
        else:
            action, _ = prior.predict(np.asarray(obs)[None], deterministic=False)
            action = action[0]
        obs, r, term, trunc, _ = env.step(action)
        addons.append(float(r))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    batch = np.stack(states).astype(np.float32)
    gap = _prior_gap(prior, batch, rng)
    lo, hi = np.percentile(addons, [5, 95])
    addon_range = float(hi - lo) if hi > lo else float(np.max(np.abs(addons)) or 1.0)
    auto = omega_prime == "auto"
    if auto:
        cap = float(alpha_hat) if not isinstance(alpha_hat, str) else 1.0
        w = float(np.clip(AUTO_RATIO * addon_range / max(gap, 1e-8), 1e-4, cap))
    else:
        w = float(omega_prime)
    return PriorScale(
        prior_gap=gap,
        addon_range=addon_range,
        omega_prime=w,
        ratio=w * gap / max(addon_range, 1e-12),
        states=len(states),
        auto=auto,
    )


def _prior_gap(prior: PriorPolicy, batch: np.ndarray, rng: np.random.Generator) -> float:
    with th.no_grad():
        if prior.discrete:
            lp = prior.log_prob_all(batch).cpu().numpy()
            best = lp.max(axis=1)
            n = lp.shape[1]
            others = (lp.sum(axis=1) - best) / max(n - 1, 1)
            return float(np.median(best - others))
        mode, _ = prior.predict(batch, deterministic=True)
        low, high = prior.action_space.low, prior.action_space.high
        mode_n = np.clip(2.0 * (mode - low) / (high - low) - 1.0, -1, 1).astype(np.float32)
        lp_mode = prior.log_prob(batch, mode_n).cpu().numpy()
        k = 16
        dim = mode_n.shape[1]
        uni = rng.uniform(-1, 1, size=(k, len(batch), dim)).astype(np.float32)
        lp_uni = np.stack([prior.log_prob(batch, uni[i]).cpu().numpy() for i in range(k)])
        return float(np.median(lp_mode - lp_uni.mean(axis=0)))


def customize(
    prior: str | Path,
    addon: str | Path,
    task: str | Task | None = None,
    omega_prime: float | str | None = None,
    alpha_hat: float | str | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    hp: list[str] | dict | None = None,
    config_file: str | Path | None = None,
    prior_temperature: float | None = None,
    prior_std: float | None = None,
    warmstart_steps: int | None = None,
    warmstart_scale: float | None = None,
    checkpoint_every: int | None = None,
    eval_episodes: int = 20,
    progress: bool = True,
    command: list[str] | None = None,
    on_scale=None,
    method: str = "residual",
    omega: float = 1.0,
) -> RunResult:
    """Customize ``prior`` to ``addon`` by residual Q-learning; returns the run directory.

    ``method`` selects a baseline of appendix F instead (``greedy``, ``kl-reward``,
    ``likelihood-reward``) or ``full`` (RL from scratch on ``omega * r + r_R``), all with the
    same hyperparameters and budget, for ``rq compare``.
    """
    from rqcli.baselines import METHOD_ALGOS

    if method not in METHOD_ALGOS:
        raise RQError(f"unknown method '{method}'; choose one of {', '.join(METHOD_ALGOS)}")
    prior_path = Path(prior)
    if not prior_path.exists():
        raise RQError(f"prior not found: {prior}")
    task = task if isinstance(task, Task) else infer_task(prior_path, addon, task)
    check_timesteps(timesteps, checkpoint_every)
    addon_obj = load_addon(addon, task)
    prior_obj = load_prior(prior_path, task, temperature=prior_temperature, std=prior_std)
    discrete = prior_obj.discrete
    algo = METHOD_ALGOS[method][0 if discrete else 1]
    channel = "total" if method == "full" else "addon"
    family = "soft-dqn" if discrete else "sac"

    # hyperparameters: the prior's own (same family) or the task's entry for the family, then Table 4
    prior_algo, prior_hp = prior_run_hyperparams(prior_path)
    same_family = prior_algo in (DQN_FAMILY if discrete else SAC_FAMILY)
    base = prior_hp if same_family and prior_hp else resolve_hyperparams(family, task.name)
    hp_all = {k: v for k, v in base.items() if k not in _DROP_FROM_PRIOR}
    hp_all["n_timesteps"] = base.get("n_timesteps", 1e5)
    hp_all.update(resolve_hyperparams("residual", task.name))
    hp_all.update(resolve_hyperparams("__none__", task.name, config_file, hp))
    for key, value in (
        ("omega_prime", omega_prime),
        ("alpha_hat", alpha_hat),
        ("warmstart_steps", warmstart_steps),
        ("warmstart_scale", warmstart_scale),
    ):
        if value is not None:
            hp_all[key] = value
    w = hp_all.get("omega_prime", 1.0)
    if w == "prior":
        # omega' = omega * alpha with omega = 1: the prior's own temperature (method.md)
        w = prior_obj.entropy_temperature()
        if w is None:
            raise RQError(
                f"--omega-prime prior needs a prior trained with an entropy temperature "
                f"(soft-DQN or SAC); this {prior_obj.algo} prior has none: give a number or 'auto'"
            )
    if w != "auto":
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise RQError(
                f"--omega-prime must be a positive number, 'auto' or 'prior', got {w!r}"
            ) from None
        if w <= 0:
            raise RQError(f"--omega-prime must be > 0 (it weighs the prior's log pi), got {w}")
    a_hat = hp_all.get("alpha_hat", 1.0)
    if a_hat != "auto":
        a_hat = float(a_hat)
        if a_hat <= 0:
            raise RQError(f"--alpha-hat must be > 0 or 'auto', got {a_hat}")
    if discrete and a_hat == "auto":
        raise RQError("--alpha-hat auto is only available for continuous actions (residual SAC)")

    scale = measure_prior_scale(prior_obj, task, addon_obj, w, a_hat, seed=seed)
    if on_scale is not None:
        on_scale(scale)
    hp_all["omega_prime"] = scale.omega_prime
    total = int(timesteps if timesteps is not None else hp_all.get("n_timesteps", 1e5))
    hp_all["n_timesteps"] = total

    run_dir = Path(out) if out else new_run_dir(runs_root, task.name, algo, seed)
    if out and (run_dir / "model.zip").exists():
        raise RQError(
            f"{run_dir} already holds a model.zip; choose another --out or use --resume {run_dir}"
        )
    config = {
        "kind": "customized",
        "method": method,
        "task": task.name,
        "env_id": task.env_id,
        "algo": algo,
        "seed": seed,
        "timesteps": total,
        "channel": channel,
        "omega": omega if method == "full" else None,
        "prior": str(prior_path),
        "prior_sha256": file_hash(prior_path),
        "prior_algo": prior_obj.algo,
        "prior_temperature": getattr(prior_obj, "temperature", None) if discrete else None,
        "prior_std": prior_std,
        "addon": str(addon_obj.path),
        "addon_definition": addon_obj.describe(),
        "hyperparams_from": "prior run"
        if same_family and prior_hp
        else f"{family}.yml[{task.name}]",
        "hyperparams": yaml_safe(hp_all),
        "prior_scale": scale.as_dict(),
        "checkpoint_every": checkpoint_every,
    }
    write_run_files(run_dir, config, command)
    model = build_model(
        algo, task, addon_obj, prior_obj, hp_all, seed, run_dir, channel=channel, omega=omega
    )
    result = _learn(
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
        addon=addon_obj,
        channel=channel,
        best_model=False,
    )
    result.metrics["prior_scale"] = scale.as_dict()
    from rqcli.runs import write_metrics

    write_metrics(run_dir, result.metrics)
    return result


def build_model(
    algo: str,
    task: Task,
    addon: AddOn,
    prior: PriorPolicy,
    hp: dict,
    seed: int,
    run_dir: Path | None,
    channel: str = "addon",
    omega: float = 1.0,
):
    """The SB3 model of a customization method: residual, a baseline, or ``full`` (no prior)."""
    from stable_baselines3 import SAC

    from rqcli.algos.residual_dqn import ResidualSoftDQN
    from rqcli.algos.residual_sac import ResidualSAC
    from rqcli.algos.soft_dqn import SoftDQN
    from rqcli.baselines import BASELINE_CLASSES

    n_envs = int(hp.get("n_envs", 1))
    env = make_vec_env(
        task,
        addon,
        channel=channel,
        n_envs=n_envs,
        seed=seed,
        omega=omega,
        subprocess=task.family == "highway",
    )
    action_dim = env.action_space.shape[0] if isinstance(env.action_space, gym.spaces.Box) else None
    special = {"omega_prime", "alpha_hat", "warmstart_steps", "warmstart_scale"}
    kwargs = algo_kwargs({k: v for k, v in hp.items() if k not in special}, action_dim)
    kwargs.update(seed=seed, device="cpu", tensorboard_log=str(run_dir / "tb") if run_dir else None)
    policy = hp.get("policy", "MlpPolicy")
    w, a_hat = hp["omega_prime"], hp.get("alpha_hat", 1.0)
    try:
        if algo == "residual-dqn":
            return ResidualSoftDQN(
                policy, env, prior=prior, omega_prime=w, alpha_hat=float(a_hat), **kwargs
            )
        if algo == "residual-sac":
            return ResidualSAC(
                policy,
                env,
                prior=prior,
                omega_prime=w,
                alpha_hat=a_hat,
                warmstart_steps=int(hp.get("warmstart_steps", 0)),
                warmstart_scale=float(hp.get("warmstart_scale", 1.0)),
                **kwargs,
            )
        if algo == "soft-dqn":
            return SoftDQN(policy, env, alpha=float(a_hat), **kwargs)
        if algo == "sac":
            return SAC(policy, env, ent_coef=a_hat, **kwargs)
        cls = BASELINE_CLASSES[algo]
        if algo.endswith("-dqn"):
            return cls(policy, env, prior=prior, omega_prime=w, alpha_hat=float(a_hat), **kwargs)
        return cls(policy, env, prior=prior, omega_prime=w, alpha_hat=a_hat, **kwargs)
    except TypeError as exc:
        raise RQError(f"bad hyperparameter for {algo}: {exc}") from None
