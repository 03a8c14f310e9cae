"""Simulator snapshots: save an env's full state and put it back, in the same or another instance.

The planner uses the simulator itself as its model. ``snapshot(env)`` returns an opaque state
that later stepping does not change; ``restore(env, state)`` puts it into ``env`` (the same env,
or another env made the same way, e.g. the planner's own copy of the real env); the
snapshot stays valid, so one snapshot can be restored many times.

A snapshot has two parts:

- the wrapper chain, outermost first: :class:`rqcli.channels.RewardChannels` (``_obs``,
  ``_sums``, ``_metric_acc``, ``_length``, so episode sums and ``info["rq_episode"]`` stay
  right), ``TimeLimit`` (elapsed steps), ``OrderEnforcing``; other wrappers: their plain-data
  attributes (numbers, strings, arrays and containers of those);
- the core env, by family:

  * classic control (CartPole, MountainCar, Acrobot, Pendulum): its plain-data attributes
    (``state``, ``steps_beyond_terminated``, ``last_u``, ...);
  * highway-env (``AbstractEnv``): one deep copy of the road (all vehicles), the controlled
    vehicles and the env's RNG, which the road shares, plus ``time``, ``steps``, ``done``.
    The road network and its lanes never change during an episode and are shared, not copied;
    the observation and action types follow ``env.vehicle`` (their private vehicle
    overrides are copied along when set);
  * MuJoCo (``MujocoEnv``): ``mj_getState(mjSTATE_INTEGRATION)`` of ``env.unwrapped.data``
    (time, qpos, qvel, act, warm start, controls, applied forces, mocap), restored with
    ``mj_setState`` and ``mj_forward``. ``mj_forward`` recomputes body positions from qpos,
    while an env that was stepped holds those of its last substep; Ant/Humanoid read them
    before stepping (x/y velocity), so the body/geom/site frames and centres of mass are saved
    and written back after ``mj_forward`` too. Trajectories after a restore are bit-identical;
  * any env defining ``rq_snapshot() -> state`` and ``rq_restore(state)`` on its unwrapped
    class (the extension point for custom envs);
  * and, for all of them, the env's ``np_random`` state.

Anything else raises :class:`RQError`. Nothing here renders.

``restore(env, state, consume=True)`` uses a snapshot up: its objects move into ``env``
without the copies that keep it restorable (the planner does this at a node's last
expansion, after which the node's snapshot is never needed again).

Skipping the observation of steps nobody reads is :mod:`rqcli.planning.unobserved`.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.errors import RQError

__all__ = [
    "snapshot",
    "restore",
    "supports_snapshots",
    "env_family",
    "wrapper_chain",
    "copy_obs",
]

_WRAPPER_SKIP = {
    "env",
    "_action_space",
    "_observation_space",
    "_metadata",
    "_cached_spec",
    "_saved_kwargs",
}
_CORE_SKIP = {
    "np_random",
    "_np_random",
    "_np_random_seed",
    "action_space",
    "observation_space",
    "spec",
    "metadata",
    "render_mode",
    "screen",
    "clock",
    "isopen",
    "viewer",
}
# Derived MuJoCo quantities that envs read between steps (see the module docstring).
_MUJOCO_DERIVED = (
    "xpos",
    "xquat",
    "xmat",
    "xipos",
    "ximat",
    "xanchor",
    "xaxis",
    "geom_xpos",
    "geom_xmat",
    "site_xpos",
    "site_xmat",
    "subtree_com",
    "cinert",
    "cvel",
    "cdof",
    "cfrc_ext",
    "cfrc_int",
    "sensordata",
)
_NOT_PLAIN = object()


def _plain_copy(value: Any, depth: int = 0) -> Any:
    """A copy of plain data (numbers, strings, arrays, containers of those), else ``_NOT_PLAIN``."""
    if value is None or isinstance(value, bool | int | float | str | np.generic):
        return value
    if isinstance(value, np.ndarray):
        return _NOT_PLAIN if value.dtype == object else value.copy()
    if depth > 4:
        return _NOT_PLAIN
    if isinstance(value, list | tuple):
        items = [_plain_copy(v, depth + 1) for v in value]
        if any(v is _NOT_PLAIN for v in items):
            return _NOT_PLAIN
        return type(value)(items) if isinstance(value, list) else tuple(items)
    if isinstance(value, dict):
        items = {k: _plain_copy(v, depth + 1) for k, v in value.items()}
        if any(v is _NOT_PLAIN for v in items.values()):
            return _NOT_PLAIN
        return items
    return _NOT_PLAIN


def _plain_attributes(obj: Any, skip: set[str]) -> dict[str, Any]:
    out = {}
    for key, value in vars(obj).items():
        if key in skip:
            continue
        copied = _plain_copy(value)
        if copied is not _NOT_PLAIN:
            out[key] = copied
    return out


def _set_attributes(obj: Any, values: dict[str, Any], consume: bool = False) -> None:
    for key, value in values.items():
        setattr(obj, key, value if consume else _plain_copy(value))


# ---- wrappers ------------------------------------------------------------------------------
def wrapper_chain(env: gym.Env) -> list[gym.Env]:
    """The wrappers around ``env``'s core env, outermost first."""
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(env)
        env = env.env
    return chain


