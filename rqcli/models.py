"""Loading saved policies: any SB3 zip (ours or plain SB3), checked against a task's spaces.

``load_model(path, task)`` detects the algorithm from the zip itself (our classes record
``rq_algo``; plain SB3 zips are recognised by their policy module), checks that the saved
observation/action spaces have the task's shapes and dtypes, and loads with the task's
spaces as ``custom_objects`` so that zips saved by older stacks (whose space *bounds*
differ, e.g. CartPole on gymnasium 0.29) still load.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym

from rqcli.errors import RQError


def algo_classes() -> dict[str, type]:
    from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3

    from rqcli.algos.residual_dqn import ResidualSoftDQN
    from rqcli.algos.residual_sac import ResidualSAC
    from rqcli.algos.soft_dqn import SoftDQN

    classes: dict[str, type] = {
        "dqn": DQN,
        "ppo": PPO,
        "a2c": A2C,
        "sac": SAC,
        "td3": TD3,
        "ddpg": DDPG,
        "soft-dqn": SoftDQN,
        "residual-dqn": ResidualSoftDQN,
        "residual-sac": ResidualSAC,
    }
    try:
        from rqcli.baselines import BASELINE_CLASSES

        classes.update(BASELINE_CLASSES)
    except ImportError:
        pass
    return classes


def read_zip_data(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.exists():
        raise RQError(f"model file not found: {path}")
    try:
        with zipfile.ZipFile(p) as zf:
            return json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError) as exc:
        raise RQError(
            f"{path} is not a readable stable-baselines3 zip ({type(exc).__name__}: {exc})"
        ) from None


def detect_algo(data: dict[str, Any]) -> str:
    if "rq_algo" in data:
        return str(data["rq_algo"])
    module = str(data.get("policy_class", {}).get("__module__", ""))
    if "dqn" in module:
        return "dqn"
    if "sac" in module:
        return "sac"
    if "td3" in module:
        return (
            "ddpg"
            if data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0
            else "td3"
        )
    if "common.policies" in module or "imitation" in module:
        return "ppo" if "clip_range" in data else "a2c"
    raise RQError(f"cannot tell which algorithm saved this zip (policy module '{module}')")


def _space_signature(entry: dict[str, Any]) -> tuple:
    n = entry.get("n")
    shape = tuple(entry.get("_shape") or ())
    return ("discrete", int(n)) if n not in (None, "None") else ("box", shape, entry.get("dtype"))


def _task_signature(space: gym.Space) -> tuple:
    if isinstance(space, gym.spaces.Discrete):
        return ("discrete", int(space.n))
    return ("box", tuple(space.shape), str(space.dtype))


def check_spaces(
    data: dict[str, Any], obs_space: gym.Space, act_space: gym.Space, path: str | Path
) -> None:
    for what, entry, space in (
        ("observation", data.get("observation_space"), obs_space),
        ("action", data.get("action_space"), act_space),
    ):
        if not isinstance(entry, dict):
            continue
        saved, wanted = _space_signature(entry), _task_signature(space)
        if saved[:2] != wanted[:2]:
            raise RQError(
                f"{path} was trained with {what} space {saved[0]}{saved[1]}, but the task has "
                f"{wanted[0]}{wanted[1]}; pick the matching --task or model"
            )


def file_hash(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_model(path: str | Path, task=None, algo: str | None = None, device: str = "cpu"):
    """Load any zip rq or SB3 produced. ``task`` (a Task) enables the space check."""
    data = read_zip_data(path)
    name = algo or detect_algo(data)
    classes = algo_classes()
    if name not in classes:
        raise RQError(f"unknown algorithm '{name}' for {path}; known: {', '.join(classes)}")
    cls = classes[name]
    custom: dict[str, Any] = {}
    if task is not None:
        obs_space, act_space = task.spaces()
        check_spaces(data, obs_space, act_space, path)
        custom = {"observation_space": obs_space, "action_space": act_space}
    try:
        model = cls.load(path, device=device, custom_objects=custom or None)
    except RQError:
        raise
    except Exception as exc:  # noqa: BLE001
        if task is None:
            raise RQError(f"cannot load {path} as {name}: {type(exc).__name__}: {exc}") from None
        try:  # e.g. an optimizer state saved by another torch/SB3: the policy weights are enough
            model = load_policy_weights(cls, path, task, custom, device)
        except Exception:  # noqa: BLE001
            raise RQError(f"cannot load {path} as {name}: {type(exc).__name__}: {exc}") from None
        model.rq_weights_only = f"{type(exc).__name__}: {exc}"
        from rqcli.algos.prior_carrier import PriorCarrier, attach_embedded_prior

        if isinstance(model, PriorCarrier):
            attach_embedded_prior(model, path)
    model.rq_loaded_algo = name
    return model


def load_policy_weights(cls, path, task, custom: dict, device: str = "cpu"):
    """Rebuild ``cls`` for the task's spaces and load only the policy's weights from the zip."""
    import io

    import torch as th
    from stable_baselines3.common.save_util import json_to_data
    from stable_baselines3.common.vec_env import DummyVecEnv

    with zipfile.ZipFile(path) as zf:
        data = json_to_data(zf.read("data").decode(), custom_objects=custom)
        weights = th.load(io.BytesIO(zf.read("policy.pth")), map_location=device, weights_only=True)
    env = DummyVecEnv([task.make])
    import inspect

    accepted = set(inspect.signature(cls.__init__).parameters)
    keep = {
        k: data[k]
        for k in ("alpha", "alpha_hat", "omega_prime", "use_sde")
        if k in data and k in accepted
    }
    model = cls(
        "MlpPolicy", env, device=device, policy_kwargs=data.get("policy_kwargs") or {}, **keep
    )
    model.policy.load_state_dict(weights)
    return model
