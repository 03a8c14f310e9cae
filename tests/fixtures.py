"""Tiny real priors and fixed observation batches shared by the prior/algo/training/customize tests.

Plain helpers (not pytest fixtures): every test file builds what it needs with these, so the
models are real SB3 / rq models with real networks, only small and (mostly) untrained.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch as th

from rqcli.tasks import get_task


def small_net() -> dict:
    """A fresh policy_kwargs dict (SB3 writes into the dict it is given)."""
    return dict(net_arch=[16, 16])


def cartpole_obs(n: int = 32, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.array([-2.4, -2.0, -0.2, -2.0])
    return rng.uniform(lo, -lo, size=(n, 4)).astype(np.float32)


def mountaincar_obs(n: int = 32, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-1.2, -0.07], [0.6, 0.07], size=(n, 2)).astype(np.float32)


@th.no_grad()
def scale_layer(linear: th.nn.Linear, factor: float) -> None:
    """Multiply a layer's weights and bias (makes an untrained net's output less flat)."""
    linear.weight.mul_(factor)
    linear.bias.mul_(factor)


@th.no_grad()
def perturb(module: th.nn.Module, std: float = 0.1, seed: int = 1) -> None:
    """Add noise to every parameter (so target nets differ from online nets)."""
    g = th.Generator().manual_seed(seed)
    for p in module.parameters():
        p.add_(std * th.randn(p.shape, generator=g))


def soft_dqn_model(alpha: float = 0.5, seed: int = 0, sharpen: float = 4.0, env=None, **kw):
    from rqcli.algos.soft_dqn import SoftDQN

    env = env if env is not None else get_task("cartpole").make()
    kw.setdefault("policy_kwargs", small_net())
    kw.setdefault("buffer_size", 1000)
    model = SoftDQN("MlpPolicy", env, alpha=alpha, seed=seed, device="cpu", **kw)
    scale_layer(model.q_net.q_net[-1], sharpen)
    model.q_net_target.load_state_dict(model.q_net.state_dict())
    return model


def dqn_model(seed: int = 0, sharpen: float = 4.0, env=None):
    from stable_baselines3 import DQN

    env = env if env is not None else get_task("cartpole").make()
    model = DQN(
        "MlpPolicy", env, seed=seed, device="cpu", policy_kwargs=small_net(), buffer_size=1000
    )
    scale_layer(model.q_net.q_net[-1], sharpen)
    return model


def onpolicy_model(
    algo: str = "ppo", task: str = "cartpole", seed: int = 0, sharpen: float = 1.0, env=None
):
    from stable_baselines3 import A2C, PPO

    cls = {"ppo": PPO, "a2c": A2C}[algo]
    env = env if env is not None else get_task(task).make()
    model = cls("MlpPolicy", env, seed=seed, device="cpu", policy_kwargs=small_net(), n_steps=16)
    if sharpen != 1.0:
        scale_layer(model.policy.action_net, sharpen)
    return model


def sac_model(seed: int = 0, task: str = "mountaincar", **kw):
    from stable_baselines3 import SAC

    kw.setdefault("policy_kwargs", small_net())
    kw.setdefault("buffer_size", 1000)
    return SAC("MlpPolicy", get_task(task).make(), seed=seed, device="cpu", **kw)


def td3_model(algo: str = "td3", seed: int = 0, task: str = "mountaincar"):
    from stable_baselines3 import DDPG, TD3

    cls = {"td3": TD3, "ddpg": DDPG}[algo]
    return cls(
        "MlpPolicy",
        get_task(task).make(),
        seed=seed,
        device="cpu",
        policy_kwargs=small_net(),
        buffer_size=1000,
    )


def save(model, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return path


def gaussian_log_prob(a: th.Tensor, mu: th.Tensor, std: float | th.Tensor) -> th.Tensor:
    """sum_i log N(a_i; mu_i, std_i^2), written out."""
    std = th.as_tensor(std, dtype=a.dtype)
    return (-0.5 * ((a - mu) / std) ** 2 - th.log(std) - 0.5 * math.log(2 * math.pi)).sum(dim=1)


def squashed_gaussian_log_prob(a: th.Tensor, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
    """log-density of a = tanh(u), u ~ N(mean, exp(log_std)^2), with SB3's 1e-6 in the Jacobian."""
    u = th.atanh(a)
    return gaussian_log_prob(u, mean, log_std.exp()) - th.log(1 - a**2 + 1e-6).sum(dim=1)