def _wrapper_state(wrapper: gym.Wrapper) -> dict[str, Any]:
    from rqcli.channels import RewardChannels

    if isinstance(wrapper, RewardChannels):
        return {
            "_obs": copy_obs(wrapper._obs),
            "_sums": dict(wrapper._sums),
            "_metric_acc": dict(wrapper._metric_acc),
            "_length": int(wrapper._length),
        }
    if isinstance(wrapper, gym.wrappers.TimeLimit):
        return {"_elapsed_steps": wrapper._elapsed_steps}
    if isinstance(wrapper, gym.wrappers.OrderEnforcing):
        return {"_has_reset": wrapper._has_reset}
    if isinstance(wrapper, gym.wrappers.PassiveEnvChecker):
        return {}  # only "checked once" flags
    return _plain_attributes(wrapper, _WRAPPER_SKIP)


def copy_obs(obs: Any) -> Any:
    """A copy of an observation that later steps cannot change."""
    return obs.copy() if isinstance(obs, np.ndarray) else copy.deepcopy(obs)


def _restore_wrapper(wrapper: gym.Wrapper, state: dict[str, Any], consume: bool) -> None:
    from rqcli.channels import RewardChannels

    if isinstance(wrapper, RewardChannels):
        if consume:
            wrapper._obs, wrapper._sums = state["_obs"], state["_sums"]
            wrapper._metric_acc = state["_metric_acc"]
        else:
            wrapper._obs = copy_obs(state["_obs"])
            wrapper._sums = dict(state["_sums"])
            wrapper._metric_acc = dict(state["_metric_acc"])
        wrapper._length = state["_length"]
        return
    _set_attributes(wrapper, state, consume)


# ---- core envs -----------------------------------------------------------------------------
def _is_highway(core: gym.Env) -> bool:
    try:
        from highway_env.envs.common.abstract import AbstractEnv
    except ImportError:  # pragma: no cover
        return False
    return isinstance(core, AbstractEnv)


def _is_mujoco(core: gym.Env) -> bool:
    try:
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
    except ImportError:  # pragma: no cover
        return False
    return isinstance(core, MujocoEnv)


def env_family(env: gym.Env) -> str | None:
    """``"custom"``, ``"highway"``, ``"mujoco"``, ``"classic"``, or None when unsupported."""
    core = env.unwrapped
    if callable(getattr(core, "rq_snapshot", None)) and callable(getattr(core, "rq_restore", None)):
        return "custom"
    if _is_highway(core):
        return "highway"
    if _is_mujoco(core):
        return "mujoco"
    if type(core).__module__.startswith("gymnasium.envs.classic_control"):
        return "classic"
    return None


def supports_snapshots(env: gym.Env) -> bool:
    return env_family(env) is not None


def _rng_state(core: gym.Env) -> Any:
    # The bit generator's state (plain data, ~2 us) rather than a deep copy of the Generator
    # (~50 us): restoring it gives the same stream.
    rng = getattr(core, "_np_random", None)
    if rng is None:
        return None
    if isinstance(rng, np.random.Generator):
        return ("bit_generator", type(rng.bit_generator), rng.bit_generator.state)
    return ("object", copy.deepcopy(rng))


def _restore_rng(core: gym.Env, state: Any, consume: bool) -> None:
    if state[0] == "object":
        core._np_random = state[1] if consume else copy.deepcopy(state[1])
        return
    _, bit_type, bit_state = state
    rng = getattr(core, "_np_random", None)
    if not (isinstance(rng, np.random.Generator) and type(rng.bit_generator) is bit_type):
        # a new Generator: never one shared with another env or with a snapshot
        rng = np.random.Generator(bit_type())
        core._np_random = rng
    rng.bit_generator.state = bit_state  # copies the values in


def _highway_static_memo(core) -> dict[int, Any]:
    # The road network and its lanes are static: share them between copies.
    network = core.road.network
    memo: dict[int, Any] = {id(network): network}
    for tos in network.graph.values():
        for lanes in tos.values():
            for lane in lanes:
                memo[id(lane)] = lane
    return memo


