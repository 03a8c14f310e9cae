"""Hyperparameters as data (rl_zoo3 style): one YAML per algorithm in ``rqcli/hyperparams/``,
keyed by task, with a ``default`` entry; overridable by ``--config FILE`` and ``--hp key=value``.

Values follow rl_zoo3's conventions: ``lin_0.001`` is a linear schedule, ``policy_kwargs`` is
``"dict(net_arch=[64, 64])"`` (parsed safely, never ``eval``), ``noise_type``/``noise_std``
build the action noise of TD3/DDPG. ``n_timesteps``, ``n_envs``, ``policy`` are run settings.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.errors import RQError
from rqcli.safe_read import load_yaml_file, load_yaml_text

HP_DIR = Path(__file__).resolve().parent / "hyperparams"
RUN_KEYS = {
    "n_timesteps",
    "n_envs",
    "policy",
    "noise_type",
    "noise_std",
    "normalize",
    "demo_episodes",
    "eval_episodes",
    "eval_freq",
    "actor_lr_scale",  # HookedSAC attributes, set on the model (rqcli/algos/hooked_sac.py)
    "actor_lr_ramp_steps",
}
_ACTIVATIONS = {"nn.ReLU": "ReLU", "nn.Tanh": "Tanh", "nn.ELU": "ELU", "nn.LeakyReLU": "LeakyReLU"}


def _read_yaml(path: Path) -> dict:
    data = load_yaml_file(path, "config file") or {}
    if not isinstance(data, dict):
        raise RQError(f"{path} must be a YAML mapping")
    return data


def task_hyperparams(algo: str, task_name: str) -> dict[str, Any]:
    path = HP_DIR / f"{algo}.yml"
    if not path.exists():
        return {}
    table = _read_yaml(path)
    out = dict(table.get("default", {}))
    if task_name in table:
        out = dict(table[task_name])  # a task entry is complete (as in rl_zoo3)
    return out


def parse_overrides(pairs: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise RQError(f"--hp expects key=value, got '{pair}'")
        key, _, raw = pair.partition("=")
        try:
            out[key.strip()] = load_yaml_text(raw, f"--hp {key.strip()}")
        except RQError as exc:
            if "values" in str(exc) or "nested" in str(exc):
                raise
            out[key.strip()] = raw
    return out


def resolve_hyperparams(
    algo: str,
    task_name: str,
    config_file: str | Path | None = None,
    overrides: list[str] | dict | None = None,
) -> dict[str, Any]:
    """default/task entry <- config file (flat, or keyed by task) <- --hp overrides."""
    hp = task_hyperparams(algo, task_name)
    if config_file:
        extra = _read_yaml(Path(config_file))
        extra = extra.get(task_name, extra) if isinstance(extra.get(task_name), dict) else extra
        hp.update(extra)
    hp.update(overrides if isinstance(overrides, dict) else parse_overrides(overrides))
    return {k: _coerce(v) for k, v in hp.items()}


def _coerce(value: Any) -> Any:
    """YAML 1.1 reads ``1.0e5`` as a string; numbers written that way become numbers."""
    if isinstance(value, str):
        try:
            number = float(value)
        except ValueError:
            return value
        return (
            int(number)
            if number.is_integer() and "." not in value and "e" not in value.lower()
            else number
        )
    return value


def _linear(initial: float):
    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    return schedule


SCHEDULE_KEYS = ("learning_rate", "clip_range")


def schedule_specs(hp: dict[str, Any]) -> dict[str, str]:
    """The ``lin_X`` schedules of ``hp``, kept as text in the model zip (``rq_schedules``) so a
    load rebuilds them from JSON instead of unpickling the closure SB3 saved."""
    return {k: v for k in SCHEDULE_KEYS if isinstance(v := hp.get(k), str) and v.startswith("lin_")}


def schedule_from_spec(spec: str):
    """``lin_0.002`` -> progress_remaining * 0.002 (rl_zoo3's linear schedule)."""
    try:
        return _linear(float(str(spec)[4:]))
    except ValueError:
        raise RQError(f"cannot read the schedule {spec!r} (expected lin_<number>)") from None


def parse_policy_kwargs(value: Any) -> dict:
    if value is None or isinstance(value, dict):
        return dict(value or {})
    if not isinstance(value, str):
        raise RQError(f"policy_kwargs must be a mapping or 'dict(...)', got {value!r}")
    try:
        node = ast.parse(value.strip(), mode="eval").body
    except SyntaxError:
        raise RQError(f"cannot parse policy_kwargs {value!r}") from None
    if isinstance(node, ast.Dict):
        return ast.literal_eval(node)
    if not (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Name)
        and node.func.id == "dict"
        and not node.args
    ):
        raise RQError(f"policy_kwargs must look like dict(key=value, ...), got {value!r}")
    out = {}
    for kw in node.keywords:
        src = ast.unparse(kw.value)
        if src in _ACTIVATIONS:
            import torch.nn as nn

            out[kw.arg] = getattr(nn, _ACTIVATIONS[src])
        else:
            try:
                out[kw.arg] = ast.literal_eval(kw.value)
            except ValueError:
                raise RQError(f"policy_kwargs value {src!r} is not a literal") from None
    return out


