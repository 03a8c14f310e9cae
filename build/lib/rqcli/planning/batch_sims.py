"""Batched rollouts for sampling planners: K open-loop action sequences of H steps from one
snapshot of the real env, with what the planner scores (add-on reward, observations for the
prior's log pi, terminations) for all K x H steps at once.

One protocol, three implementations, picked by :func:`batch_simulator`:

- :class:`MountainCarBatch`: MountainCarContinuous's equations vectorized in numpy over K;
- :class:`MujocoBatch`: the physics of all K sequences in one ``mujoco.rollout`` call
  (MuJoCo's multi-threaded C loop, ``frame_skip`` substeps per env step). Observations,
  features, rewards and terminations are rebuilt from the rolled-out states: vectorized for
  Hopper (``qpos[1:]``, clipped ``qvel``, its health test), and for other MuJoCo envs by
  replaying each step's last substep in a scratch copy and calling the env's own
  ``_get_obs`` / ``_get_rew`` / ``is_healthy`` (exact, slower: Python per step);
- :class:`LoopBatch`: any env with snapshots (:mod:`rqcli.planning.simulators`, e.g.
  parking): one env copy restored and stepped in Python, K x H ``env.step`` calls. It is also
  the reference the batched ones are tested and timed against.

The add-on is evaluated on all K x H transitions in one call (:func:`addon_batch`) from the
task's features; a Python add-on, or an expression that does not vectorize, runs per row.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from rqcli.addons import AddOn
from rqcli.errors import RQError
from rqcli.planning.simulators import restore
from rqcli.tasks import Task

__all__ = ["Rollouts", "batch_simulator", "addon_batch", "LoopBatch", "MujocoBatch"]


@dataclass
class Rollouts:
    """K rollouts of H steps: ``obs[k, t]`` is s_t (s_0 the snapshot's), ``actions[k, t]``
    u_t in env units, ``addon``/``basic`` r_R and r of step t, ``alive[k, t]`` whether step t
    happened (no termination before it), ``terminated[k, t]`` whether it ended the episode."""

    obs: np.ndarray
    actions: np.ndarray
    addon: np.ndarray
    basic: np.ndarray
    alive: np.ndarray
    terminated: np.ndarray
    physics_time: float = 0.0  # seconds in the simulator (the rest is rebuilding and add-on)
    env_steps: int = 0
    extra: dict = field(default_factory=dict)


def _alive(terminated: np.ndarray) -> np.ndarray:
    """alive[:, t] = no termination at steps < t."""
    dead_before = np.cumsum(terminated, axis=1) - terminated
    return dead_before == 0


def addon_batch(
    addon: AddOn, obs, actions, next_obs, features: dict[str, np.ndarray]
) -> np.ndarray:
    """r_R of N transitions (rows); features are (N,) arrays. A YAML expression is evaluated
    once on the whole batch (vectors of components: ``obs[0]`` is the first component of every
    row) and checked against the per-row value of the first and last rows; any other add-on, or
    an expression whose batch value does not match, is evaluated row by row."""
    n = len(obs)
    if addon.kind == "yaml" and n > 1:
        cols = {k: np.asarray(v, dtype=np.float64) for k, v in features.items()}
        try:
            value = addon.columns_value(obs.T, actions.T, next_obs.T, cols)
            value = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
        except Exception:  # noqa: BLE001 - not vectorizable: rows below
            value = None
        if value is not None:
            probe = [0, n - 1]
            rows = [_row(addon, obs, actions, next_obs, features, i) for i in probe]
            if np.allclose(value[probe], rows, rtol=1e-9, atol=1e-12) and np.isfinite(value).all():
                return value
    return np.array([_row(addon, obs, actions, next_obs, features, i) for i in range(n)])


def _row(addon, obs, actions, next_obs, features, i) -> float:
    return addon(obs[i], actions[i], next_obs[i], {}, {k: float(v[i]) for k, v in features.items()})


class BatchSimulator:
    """``rollout(state, obs, actions[K, H, A]) -> Rollouts`` from a snapshot of the real env
    (``state``, from :func:`rqcli.planning.simulators.snapshot`) and its observation."""

    def __init__(self, task: Task, addon: AddOn, make_env):
        self.task, self.addon = task, addon
        self.env = make_env()  # the scratch copy snapshots are restored into
        self.env.reset(seed=0)  # (its state is replaced at every rollout)
        space = self.env.action_space
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)

    def close(self) -> None:
        self.env.close()


class LoopBatch(BatchSimulator):
    """One env copy, restored and stepped in Python for every sample (any snapshot-able env)."""

    def rollout(self, state, obs0, actions: np.ndarray) -> Rollouts:
        k, h = actions.shape[:2]
        obs = np.zeros((k, h, *self.env.observation_space.shape))
        addon, basic, term = np.zeros((k, h)), np.zeros((k, h)), np.zeros((k, h), dtype=bool)
        t0, steps = time.perf_counter(), 0
        for i in range(k):
            restore(self.env, state)
            o = obs0
            for t in range(h):
                obs[i, t] = o
                o, r, terminated, _, info = self.env.step(actions[i, t])
                addon[i, t], basic[i, t] = r, info["rq"]["basic"]
                steps += 1
                if terminated:
                    term[i, t] = True
                    break
        dt = time.perf_counter() - t0
        return Rollouts(obs, actions, addon, basic, _alive(term), term, dt, steps)


class MountainCarBatch(BatchSimulator):
    """MountainCarContinuous-v0's step, vectorized over the K sequences (float32 state, as
    the env keeps it)."""

    def rollout(self, state, obs0, actions: np.ndarray) -> Rollouts:
        restore(self.env, state)
        core = self.env.unwrapped
        k, h = actions.shape[:2]
        s = np.tile(np.asarray(core.state, dtype=np.float32), (k, 1))
        obs, nxt = np.zeros((k, h, 2), np.float32), np.zeros((k, h, 2), np.float32)
        term = np.zeros((k, h), dtype=bool)
        basic = np.zeros((k, h))
        t0 = time.perf_counter()
        for t in range(h):
            obs[:, t] = s
            pos, vel = s[:, 0].astype(np.float64), s[:, 1].astype(np.float64)
            a = actions[:, t, 0].astype(np.float64)
            force = np.clip(a, core.min_action, core.max_action)
            vel = np.clip(
                vel + force * core.power - 0.0025 * np.cos(3 * pos), -core.max_speed, core.max_speed
            )
            pos = np.clip(pos + vel, core.min_position, core.max_position)
            vel = np.where((pos == core.min_position) & (vel < 0), 0.0, vel)
            done = (pos >= core.goal_position) & (vel >= core.goal_velocity)
            basic[:, t] = np.where(done, 100.0, 0.0) - 0.1 * a**2
            term[:, t] = done
            s = np.stack([pos, vel], axis=1).astype(np.float32)
            nxt[:, t] = s
        dt = time.perf_counter() - t0
        n = k * h
        flat_next = nxt.reshape(n, 2).astype(np.float64)
        force = actions[..., 0].reshape(n).astype(np.float64)
        feats = {
            "position": flat_next[:, 0],
            "velocity": flat_next[:, 1],
            "force": force,
            "neg_force": (force < 0).astype(np.float64),
            "at_goal": term.reshape(n).astype(np.float64),
        }
        r_r = addon_batch(self.addon, obs.reshape(n, 2), actions.reshape(n, -1), flat_next, feats)
        alive = _alive(term)
        return Rollouts(obs, actions, r_r.reshape(k, h), basic, alive, term, dt, int(alive.sum()))


class MujocoBatch(BatchSimulator):
    """All K sequences through one ``mujoco.rollout`` call (``threads`` MjData), then the
    observations, features, rewards and terminations rebuilt from the states."""

    def __init__(self, task: Task, addon: AddOn, make_env, threads: int = 2):
        import mujoco

        super().__init__(task, addon, make_env)
        self.mj = mujoco
        core = self.env.unwrapped
        self.core, self.model = core, core.model
        self.frame_skip = int(core.frame_skip)
        self.datas = [mujoco.MjData(self.model) for _ in range(max(1, threads))]
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.nq, self.nv = self.model.nq, self.model.nv
        self.hopper = type(core).__name__ == "HopperEnv"

    def rollout(self, state, obs0, actions: np.ndarray) -> Rollouts:
        from mujoco import rollout as mj_rollout

        mj, model, core = self.mj, self.model, self.core
        restore(self.env, state)
        k, h = actions.shape[:2]
        fs = self.frame_skip
        ctrl = np.clip(actions, self.low, self.high)
        x0 = np.empty(mj.mj_stateSize(model, self.spec))
        mj.mj_getState(model, core.data, x0, self.spec)
        warm = np.array(core.data.qacc_warmstart)
        controls = np.repeat(ctrl, fs, axis=1)  # (K, H * frame_skip, nu)
        t0 = time.perf_counter()
        states, _ = mj_rollout.rollout(
            model,
            self.datas,
            np.tile(x0, (k, 1)),
            controls,
            initial_warmstart=np.tile(warm, (k, 1)),
        )
        physics = time.perf_counter() - t0
        obs0 = np.asarray(obs0, dtype=np.float64)
        if self.hopper:
            out = self._hopper(states, ctrl, obs0, x0)
        else:
            out = self._replay(states, ctrl, obs0)
        obs, nxt, basic, term, feats = out
        n = k * h
        r_r = addon_batch(
            self.addon,
            obs.reshape(n, -1),
            ctrl.reshape(n, -1),
            nxt.reshape(n, -1),
            {key: v.reshape(n) for key, v in feats.items()},
        )
        alive = _alive(term)
        return Rollouts(obs, ctrl, r_r.reshape(k, h), basic, alive, term, physics, int(alive.sum()))

    def _qpos_qvel(self, states):
        return states[..., 1 : 1 + self.nq], states[..., 1 + self.nq : 1 + self.nq + self.nv]

    def _hopper(self, states, ctrl, obs0, x0):
        """Hopper-v5's observation, reward and health test on all states at once."""
        core, fs = self.core, self.frame_skip
        after = states[:, fs - 1 :: fs]  # the state after each env step
        qpos, qvel = self._qpos_qvel(after)
        nxt = np.concatenate([qpos[..., 1:], np.clip(qvel, -10, 10)], axis=-1)
        obs = np.concatenate([np.broadcast_to(obs0, nxt[:, :1].shape), nxt[:, :-1]], axis=1)
        x_prev = np.concatenate([np.full((len(qpos), 1), x0[1]), qpos[:, :-1, 0]], axis=1)
        v_x = (qpos[..., 0] - x_prev) / core.dt
        z, angle = qpos[..., 1], qpos[..., 2]
        rest = np.concatenate([qpos[..., 2:], qvel], axis=-1)
        lo, hi = core._healthy_state_range
        healthy = np.all((rest > lo) & (rest < hi), axis=-1)
        healthy &= (z > core._healthy_z_range[0]) & (z < core._healthy_z_range[1])
        healthy &= (angle > core._healthy_angle_range[0]) & (angle < core._healthy_angle_range[1])
        ctrl_cost = core._ctrl_cost_weight * np.sum(np.square(ctrl), axis=-1)
        basic = core._forward_reward_weight * v_x + healthy * core._healthy_reward - ctrl_cost
        term = ~healthy if core._terminate_when_unhealthy else np.zeros_like(healthy)
        feats = {"z": z, "v_x": v_x, "v_y": np.zeros_like(z)}
        return obs, nxt, basic, term, feats

    def _replay(self, states, ctrl, obs0):
        """Any MuJoCo env: each step's last substep replayed in the scratch copy, then the
        env's own observation, reward and health code (exact, one Python pass per step)."""
        mj, model, core, fs = self.mj, self.model, self.core, self.frame_skip
        data = core.data
        k, h = ctrl.shape[:2]
        start = np.empty(mj.mj_stateSize(model, self.spec))
        mj.mj_getState(model, data, start, self.spec)
        before0 = self._xy(data)
        obs = np.zeros((k, h, len(obs0)))
        nxt, basic = np.zeros_like(obs), np.zeros((k, h))
        term = np.zeros((k, h), dtype=bool)
        feats = {name: np.zeros((k, h)) for name in self.task.feature_names}
        for i in range(k):
            before, o = before0, obs0
            for t in range(h):
                j = t * fs + fs - 2  # the state before the step's last substep
                mj.mj_setState(model, data, states[i, j] if j >= 0 else start, self.spec)
                data.ctrl[:] = ctrl[i, t]
                mj.mj_step(model, data)
                mj.mj_rnePostConstraint(model, data)
                after = self._xy(data)
                vx, vy = (after - before) / core.dt
                before = after
                obs[i, t], o = o, core._get_obs()
                nxt[i, t] = o
                reward, _ = core._get_rew(vx, ctrl[i, t])
                basic[i, t] = reward
                term[i, t] = (not core.is_healthy) and core._terminate_when_unhealthy
                info = {"x_velocity": vx, "y_velocity": vy}
                f = self.task.features(core, obs[i, t], ctrl[i, t], o, reward, info)
                for name in feats:
                    feats[name][i, t] = f[name]
        return obs, nxt, basic, term, feats

    def _xy(self, data) -> np.ndarray:
        core = self.core
        if hasattr(core, "_main_body"):
            return data.body(core._main_body).xpos[:2].copy()
        from gymnasium.envs.mujoco.humanoid_v5 import mass_center

        return np.asarray(mass_center(self.model, data)).copy()


def batch_simulator(task: Task, addon: AddOn, make_env, kind: str = "auto", threads: int = 2):
    """The batched simulator for ``task`` (``kind="auto"``), or the Python loop (``"loop"``)."""
    if kind not in ("auto", "loop"):
        raise RQError(f"unknown simulator kind {kind!r}; choose auto or loop")
    if kind == "loop" or not isinstance(task.spaces()[1], gym.spaces.Box):
        return LoopBatch(task, addon, make_env)
    if task.family == "mujoco":
        return MujocoBatch(task, addon, make_env, threads=threads)
    if task.env_id.startswith("MountainCarContinuous"):
        return MountainCarBatch(task, addon, make_env)
    return LoopBatch(task, addon, make_env)