def _highway_snapshot(core) -> dict[str, Any]:
    if core.road is None:
        raise RQError("cannot snapshot a highway-env env before reset()")
    payload = {
        "road": core.road,
        "controlled_vehicles": list(core.controlled_vehicles),
        "np_random": core._np_random,
        "action_vehicle": getattr(core.action_type, "_ActionType__controlled_vehicle", None),
        "observer_vehicle": getattr(
            core.observation_type, "_ObservationType__observer_vehicle", None
        ),
        "last_action": getattr(core.action_type, "last_action", None),
    }
    memo = _highway_static_memo(core)
    return {
        "memo": dict(memo),
        "payload": copy.deepcopy(payload, memo),
        "time": core.time,
        "steps": core.steps,
        "done": core.done,
        "enable_auto_render": core.enable_auto_render,
    }


def _highway_restore(core, state: dict[str, Any], consume: bool) -> None:
    payload = state["payload"] if consume else copy.deepcopy(state["payload"], dict(state["memo"]))
    core.road = payload["road"]
    core.controlled_vehicles = payload["controlled_vehicles"]
    core._np_random = payload["np_random"]
    if payload["action_vehicle"] is not None:
        core.action_type.controlled_vehicle = payload["action_vehicle"]
    if payload["observer_vehicle"] is not None:
        core.observation_type.observer_vehicle = payload["observer_vehicle"]
    if payload["last_action"] is not None:
        core.action_type.last_action = payload["last_action"]
    core.time, core.steps, core.done = state["time"], state["steps"], state["done"]
    core.enable_auto_render = state["enable_auto_render"]


def _mujoco_snapshot(core) -> dict[str, Any]:
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    vec = np.empty(mujoco.mj_stateSize(core.model, spec), dtype=np.float64)
    mujoco.mj_getState(core.model, core.data, vec, spec)
    derived = {name: getattr(core.data, name).copy() for name in _MUJOCO_DERIVED}
    return {"state": vec, "derived": derived, "nq": core.model.nq, "nv": core.model.nv}


def _mujoco_restore(core, state: dict[str, Any]) -> None:
    import mujoco

    if (core.model.nq, core.model.nv) != (state["nq"], state["nv"]):
        raise RQError("this MuJoCo snapshot was taken from a different model")
    mujoco.mj_setState(core.model, core.data, state["state"], mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(core.model, core.data)
    for name, value in state["derived"].items():
        getattr(core.data, name)[...] = value


def _core_snapshot(core, family: str) -> Any:
    if family == "custom":
        return core.rq_snapshot()
    if family == "highway":
        return _highway_snapshot(core)
    if family == "mujoco":
        return _mujoco_snapshot(core)
    return _plain_attributes(core, _CORE_SKIP)


def _core_restore(core, family: str, state: Any, consume: bool) -> None:
    if family == "custom":
        core.rq_restore(state)
    elif family == "highway":
        _highway_restore(core, state, consume)
    elif family == "mujoco":
        _mujoco_restore(core, state)  # copies into MjData either way
    else:
        _set_attributes(core, state, consume)


# ---- public --------------------------------------------------------------------------------
def snapshot(env: gym.Env) -> dict[str, Any]:
    """The full state of ``env`` (wrappers included); unaffected by later steps of ``env``."""
    family = env_family(env)
    core = env.unwrapped
    if family is None:
        raise RQError(
            f"cannot snapshot a {type(core).__module__}.{type(core).__name__} env: the planner "
            "supports classic control, highway-env and MuJoCo envs, or envs whose class defines "
            "rq_snapshot() and rq_restore(state)"
        )
    chain = wrapper_chain(env)
    return {
        "family": family,
        "core_type": type(core),
        "wrapper_types": [type(w) for w in chain],
        "wrappers": [_wrapper_state(w) for w in chain],
        "core": _core_snapshot(core, family),
        "rng": None if family == "highway" else _rng_state(core),
    }


def restore(env: gym.Env, state: dict[str, Any], consume: bool = False) -> None:
    """Put a :func:`snapshot` into ``env`` (the same env or one made the same way).

    ``consume=True`` moves the snapshot's objects into ``env`` instead of copying them: faster,
    but the snapshot is used up and must not be restored again (nor read).
    """
    chain = wrapper_chain(env)
    core = env.unwrapped
    if type(core) is not state["core_type"] or [type(w) for w in chain] != state["wrapper_types"]:
        raise RQError(
            f"cannot restore a snapshot of a {state['core_type'].__name__} env into a "
            f"{type(core).__name__} env with different wrappers; make both envs the same way"
        )
    for wrapper, wrapper_state in zip(chain, state["wrappers"], strict=True):
        _restore_wrapper(wrapper, wrapper_state, consume)
    _core_restore(core, state["family"], state["core"], consume)
    if state["rng"] is not None:
        _restore_rng(core, state["rng"], consume)