# The numeric hyperparameters rq checks before SB3 sees them: key -> (low, high, integer);
# a bound is inclusive unless the low end is 0 for a quantity that must be positive.
_RANGES: dict[str, tuple[float, float, bool]] = {
    "learning_rate": (0.0, 1e3, False),
    "gamma": (0.0, 1.0, False),
    "tau": (0.0, 1.0, False),
    "alpha": (0.0, 1e6, False),
    "buffer_size": (1, 1e8, True),
    "batch_size": (1, 2**20, True),
    "gradient_steps": (-1, 1e4, True),
    "learning_starts": (0, 1e12, True),
    "target_update_interval": (1, 1e12, True),
    "n_steps": (1, 1e8, True),
    "n_epochs": (1, 1e6, True),
    "n_envs": (1, 4096, True),
    "n_timesteps": (1, 1e13, False),
    "exploration_fraction": (0.0, 1.0, False),
    "exploration_initial_eps": (0.0, 1.0, False),
    "exploration_final_eps": (0.0, 1.0, False),
    "max_grad_norm": (0.0, 1e9, False),
    "clip_range": (0.0, 1e3, False),
    "gae_lambda": (0.0, 1.0, False),
    "vf_coef": (0.0, 1e6, False),
    "noise_std": (0.0, 1e3, False),
    "critic_warmup_steps": (0, 1e12, True),
    "warmstart_steps": (0, 1e12, True),
    "warmstart_scale": (0.0, 1e6, False),
    "eval_freq": (1, 1e12, True),
    "eval_episodes": (1, 1e6, True),
    "actor_lr_scale": (0.0, 1.0, False),
    "actor_lr_ramp_steps": (0, 1e12, True),
}
_POSITIVE = {
    "warmstart_scale",
    "actor_lr_scale",
    "learning_rate",
    "gamma",
    "tau",
    "alpha",
    "max_grad_norm",
    "clip_range",
    "n_timesteps",
}


MAX_LAYER = 16_384  # units in one hidden layer
MAX_NET_WEIGHTS = 50_000_000  # weights of one network (a typo, not a request, beyond this)


def _check_train_freq(value: Any) -> None:
    """``train_freq``: n >= 1, or ``[n, "step"|"episode"]`` (SB3's TrainFreq)."""
    n, unit = (value, "step") if not isinstance(value, list | tuple) else (tuple(value) + ("",))[:2]
    if isinstance(value, list | tuple) and len(value) != 2:
        unit = ""
    ok = isinstance(n, int | float) and not isinstance(n, bool) and np.isfinite(n)
    ok = ok and float(n).is_integer() and 1 <= n <= 1e9 and unit in ("step", "episode")
    if not ok:
        raise RQError(
            f"hyperparameter train_freq must be an integer >= 1 or [n, step|episode], got {value!r}"
        )


