"""An SB3 model zip read as data: its JSON, and safe stand-ins for its pickled entries.

SB3 writes what JSON cannot hold (spaces, schedules, classes) as base64 cloudpickles tagged
``:serialized:``, next to readable metadata (a space's bounds, a class's module and methods,
a schedule's repr). :func:`safe_replacements` builds, from that metadata only, the
``custom_objects`` that make SB3's ``load`` skip every pickle: spaces from the task or from the
JSON bounds, schedules as constants (``_setup_model`` rebuilds them), classes by name from a
whitelist (SB3, sb3-contrib, rq), everything else dropped.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.config import schedule_from_spec
from rqcli.errors import RQError


# ---- the zip's JSON --------------------------------------------------------------------------
def read_zip_data(path: str | Path | bytes) -> dict[str, Any]:
    """The JSON ``data`` entry of an SB3 zip (a path, or the zip's bytes)."""
    if isinstance(path, bytes):
        source: Any = io.BytesIO(path)
        name = "embedded prior"
    else:
        p = Path(path)
        if not p.exists():
            raise RQError(f"model file not found: {path}")
        if not p.is_file():
            raise RQError(f"{path} is not a file (give the model's .zip)")
        source, name = p, str(path)
    try:
        with zipfile.ZipFile(source) as zf:
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise RQError(
            f"{name} is not a readable stable-baselines3 zip ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(data, dict):
        raise RQError(f"{name} is not a stable-baselines3 zip (its data entry is not an object)")
    return data


def _class_name(entry: Any) -> tuple[str, str] | None:
    """(module, class name) of a serialized class, read from its metadata (never unpickled)."""
    if not isinstance(entry, dict):
        return None
    module = str(entry.get("__module__", ""))
    init = str(entry.get("__init__", ""))
    m = re.match(r"<function ([A-Za-z_][A-Za-z0-9_]*)\.__init__", init)
    return (module, m.group(1)) if m else (module, "")


def detect_algo(data: dict[str, Any]) -> str:
    """The ALGOS name of the algorithm that saved ``data`` (rq records ``rq_algo``)."""
    if "rq_algo" in data:
        return str(data["rq_algo"])
    module = str((data.get("policy_class") or {}).get("__module__", ""))
    if "qrdqn" in module:
        return "qrdqn"
    if "tqc" in module:
        return "tqc"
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


# ---- replacements for serialized entries -----------------------------------------------------
def _parse_array(text: Any, shape: tuple) -> np.ndarray:
    """A numpy repr such as ``[-4.8 -inf 0.41]`` (or a scalar) -> array of ``shape``."""
    tokens = re.sub(r"[\[\],]", " ", str(text)).split()
    values = np.array([float(t) for t in tokens], dtype=np.float64)
    return (
        np.broadcast_to(values, shape).copy() if values.size in (1, int(np.prod(shape))) else values
    )


def space_from_json(entry: dict[str, Any], what: str) -> gym.Space:
    """Rebuild a Box/Discrete space from its JSON metadata (used when no task is given)."""
    try:
        if entry.get("n") not in (None, "None"):
            return gym.spaces.Discrete(int(entry["n"]), start=int(entry.get("start", 0) or 0))
        shape = tuple(int(v) for v in entry.get("_shape") or ())
        dtype = np.dtype(entry.get("dtype") or "float32")
        low = _parse_array(entry.get("low_repr") or entry["low"], shape).reshape(shape)
        high = _parse_array(entry.get("high_repr") or entry["high"], shape).reshape(shape)
        return gym.spaces.Box(
            low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise RQError(
            f"cannot read the saved {what} space ({type(exc).__name__}: {exc}); pass --task T"
        ) from None


def _schedule_value(entry: Any, default: float) -> float:
    """The constant of a serialized schedule (``ConstantSchedule(val=0.0003)``), else ``default``."""
    if isinstance(entry, int | float) and not isinstance(entry, bool):
        return float(entry)
    if isinstance(entry, dict):
        for key in ("value_schedule", "val", "value"):
            v = entry.get(key)
            if isinstance(v, int | float):
                return float(v)
            m = re.search(r"val(?:ue)?=([-+0-9.eE]+)", str(v)) if v is not None else None
            if m:
                return float(m.group(1))
    return default


def _torch_whitelist() -> dict[tuple[str, str], Any]:
    import torch as th
    from stable_baselines3.common import torch_layers

    classes = [
        th.nn.ReLU,
        th.nn.Tanh,
        th.nn.ELU,
        th.nn.LeakyReLU,
        th.nn.GELU,
        th.nn.SiLU,
        th.nn.Sigmoid,
        th.nn.Softplus,
        th.optim.Adam,
        th.optim.AdamW,
        th.optim.RMSprop,
        th.optim.SGD,
        torch_layers.FlattenExtractor,
        torch_layers.NatureCNN,
        torch_layers.CombinedExtractor,
    ]
    return {(c.__module__, c.__name__): c for c in classes}


def _class_from_repr(text: str, allowed: dict[tuple[str, str], Any]) -> Any:
    m = re.match(r"<class '([\w.]+)\.(\w+)'>", str(text))
    if m and (m.group(1), m.group(2)) in allowed:
        return allowed[(m.group(1), m.group(2))]
    by_name = {name: cls for (_, name), cls in allowed.items()}
    if m and m.group(2) in by_name:  # an older module path of the same class (torch, SB3 1.x)
        return by_name[m.group(2)]
    return None


def _policy_kwargs(entry: dict[str, Any], path) -> dict[str, Any]:
    allowed = _torch_whitelist()
    out: dict[str, Any] = {}
    for key, value in entry.items():
        if key.startswith(":"):
            continue
        if isinstance(value, str) and value.startswith("<class "):
            cls = _class_from_repr(value, allowed)
            if cls is None:
                raise RQError(
                    f"{path}: policy_kwargs.{key} is {value}, which rq does not load without "
                    "running the zip's pickle; if you trust the file, pass --trust-zip"
                )
            out[key] = cls
        elif isinstance(value, str) and key in ("net_arch",):
            try:
                out[key] = json.loads(value.replace("'", '"'))
            except json.JSONDecodeError:
                raise RQError(f"{path}: cannot read policy_kwargs.{key} = {value}") from None
        else:
            out[key] = value
    return out


def policy_class(algo_cls: type, entry: Any, path) -> type:
    """The policy class a zip's ``policy_class`` entry names, if ``algo_cls`` uses it."""
    allowed = {(c.__module__, c.__name__): c for c in algo_cls.policy_aliases.values()}
    name = _class_name(entry)
    if name in allowed:
        return allowed[name]
    by_name = {n: c for (_, n), c in allowed.items()}
    if name and name[1] in by_name and name[0].startswith(("stable_baselines3", "sb3_contrib")):
        return by_name[name[1]]
    if name and name[0].startswith("imitation") and "MlpPolicy" in algo_cls.policy_aliases:
        return algo_cls.policy_aliases["MlpPolicy"]  # imitation's feed-forward policies are MLPs
    raise RQError(
        f"{path}: policy class {'.'.join(filter(None, name or ('?',)))} is not one rq loads "
        f"({', '.join(sorted({c.__name__ for c in allowed.values()}))}); if you trust the file, "
        "pass --trust-zip"
    )


def _buffer_class(entry: Any) -> type | None:
    from stable_baselines3.common import buffers

    from rqcli.algos.residual_dqn import PriorLogProbReplayBuffer

    known = [
        buffers.ReplayBuffer,
        buffers.DictReplayBuffer,
        buffers.RolloutBuffer,
        buffers.DictRolloutBuffer,
        PriorLogProbReplayBuffer,
    ]
    name = _class_name(entry)
    for cls in known:
        if name and name[1] == cls.__name__:
            return cls
    return None  # SB3's _setup_model then picks its default buffer


def safe_replacements(
    data: dict[str, Any],
    algo_cls: type,
    obs_space: gym.Space | None,
    act_space: gym.Space | None,
    path,
) -> dict[str, Any]:
    """``custom_objects`` for SB3's load: a replacement for every ``:serialized:`` entry."""
    out: dict[str, Any] = {}
    specs = data.get("rq_schedules") if isinstance(data.get("rq_schedules"), dict) else {}
    lr = _schedule_value(data.get("learning_rate"), _schedule_value(data.get("lr_schedule"), 3e-4))
    for key, entry in data.items():
        if not (isinstance(entry, dict) and ":serialized:" in entry):
            continue
        if key in specs:  # an rq schedule: rebuilt from its text (``lin_X``)
            out[key] = schedule_from_spec(specs[key])
        elif key == "observation_space":
            out[key] = obs_space if obs_space is not None else space_from_json(entry, "observation")
        elif key == "action_space":
            out[key] = act_space if act_space is not None else space_from_json(entry, "action")
        elif key == "policy_class":
            out[key] = policy_class(algo_cls, entry, path)
        elif key == "policy_kwargs":
            out[key] = _policy_kwargs(entry, path)
        elif key in ("learning_rate", "lr_schedule"):
            out[key] = lr  # _setup_model rebuilds lr_schedule from learning_rate
        elif key in ("clip_range", "clip_range_vf"):
            out[key] = _schedule_value(entry, 0.2)  # PPO's _setup_model wraps it again
        elif key == "exploration_schedule":
            out[key] = None  # DQN's _setup_model rebuilds it from the recorded fractions
        elif key in ("replay_buffer_class", "rollout_buffer_class"):
            out[key] = _buffer_class(entry)
        elif key == "train_freq":
            from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

            freq = data.get("rq_train_freq") or [1, "step"]
            out[key] = TrainFreq(int(freq[0]), TrainFrequencyUnit(str(freq[1])))
        else:
            out[key] = None  # anything else (action noise, callbacks, ...) is dropped
    return out
