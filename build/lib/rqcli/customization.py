"""``rq customize``: residual Q-learning on any SB3 prior, trained on the add-on channel only.

Discrete actions -> :class:`~rqcli.algos.residual_dqn.ResidualSoftDQN`; continuous ->
:class:`~rqcli.algos.residual_sac.ResidualSAC`. Defaults: appendix Table 4 (``residual.yml``)
for omega', alpha_hat and the warm start; every other hyperparameter is the prior's (its run
directory's ``config.yaml`` when it was trained by ``rq``, else the task's entry for the
algorithm family in ``rqcli/hyperparams``).

Prior-term scale and ``--omega-prime auto|prior``: :mod:`rqcli.omega`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym

from rqcli.addons import AddOn, load_addon
from rqcli.algos.hooked_sac import ACTOR_SCHEDULE_KEYS, set_actor_schedule
from rqcli.channels import make_vec_env
from rqcli.checks import check_count, check_optional_count, check_seed
from rqcli.config import (
    algo_kwargs,
    check_hyperparams,
    resolve_hyperparams,
    schedule_specs,
    yaml_safe,
)
from rqcli.delivery import KeptSelection, finish_customization
from rqcli.errors import RQError
from rqcli.eval_curve import CURVE_FILE, EvalCurve
from rqcli.inputs import infer_task, prior_run_hyperparams
from rqcli.omega import (
    check_addon_offset,
    default_knob,
    learned_alpha_hat_start,
    parse_alpha_hat,
    resolve_addon_offset,
    resolve_omega_prime,
    warn_scale,
)
from rqcli.priors import PriorPolicy
from rqcli.run_dirs import check_out_dir
from rqcli.runs import claim_run_dir, write_run_files
from rqcli.runtime import configure_torch, resolve_device
from rqcli.serialization import file_hash, load_prior
from rqcli.sources import resolve_source
from rqcli.tasks import Task
from rqcli.training import RunResult, _learn, check_timesteps

DQN_FAMILY = {"soft-dqn", "dqn", "residual-dqn"}
SAC_FAMILY = {"sac", "residual-sac"}
# The prior's own temperature and budget are not the customization's; its n_envs is (one
# gradient round per n_envs env steps, as the prior was trained).
_DROP_FROM_PRIOR = {"alpha", "ent_coef", "n_timesteps", "eval_freq"}


@dataclass
class CustomizeSettings:
    """What a customization run does besides which prior, add-on and task (all optional).

    :param method: ``residual`` (residual Q-learning), a baseline of appendix F (``greedy``,
        ``kl-reward``, ``likelihood-reward``) or ``full`` (RL from scratch on ``omega r + r_R``)
    :param omega_prime: weight of the prior's log pi: a number, ``auto`` or ``prior``
        (:func:`rqcli.omega.resolve_omega_prime`); None: ``residual.yml`` (appendix Table 4)
    :param alpha_hat: temperature of the customized policy: a number, ``omega`` (alpha_hat =
        omega', for which a zero add-on returns the prior) or ``auto`` (residual SAC)
    :param timesteps: env steps to train (None: the prior run's budget, else the task's)
    :param seed: random seed of the run (envs, networks, exploration)
    :param hp: hyperparameter overrides (``["key=value", ...]`` or a dict)
    :param config_file: a YAML file of hyperparameters (applied before ``hp``)
    :param prior_temperature: Boltzmann temperature for a plain DQN prior (log_softmax(Q / T))
    :param prior_std: Gaussian std (normalized action units) for a deterministic TD3/DDPG prior
    :param warmstart_steps: residual SAC: env steps during which omega' is scaled up
    :param warmstart_scale: residual SAC: the factor on omega' during the warm start
    :param checkpoint_every: save model + replay buffer every N env steps (resumable)
    :param eval_episodes: episodes of the final evaluation written to metrics.json
    :param omega: ``full`` only: the weight of the basic reward r
    :param eval_every: also evaluate every N env steps on fixed episodes (deterministic, seeds
        ``EVAL_SEED + i``) into ``eval_curve.csv`` (:mod:`rqcli.eval_curve`); None: no curve
    :param eval_points: instead of ``eval_every``: that many evaluations evenly spaced over
        the run's budget (``eval_every = timesteps // eval_points``)
    :param eval_curve_episodes: episodes of each of those evaluations
    :param select_points: evaluations on selection episodes over the run, of which the best
        that kept the task is delivered, else the prior (:mod:`rqcli.delivery`); 0: the last
        weights are delivered (the paper's protocol; what comparisons use)
    :param select_episodes: episodes of each selection evaluation
    :param device: torch device of the networks: ``cpu`` (default), ``cuda[:N]``, ``mps`` or
        ``auto`` (:func:`rqcli.runtime.resolve_device`)
    """

    method: str = "residual"
    omega_prime: float | str | None = None
    alpha_hat: float | str | None = None
    timesteps: int | None = None
    seed: int = 0
    hp: list[str] | dict | None = None
    config_file: str | Path | None = None
    prior_temperature: float | None = None
    prior_std: float | None = None
    warmstart_steps: int | None = None
    warmstart_scale: float | None = None
    checkpoint_every: int | None = None
    eval_episodes: int = 20
    omega: float = 1.0
    eval_every: int | None = None
    eval_points: int | None = None
    eval_curve_episodes: int = 20
    select_points: int = 10
    select_episodes: int = 10
    device: str = "cpu"

    @classmethod
    def build(cls, settings: CustomizeSettings | None, overrides: dict[str, Any]):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise RQError(
                f"unknown customize setting(s) {unknown}; known: {', '.join(sorted(known))}"
            )
        return replace(settings or cls(), **overrides).checked()

    def checked(self) -> CustomizeSettings:
        """These settings with their integers checked (one-line errors) and the device resolved."""
        check_seed(self.seed)
        check_count(self.eval_episodes, "--eval-episodes", minimum=0)
        check_count(self.eval_curve_episodes, "--eval-curve-episodes")
        check_count(self.select_points, "--select-points", minimum=0)
        check_count(self.select_episodes, "--select-episodes")
        for flag, value in (
            ("--eval-every", self.eval_every),
            ("eval_points", self.eval_points),
            ("--warmstart-steps", self.warmstart_steps),
        ):
            check_optional_count(value, flag, minimum=0 if flag == "--warmstart-steps" else 1)
        return replace(self, device=resolve_device(self.device))


def customize(
    prior: str | Path | PriorPolicy,
    addon: str | Path | AddOn,
    task: str | Task | None = None,
    settings: CustomizeSettings | None = None,
    *,
    out: str | Path | None = None,
    runs_root: str | Path = "runs",
    progress: bool = True,
    command: list[str] | None = None,
    on_scale=None,
    **overrides,
) -> RunResult:
    """Customize ``prior`` to ``addon`` by residual Q-learning; returns the run directory.

    ``prior``: a zip path or a loaded :class:`~rqcli.priors.PriorPolicy`; ``addon``: a file or
    a loaded :class:`~rqcli.addons.AddOn`; ``task``: a name, a Task, or None (the prior run's,
    else the add-on's). Settings: a :class:`CustomizeSettings` and/or its fields as keywords
    (``customize(p, a, seed=1, timesteps=50_000)``). ``on_scale(scale)`` receives the measured
    prior-term scale before training; a badly balanced one is also warned about
    (:func:`rqcli.omega.warn_scale`).
    """
    from rqcli.algos import METHOD_ALGOS

    s = CustomizeSettings.build(settings, overrides)
    configure_torch()
    if s.method not in METHOD_ALGOS:
        raise RQError(f"unknown method '{s.method}'; choose one of {', '.join(METHOD_ALGOS)}")
    source = resolve_source(prior.source if isinstance(prior, PriorPolicy) else prior)
    prior_path = source.zip
    if not isinstance(task, Task):
        addon_hint = addon.path if isinstance(addon, AddOn) else addon
        task = infer_task(prior_path, addon_hint, task)
    check_timesteps(s.timesteps, s.checkpoint_every)
    addon_obj = addon if isinstance(addon, AddOn) else load_addon(addon, task)
    prior_obj = (
        prior
        if isinstance(prior, PriorPolicy)
        else load_prior(prior_path, task, temperature=s.prior_temperature, std=s.prior_std)
    )
    discrete = prior_obj.discrete
    method = s.method
    algo = METHOD_ALGOS[method][0 if discrete else 1]
    channel = "total" if method == "full" else "addon"
    family = "soft-dqn" if discrete else "sac"

    # hyperparameters: the prior's own (same family) or the task's entry for the family, then Table 4
    prior_algo, prior_hp = prior_run_hyperparams(source)
    same_family = prior_algo in (DQN_FAMILY if discrete else SAC_FAMILY)
    base = prior_hp if same_family and prior_hp else resolve_hyperparams(family, task.name)
    hp_all = {k: v for k, v in base.items() if k not in _DROP_FROM_PRIOR}
    hp_all["n_timesteps"] = base.get("n_timesteps", 1e5)
    hp_all.update(resolve_hyperparams("residual", task.name))
    given = resolve_hyperparams("__none__", task.name, s.config_file, s.hp)
    hp_all.update(given)
    for key in ("omega_prime", "alpha_hat", "warmstart_steps", "warmstart_scale"):
        if getattr(s, key) is not None:
            hp_all[key] = given[key] = getattr(s, key)
    knob = default_knob(method, prior_obj, given)
    hp_all.update(knob)
    a_hat = parse_alpha_hat(hp_all.get("alpha_hat", 1.0), discrete)
    # the checks that need no rollouts come before the prior-scale measurement prints anything
    check_method_hp(algo, hp_all)
    check_hyperparams(hp_all)
    if out is not None:
        check_out_dir(out)
    scale = resolve_omega_prime(
        hp_all.get("omega_prime", 1.0), prior_obj, task, addon_obj, a_hat, seed=s.seed
    )
    hp_all["omega_prime"] = scale.omega_prime
    # residual: r_R + c with c chosen by how the task's episodes end (auto); others: as given
    offset_spec = hp_all.get("addon_offset", "auto" if method == "residual" else 0.0)
    hp_all["addon_offset"] = resolve_addon_offset(offset_spec, task, scale)
    if hp_all.get("alpha_hat") == "omega":
        hp_all["alpha_hat"] = scale.omega_prime  # tied: a zero add-on is then the prior exactly
    if a_hat == "auto":  # continuous only (parse_alpha_hat); SB3's -dim(A) stays the target
        start = learned_alpha_hat_start(method, hp_all, scale.omega_prime, prior_obj, s.omega)
        if start is not None:
            hp_all["alpha_hat"] = f"auto_{start:.6g}"  # recorded as SB3's auto_<start>
    total = int(s.timesteps if s.timesteps is not None else hp_all.get("n_timesteps", 1e5))
    selecting = s.select_points > 0 and method != "full"
    hp_all["n_timesteps"] = total
    if s.eval_every is not None and s.eval_points is not None:
        raise RQError("give eval_every or eval_points, not both")
    eval_every = max(total // s.eval_points, 1) if s.eval_points else s.eval_every

    config = {
        "kind": "customized",
        "method": method,
        "task": task.name,
        "env_id": task.env_id,
        "algo": algo,
        "seed": s.seed,
        "timesteps": total,
        "channel": channel,
        "omega": s.omega if method == "full" else None,
        "prior": str(prior_path),
        "prior_sha256": file_hash(prior_path),
        "prior_layout": source.layout,
        "prior_obs_normalization": prior_obj.obs_norm is not None,
        "prior_algo": prior_obj.algo,
        "prior_temperature": getattr(prior_obj, "temperature", None) if discrete else None,
        "prior_std": s.prior_std,
        "addon": str(addon_obj.path),
        "addon_definition": addon_obj.describe(),
        "hyperparams_from": "prior run"
        if same_family and prior_hp
        else f"{family}.yml[{task.name}]",
        "hyperparams": yaml_safe(hp_all),
        "prior_scale": scale.as_dict(),
        "knob": "no-temperature prior: omega' auto (tied ratio), alpha_hat = omega'"
        if knob
        else "residual.yml / as given",
        "checkpoint_every": s.checkpoint_every,
        "eval_every": eval_every,
        "eval_curve_episodes": s.eval_curve_episodes if eval_every else None,
        "select": {"points": s.select_points, "episodes": s.select_episodes} if selecting else None,
    }
    with claim_run_dir(out, runs_root, task.name, algo, s.seed, command) as run_dir:
        # a set-up failure (bad --hp) removes what the claim made
        write_run_files(run_dir, config, command)
        model = build_model(
            algo,
            task,
            addon_obj,
            prior_obj,
            hp_all,
            s.seed,
            run_dir,
            channel=channel,
            omega=s.omega,
            device=s.device,
        )
        warn_scale(scale)  # once the inputs are all accepted: a refusal stays one line
        if on_scale is not None:
            on_scale(scale)
        curve = (
            [EvalCurve(task, addon_obj, run_dir / CURVE_FILE, eval_every, s.eval_curve_episodes)]
            if eval_every
            else []
        )
        if selecting:  # the delivered model is the best checkpoint that kept the task
            every = max(total // s.select_points, 1)
            curve.append(
                KeptSelection(task, addon_obj, prior_obj, run_dir, every, s.select_episodes)
            )
        result = _learn(
            model,
            run_dir,
            task,
            total,
            s.seed,
            algo,
            progress,
            s.checkpoint_every,
            0 if selecting else s.eval_episodes,  # the delivered model is evaluated after
            reset=True,
            curve=None,
            addon=addon_obj,
            channel=channel,
            best_model=False,
            extra_callbacks=curve,
        )
    extra = {"prior_scale": scale.as_dict()}
    if prior_obj.algo in ("ppo", "a2c", "trpo", "bc"):
        extra["note"] = (
            f"the {prior_obj.algo.upper()} prior stays as it is; what was learned is a residual "
            f"Q-function over its log pi ({algo}, off-policy), so the customized model is a "
            f"{algo} zip that carries the prior inside (docs/method.md)"
        )
    kept_prior = prior_obj if method != "full" else None
    finish_customization(
        result, model, kept_prior, task, addon_obj, s.eval_episodes, selecting, extra
    )
    return result


def check_method_hp(algo: str, hp: dict) -> None:
    """RQError for hyperparameters a customization method cannot honour."""
    check_addon_offset(hp.get("addon_offset"))
    for key in ("critic_warmup_steps", *ACTOR_SCHEDULE_KEYS):
        if hp.get(key) and not algo.endswith("sac"):
            raise RQError(f"{key} applies to SAC-based methods only; {algo} has no actor to hold")
    n_steps = hp.get("n_steps") or 1
    if algo not in ("soft-dqn", "sac") and (not isinstance(n_steps, int) or n_steps > 1):
        # SB3's n-step target sums r_R over the n steps and drops the omega' log pi and
        # alpha_hat log pi_hat terms of the intermediate steps: not the residual backup.
        raise RQError(
            f"n_steps={n_steps!r} is not supported for {algo}: SB3's n-step return would drop "
            "the prior terms of the intermediate steps; use n_steps=1 (--hp n_steps=1)"
        )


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
    device: str = "cpu",
):
    """The SB3 model of a customization method: residual, a baseline, or ``full`` (no prior)."""

    check_method_hp(algo, hp)
    n_envs = int(hp.get("n_envs", 1))
    env = make_vec_env(
        task,
        addon,
        channel=channel,
        n_envs=n_envs,
        seed=seed,
        omega=omega,
        subprocess=task.family == "highway",
        addon_offset=float(hp.get("addon_offset", 0.0)),
    )
    action_dim = env.action_space.shape[0] if isinstance(env.action_space, gym.spaces.Box) else None
    special = {
        "omega_prime",
        "alpha_hat",
        "warmstart_steps",
        "warmstart_scale",
        "init_actor",
        "addon_offset",
        "critic_warmup_steps",
    }
    kwargs = algo_kwargs({k: v for k, v in hp.items() if k not in special}, action_dim)
    kwargs.update(
        seed=seed, device=device, tensorboard_log=str(run_dir / "tb") if run_dir else None
    )
    policy = hp.get("policy", "MlpPolicy")
    w, a_hat = hp["omega_prime"], hp.get("alpha_hat", 1.0)
    try:
        model = _construct(algo, policy, env, prior, w, a_hat, hp, kwargs)
    except (TypeError, ValueError, AssertionError) as exc:
        # SB3's own checks of its arguments (an unknown keyword, a value it rejects)
        raise RQError(f"bad hyperparameter for {algo}: {exc}; check --hp / --config") from None
    model.rq_schedules = schedule_specs(hp)  # rebuilt from text on load (zips are never unpickled)
    model.rq_task = task.name  # the zip names its task: `rq eval model.zip` needs no --task
    if hp.get("critic_warmup_steps"):  # SAC-based (check_method_hp)
        model.critic_warmup_steps = int(hp["critic_warmup_steps"])
    set_actor_schedule(model, hp, "SAC-based methods")
    if hp.get("init_actor") == "prior":
        _init_actor_from_prior(model, prior, algo)
        model.actor_collects_from_start = True  # no uniform warm-up actions: the prior acts
    elif hp.get("init_actor") not in (None, "fresh"):
        raise RQError(f"init_actor must be 'fresh' or 'prior', got {hp['init_actor']!r}")
    return model


def _init_actor_from_prior(model, prior: PriorPolicy, algo: str) -> None:
    """``--hp init_actor=prior``: pi_hat starts as the prior's own SAC/TQC actor (same network
    shape required), so early data comes from the prior's behaviour; the paper starts fresh."""
    actor = getattr(getattr(prior.model, "policy", None), "actor", None)
    if algo not in ("residual-sac", "greedy-sac", "sac") or actor is None:
        raise RQError("init_actor=prior needs a SAC/TQC prior and a SAC-based method")
    try:
        model.actor.load_state_dict(actor.state_dict())
    except RuntimeError as exc:
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        detail = lines[1] if len(lines) > 1 else lines[0]
        raise RQError(
            f"init_actor=prior: the prior's actor has another shape ({detail[:160]}); "
            "give the prior's net_arch (and use_sde) with --hp policy_kwargs=... --hp use_sde=..."
        ) from None


def _construct(algo, policy, env, prior, w, a_hat, hp, kwargs):
    from rqcli.algos import ALGOS, HookedSAC
    from rqcli.algos.residual_dqn import ResidualSoftDQN
    from rqcli.algos.residual_sac import ResidualSAC
    from rqcli.algos.soft_dqn import SoftDQN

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
        if algo == "sac":  # SB3's SAC updates, with the hooks that honour critic_warmup_steps,
            # init_actor=prior and the actor's learning-rate schedule
            return HookedSAC(policy, env, ent_coef=a_hat, **kwargs)
        cls = ALGOS[algo]
        if algo.endswith("-dqn"):
            return cls(policy, env, prior=prior, omega_prime=w, alpha_hat=float(a_hat), **kwargs)
        return cls(policy, env, prior=prior, omega_prime=w, alpha_hat=a_hat, **kwargs)
    except TypeError as exc:
        raise RQError(f"bad hyperparameter for {algo}: {exc}") from None
