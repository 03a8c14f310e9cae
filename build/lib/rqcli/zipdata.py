"""An SB3 model zip read as data: its JSON, and safe stand-ins for its pickled entries.

SB3 writes what JSON cannot hold (spaces, schedules, classes) as base64 cloudpickles tagged
``:serialized:``, next to readable metadata (a space's bounds, a class's module and methods,
a schedule's repr). :func:`safe_replacements` builds, from that metadata only, the
``custom_objects`` that make SB3's ``load`` skip every pickle: spaces from the task or from the
JSON bounds, schedules as constants (``_setup_model`` rebuilds them), classes by name from a
whitelist (SB3, sb3-contrib, rq), everything else dropped.

Zips of SB3 1.x (rl_zoo3's published agents) describe a space by ``shape`` (SB3 2.x: ``_shape``)
and numpy-printed bounds, and pickle a few numbers rq keeps (``TrainFreq``, a numpy
``target_entropy``, schedules as ``constant_fn`` closures). Those are read by disassembling the
pickle (:func:`pickle_literals`: opcodes listed, nothing looked up or built).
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
            check_member_sizes(zf, name)
            data = json.loads(zf.read("data"))
    except RecursionError:
        raise RQError(f"{name}: its data entry is nested too deeply to be an SB3 zip") from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise RQError(
            f"{name} is not a readable stable-baselines3 zip ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(data, dict):
        raise RQError(f"{name} is not a stable-baselines3 zip (its data entry is not an object)")
    return data


# an SB3 zip holds JSON and torch state dicts: a Humanoid SAC zip is ~10 MB. A member that
# decompresses past this is a zip bomb or not a model; refused before anything reads it.
MAX_MEMBER_BYTES = 512 * 1024 * 1024
MAX_ZIP_BYTES = 1024 * 1024 * 1024


def check_member_sizes(zf: zipfile.ZipFile, name: str) -> None:
    """RQError if a member (or all together) would decompress past the bounds above."""
    total = 0
    for info in zf.infolist():
        total += info.file_size
        if info.file_size > MAX_MEMBER_BYTES or total > MAX_ZIP_BYTES:
            raise RQError(
                f"{name}: member {info.filename!r} would decompress to {info.file_size / 2**20:.0f} "
                f"MiB (rq reads at most {MAX_MEMBER_BYTES // 2**20} MiB a member); not a model zip"
            )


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


def _saved_shape(entry: dict[str, Any]) -> tuple[int, ...] | None:
    """A saved space's shape: SB3 2.x writes ``_shape``, SB3 1.x (gym) ``shape``; a list or its
    printed form (``"[4]"``, ``"(4,)"``). None when neither is readable."""
    for key in ("_shape", "shape"):
        value = entry.get(key)
        if isinstance(value, str):
            if not re.fullmatch(r"[\[(]\s*(\d+\s*,?\s*)*[\])]", value.strip()):
                continue
            value = [int(v) for v in re.findall(r"\d+", value)]
        if isinstance(value, list | tuple) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            return tuple(value)
    return None


def _found(entry: dict[str, Any]) -> str:
    keys = [k for k in entry if k not in (":serialized:", ":type:")]
    kind = entry.get(":type:", "no :type:")
    return f"{kind} with {', '.join(keys[:8]) or 'no fields'}"


def _space_signature(entry: dict[str, Any], what: str, path) -> tuple:
    n = entry.get("n")
    if n not in (None, "None"):
        try:
            return ("discrete", int(n))
        except (TypeError, ValueError):
            raise RQError(
                f"{path}: {what} space: no readable size in `data` (n = {n!r}; found "
                f"{_found(entry)})"
            ) from None
    shape = _saved_shape(entry)
    if shape is None:
        raise RQError(
            f"{path}: {what} space: no readable shape in `data` (found {_found(entry)}); "
            "this zip's format is not one rq reads"
        )
    return ("box", shape, entry.get("dtype"))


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
        saved, wanted = _space_signature(entry, what, path), _task_signature(space)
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


def space_from_json(entry: dict[str, Any], what: str, path="the zip") -> gym.Space:
    """Rebuild a Box/Discrete space from its JSON metadata (used when no task is given)."""
    saved = _space_signature(entry, what, path)
    try:
        if saved[0] == "discrete":
            return gym.spaces.Discrete(saved[1], start=int(entry.get("start", 0) or 0))
        shape = saved[1]
        dtype = np.dtype(entry.get("dtype") or "float32")
        low = _parse_array(entry.get("low_repr") or entry["low"], shape).reshape(shape)
        high = _parse_array(entry.get("high_repr") or entry["high"], shape).reshape(shape)
        return gym.spaces.Box(
            low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype
        )
    except (KeyError, ValueError, TypeError) as exc:
        raise RQError(
            f"{path}: {what} space: cannot read its bounds in `data` ({type(exc).__name__}: "
            f"{exc}; found {_found(entry)}); pass --task T"
        ) from None


_MEMO_OPS = {"PROTO", "FRAME", "BINPUT", "LONG_BINPUT", "PUT", "BINGET", "LONG_BINGET", "GET"}


def pickle_literals(entry: Any, limit: int = 1 << 16) -> list[Any]:
    """The literal values (str, int, float, bytes) written in a ``:serialized:`` entry, in order.

    The pickle is *disassembled* (``pickletools.genops``), never loaded: no global is looked up
    and no object is built, so a payload stays inert bytes. [] when it cannot be parsed."""
    import base64
    import binascii
    import pickletools

    if not isinstance(entry, dict) or not isinstance(entry.get(":serialized:"), str):
        return []
    try:
        blob = base64.b64decode(entry[":serialized:"].encode(), validate=False)
        if len(blob) > limit:
            return []
        return [
            arg
            for op, arg, _ in pickletools.genops(blob)
            if op.name not in _MEMO_OPS and isinstance(arg, str | int | float | bytes)
        ]
    except (ValueError, binascii.Error, UnicodeDecodeError):
        return []


def _constant_fn_value(entry: Any) -> float | None:
    """The ``val`` of SB3 1.x's ``constant_fn(val)`` closure, read from the pickle's literals."""
    literals = pickle_literals(entry)
    floats = [v for v in literals if isinstance(v, float)]
    if "constant_fn.<locals>.func" in literals and len(floats) == 1:
        return floats[0]
    return None


def _schedule_value(entry: Any, default: float) -> float:
    """The constant of a serialized schedule (``ConstantSchedule(val=0.0003)``, SB3 1.x's
    ``constant_fn`` closure), else ``default``."""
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
        value = _constant_fn_value(entry)
        if value is not None:
            return value
    return default


def _train_freq(data: dict[str, Any]):
    """``TrainFreq(n, unit)``: rq's record, else the literals of SB3's pickled namedtuple."""
    from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

    freq = data.get("rq_train_freq")
    if not freq:
        literals = pickle_literals(data.get("train_freq"))
        ints = [v for v in literals if isinstance(v, int) and not isinstance(v, bool)]
        units = [v for v in literals if v in ("step", "episode")]
        ok = "TrainFreq" in literals and len(ints) == 1 and len(units) == 1
        freq = [ints[0], units[0]] if ok else [1, "step"]
    n, unit = (list(freq) + [None, None])[:2] if isinstance(freq, list | tuple) else (None, None)
    if not (type(n) is int and n >= 1 and unit in ("step", "episode")):
        raise RQError(f"the zip's rq_train_freq is {freq!r}, not [n >= 1, 'step'|'episode']")
    return TrainFreq(n, TrainFrequencyUnit(unit))


def _numpy_scalar(entry: Any) -> float | None:
    """A pickled numpy scalar (SB3 1.x's ``target_entropy``): its dtype code and raw bytes."""
    literals = pickle_literals(entry)
    raw = [v for v in literals if isinstance(v, bytes)]
    codes = [v for v in literals if isinstance(v, str) and re.fullmatch(r"[fiu][248]", v)]
    if "scalar" not in literals or len(raw) != 1 or len(codes) != 1:
        return None
    order = ">" if ">" in literals else "<"
    dtype = np.dtype(order + codes[0])
    if len(raw[0]) != dtype.itemsize:
        return None
    return float(np.frombuffer(raw[0], dtype=dtype)[0])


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
    # an older module path of the same class (torch's, SB3 1.x's): only within those packages,
    # never a same-named class of another module (``evil.module.ReLU``)
    trusted = ("torch.", "stable_baselines3.", "sb3_contrib.")
    if m and m.group(2) in by_name and m.group(1).startswith(trusted):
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
                    "running the zip's pickle; if you trust the file, load it in Python with rqcli.load_model(path, trust=True)"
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
        "load it in Python with rqcli.load_model(path, trust=True)"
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
            given = obs_space
            out[key] = given if given is not None else space_from_json(entry, "observation", path)
        elif key == "action_space":
            given = act_space
            out[key] = given if given is not None else space_from_json(entry, "action", path)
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
            out[key] = _train_freq(data)
        elif key == "target_entropy":  # SB3 1.x: a numpy.float32; "auto" is -dim(actions)
            value = _numpy_scalar(entry)
            out[key] = "auto" if value is None else value
        else:
            out[key] = None  # anything else (action noise, callbacks, ...) is dropped
    return out
