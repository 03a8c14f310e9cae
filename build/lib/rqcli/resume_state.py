"""What a checkpoint needs beyond weights and buffer for a resumed run to equal an unbroken one.

A checkpoint is written at the start of a rollout (``rqcli.checkpoints``). Resuming from it
makes the same updates as the uninterrupted run only if everything random and everything in
flight is where it was:

- the random generators: Python's ``random``, numpy's global one (SB3's replay sampling and
  epsilon-greedy), torch's CPU generator (action sampling), and the model's action space
  (SB3's random actions before ``learning_starts``), saved as plain data;
- each env's episode in progress: :class:`EpisodeLog` records how the episode was reset (its
  seed, or the env's generator state just before the reset) and every action since; resuming
  resets the env the same way and replays the actions, which rebuilds the env and every
  wrapper (step counters, reward-channel sums, Monitor's episode return), and hands SB3 the
  observation the unbroken run had (``_last_obs``).

- gSDE's exploration matrices (``use_sde``), which SB3 redraws at a rollout's start just
  before the checkpoint hook runs: saved as they were, and put back, with the generators, at
  the first rollout's start after resuming (:func:`apply_pending`), after SB3's redraw.

Not restored: SB3's logging deques (``ep_info_buffer``), which change TensorBoard's rolling
means for a while but no weight.
"""

from __future__ import annotations

import base64
import random
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th

from rqcli.errors import RQError

RESUME_FILE = "resume.json"

__all__ = ["RESUME_FILE", "EpisodeLog", "capture", "restore"]


def _jsonable_action(action: Any) -> Any:
    arr = np.asarray(action)
    return arr.item() if arr.ndim == 0 else arr.tolist()