def check_net_arch(net_arch: Any) -> None:
    """``net_arch``: a list of layer sizes (or SB3's dict of lists), each in [1, 16384], at most
    5e7 weights per network."""
    if net_arch is None:
        return
    nets = net_arch.values() if isinstance(net_arch, dict) else [net_arch]
    for layers in nets:
        if not isinstance(layers, list | tuple):
            raise RQError(f"policy_kwargs net_arch must be a list of layer sizes, got {net_arch!r}")
        for size in layers:
            if not (type(size) is int and 1 <= size <= MAX_LAYER):
                raise RQError(
                    f"policy_kwargs net_arch layer sizes must be integers in [1, {MAX_LAYER}], "
                    f"got {size!r}"
                )
        weights = sum(a * b for a, b in zip(layers, layers[1:], strict=False))
        if weights > MAX_NET_WEIGHTS:
            raise RQError(
                f"policy_kwargs net_arch {list(layers)} has {weights:.3g} weights between its "
                f"layers (more than {MAX_NET_WEIGHTS:.0e}); use smaller layers"
            )


def check_hyperparams(hp: dict[str, Any]) -> None:
    """RQError naming the first hyperparameter whose value is not a number in its range
    (``lin_X`` schedules are checked on X), a private key, a malformed ``train_freq``."""
    private = sorted(k for k in hp if str(k).startswith("_"))
    if private:
        raise RQError(f"hyperparameter {private[0]} is SB3's internal argument, not a setting")
    if hp.get("train_freq") is not None:
        _check_train_freq(hp["train_freq"])
    for key, (low, high, integer) in _RANGES.items():
        if key not in hp or hp[key] is None:
            continue
        value = hp[key]
        if key in SCHEDULE_KEYS and isinstance(value, str) and value.startswith("lin_"):
            value = _coerce(value[4:])
        kind = "an integer" if integer else "a number"
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and np.isfinite(value) and (float(value).is_integer() or not integer)
        ok = ok and (value > low if key in _POSITIVE else value >= low) and value <= high
        if not ok:
            bounds = f"({low:g}, {high:g}]" if key in _POSITIVE else f"[{low:g}, {high:g}]"
            raise RQError(f"hyperparameter {key} must be {kind} in {bounds}, got {hp[key]!r}")


def algo_kwargs(hp: dict[str, Any], action_dim: int | None = None) -> dict[str, Any]:
    """Hyperparameters -> keyword arguments for the SB3 class (schedules, noise, policy_kwargs),
    checked (:func:`check_hyperparams`)."""
    check_hyperparams(hp)
    if hp.get("normalize"):
        raise RQError(
            "hyperparameter normalize: true (VecNormalize) is not supported when rq trains; "
            "remove it, or train with rl_zoo3 and pass its run directory (rq loads its "
            "vecnormalize statistics safely)"
        )
    if "device" in hp:
        raise RQError("device is not a hyperparameter here: use --device cpu|cuda|auto")
    kwargs = {k: v for k, v in hp.items() if k not in RUN_KEYS}
    for key, spec in schedule_specs(kwargs).items():
        kwargs[key] = schedule_from_spec(spec)
    if "policy_kwargs" in kwargs:
        kwargs["policy_kwargs"] = parse_policy_kwargs(kwargs["policy_kwargs"])
        check_net_arch(kwargs["policy_kwargs"].get("net_arch"))
    for key in (
        "buffer_size",
        "batch_size",
        "learning_starts",
        "n_steps",
        "n_epochs",
        "target_update_interval",
        "gradient_steps",
    ):
        if key in kwargs and isinstance(kwargs[key], float):
            kwargs[key] = int(kwargs[key])
    noise = hp.get("noise_type")
    if noise and action_dim:
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        std = float(hp.get("noise_std", 0.1)) * np.ones(action_dim)
        cls = OrnsteinUhlenbeckActionNoise if "ornstein" in noise else NormalActionNoise
        kwargs["action_noise"] = cls(mean=np.zeros(action_dim), sigma=std)
    return kwargs


def yaml_safe(hp: dict[str, Any]) -> dict[str, Any]:
    """A copy of resolved hyperparameters that YAML can write (for config.yaml)."""
    out = {}
    for k, v in hp.items():
        if isinstance(v, int | float | str | bool) or v is None:
            out[k] = v
        elif isinstance(v, list | tuple):
            out[k] = list(v)
        elif isinstance(v, dict):
            out[k] = yaml_safe(v)
        else:
            out[k] = repr(v)
    return out
