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


def snapshot(root: Path) -> dict[str, str]:
    """Every entry under ``root``: a regular file by its sha256, a directory, a link by its
    target, anything else (a FIFO) as "special" without opening it (it would block)."""
    import hashlib
    import os
    import stat

    out = {}
    for p in sorted(root.rglob("*")):
        if "__pycache__" in p.parts:
            continue
        rel = str(p.relative_to(root))
        try:
            mode = os.lstat(p).st_mode
        except OSError:
            continue
        if stat.S_ISLNK(mode):
            out[rel] = "link:" + os.readlink(p)
        elif stat.S_ISDIR(mode):
            out[rel] = "dir"
        elif stat.S_ISREG(mode):
            out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
        else:
            out[rel] = "special"
    return out


def assert_refused(argv: list[str], workspace: Path, monkeypatch, capsys) -> str:
    """Run ``rq ARGV`` in-process in ``workspace``: it must exit 2 within 60 s with one
    ``error: ...`` line on stderr, nothing on stdout, no traceback, the workspace unchanged.
    Returns the error line."""
    import importlib
    import signal
    import sys

    import pytest

    main = importlib.import_module("rqcli.cli.app").main
    monkeypatch.chdir(workspace)
    monkeypatch.setenv("COLUMNS", "200")
    before = snapshot(workspace)
    monkeypatch.setattr(sys, "argv", ["rq", *argv])

    def too_slow(*_):  # a refusal takes seconds; this one started working on the input
        raise TimeoutError("not refused within 60 s")

    previous = signal.signal(signal.SIGALRM, too_slow)
    signal.alarm(60)
    try:
        with pytest.raises(SystemExit) as stop:
            main()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert stop.value.code == 2, (stop.value.code, err[-2000:])
    assert "Traceback" not in err and out == "", (out[-500:], err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert snapshot(workspace) == before, "the workspace changed"
    return lines[0]


def corpus_workspace(root: Path) -> Path:
    """A workspace of real inputs to misuse: ``prior.zip`` (soft-DQN CartPole), ``sac.zip``
    (Mountain Car) and ``run/`` (a finished 64-step rq training run)."""
    from rqcli.training import train_prior

    save(soft_dqn_model(), root / "prior.zip")
    save(sac_model(), root / "sac.zip")
    hp = ["learning_starts=32", "policy_kwargs=dict(net_arch=[8])", "buffer_size=200"]
    train_prior("cartpole", "soft-dqn", timesteps=64, out=root / "run", eval_episodes=1,
                progress=False, hp=hp)  # fmt: skip
    return root