class EpisodeLog(gym.Wrapper):
    """Records how the current episode was reset and the actions taken since (as data)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._reset: dict[str, Any] | None = None
        self._actions: list[Any] = []

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            spec: dict[str, Any] = {"seed": int(seed)}
        else:
            spec = {"rng": self.env.unwrapped.np_random.bit_generator.state}
        spec["options"] = options
        self._reset, self._actions = spec, []
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._actions.append(_jsonable_action(action))
        return self.env.step(action)

    def rq_episode_record(self) -> dict[str, Any] | None:
        if self._reset is None:
            return None
        return {"reset": self._reset, "actions": list(self._actions)}

    def rq_rebuild_episode(self, record: dict[str, Any]):
        """Reset as ``record`` says and replay its actions: the observation after the last one."""
        spec = record["reset"]
        if "seed" in spec:
            obs, _ = self.reset(seed=int(spec["seed"]), options=spec.get("options"))
        else:
            self.env.unwrapped.np_random.bit_generator.state = spec["rng"]
            obs, _ = self.reset(options=spec.get("options"))
        space = self.action_space
        for action in record["actions"]:
            a = (
                np.asarray(action, dtype=space.dtype)
                if isinstance(space, gym.spaces.Box)
                else action
            )
            obs, _, terminated, truncated, _ = self.step(a)
            if terminated or truncated:
                raise RQError("the episode in progress ended while being replayed: not exact")
        return obs


def _space_rng(space: gym.Space) -> dict[str, Any]:
    return space.np_random.bit_generator.state


def _tensor_text(t: th.Tensor) -> dict[str, Any]:
    arr = t.detach().cpu().numpy()
    return {
        "dtype": str(arr.dtype),
        "shape": list(arr.shape),
        "data": base64.b64encode(arr.tobytes()).decode(),
    }


def _text_tensor(d: dict[str, Any], like: th.Tensor) -> th.Tensor:
    arr = np.frombuffer(base64.b64decode(d["data"]), dtype=np.dtype(d["dtype"])).reshape(d["shape"])
    return th.as_tensor(arr.copy(), device=like.device)


def _sde_dists(model) -> dict[str, Any]:
    """The gSDE distributions of ``model`` (SAC's actor, PPO's policy), by name."""
    from stable_baselines3.common.distributions import StateDependentNoiseDistribution

    out = {}
    for name, owner in (("actor", getattr(model, "actor", None)), ("policy", model.policy)):
        dist = getattr(owner, "action_dist", None)
        if isinstance(dist, StateDependentNoiseDistribution):
            out[name] = dist
    return out


_SDE_FIELDS = ("exploration_mat", "exploration_matrices")


def capture(model) -> dict[str, Any]:
    """The state above, of ``model`` and its VecEnv, as JSON-ready data."""
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "python_random": [random.getstate()[0], list(random.getstate()[1]), None],
        "numpy_random": [np_state[0], np_state[1].tolist(), *map(_plain, np_state[2:])],
        "torch_random": base64.b64encode(th.get_rng_state().numpy().tobytes()).decode(),
        "action_space": _space_rng(model.action_space),
        "episode_num": int(getattr(model, "_episode_num", 0)),
        "episodes": None,
        "sde": {
            name: {
                f: _tensor_text(getattr(d, f))
                for f in _SDE_FIELDS
                if getattr(d, f, None) is not None
            }
            for name, d in _sde_dists(model).items()
        },
    }
    env = model.get_env()
    if env is not None:
        try:
            state["episodes"] = env.env_method("rq_episode_record")
        except AttributeError:  # an env rq did not build (no EpisodeLog): not rebuilt
            state["episodes"] = None
    return state


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def restore(model, state: dict[str, Any]) -> list[str]:
    """Put ``state`` (from :func:`capture`) back into ``model`` and its env; returns what could
    not be restored (empty when the resume is exact)."""
    missed: list[str] = []
    if not isinstance(state, dict) or not isinstance(state.get("python_random"), list):
        raise RQError(f"the checkpoint's {RESUME_FILE} is damaged (not a resume state)")
    model._rq_pending_rng = state  # applied at the first rollout's start (apply_pending)
    episodes = state.get("episodes")
    env = model.get_env()
    if env is None or not episodes or len(episodes) != env.num_envs or None in episodes:
        missed.append("the episodes in progress (restarted)")
        return missed
    obs = [
        env.env_method("rq_rebuild_episode", rec, indices=[i])[0] for i, rec in enumerate(episodes)
    ]
    space = env.observation_space
    if isinstance(obs[0], dict):
        model._last_obs = {
            k: np.stack([o[k] for o in obs]).astype(space[k].dtype, copy=False) for k in obs[0]
        }
    else:
        model._last_obs = np.stack([np.asarray(o) for o in obs]).astype(space.dtype, copy=False)
    model._last_episode_starts = np.array([not rec["actions"] for rec in episodes])
    if hasattr(env, "_reset_seeds"):
        env._reset_seeds()  # the rebuilt envs are not reset again with the run's first seeds
    return missed


def apply_pending(model) -> None:
    """The generators (and gSDE matrices) of :func:`restore`, put back at the first rollout's
    start after resuming: the point in the loop where :func:`capture` took them."""
    state = getattr(model, "_rq_pending_rng", None)
    if state is None:
        return
    del model._rq_pending_rng
    try:
        version, internal, _ = state["python_random"]
        random.setstate((version, tuple(internal), None))
        name, keys, pos, has_gauss, cached = state["numpy_random"]
        np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
        raw = base64.b64decode(state["torch_random"])
        th.set_rng_state(th.from_numpy(np.frombuffer(raw, dtype=np.uint8).copy()))
        model.action_space.np_random.bit_generator.state = state["action_space"]
        model._episode_num = int(state.get("episode_num", 0))
        dists = _sde_dists(model)
        for owner, fields in (state.get("sde") or {}).items():
            for field, saved in fields.items():
                setattr(dists[owner], field, _text_tensor(saved, getattr(dists[owner], field)))
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        raise RQError(f"the checkpoint's {RESUME_FILE} is damaged ({type(exc).__name__})") from None
