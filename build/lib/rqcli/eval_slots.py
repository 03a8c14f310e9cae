"""Env slots of the evaluator: one channel-wrapped env, stepped here or in a worker process.

``LocalSlot`` steps its env in this process; ``RemoteSlot`` in a forked (elsewhere spawned)
worker, for slow envs (highway-env). Both take ``reset_async(seed)`` / ``step_async(action)``
and return the result from ``wait()``: ``obs`` after a reset, ``(obs, done, record)`` after a
step, ``record`` being ``info["rq_episode"]`` when the episode ended.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Any

import gymnasium as gym

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.tasks import Task, get_task


class EnvFactory:
    """Builds the channel-wrapped eval env; picklable by task name / add-on path (spawn)."""

    def __init__(self, task: Task, addon: AddOn | None, render_mode: str | None = None):
        self.task, self.addon, self.render_mode = task, addon, render_mode
        self.task_name = task.name
        self.addon_path = str(addon.path) if addon is not None else None

    def __getstate__(self):
        state = dict(self.__dict__)
        state["task"] = state["addon"] = None  # Task holds lambdas: rebuild from names
        return state

    def __call__(self) -> gym.Env:
        task = self.task or get_task(self.task_name)
        addon = self.addon
        if addon is None and self.addon_path is not None:
            addon = load_addon(self.addon_path, task)
        return make_env(
            task,
            addon,
            channel="total" if addon else "basic",
            monitor=False,
            render_mode=self.render_mode,
        )


def reset_seeded(env: gym.Env, seed: int):
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    return obs


def _step(env: gym.Env, action):
    obs, _, terminated, truncated, info = env.step(action)
    done = bool(terminated or truncated)
    return obs, done, (info.get("rq_episode") if done else None)


class LocalSlot:
    def __init__(self, factory: EnvFactory):
        self.env = factory()
        self._pending: Any = None

    def reset_async(self, seed: int) -> None:
        self._pending = ("reset", seed)

    def step_async(self, action) -> None:
        self._pending = ("step", action)

    def wait(self):
        cmd, arg = self._pending
        self._pending = None
        return reset_seeded(self.env, arg) if cmd == "reset" else _step(self.env, arg)

    def close(self) -> None:
        self.env.close()


def _worker(conn, factory: EnvFactory) -> None:
    env = None
    try:
        env = factory()
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "close":
                break
            result = reset_seeded(env, arg) if cmd == "reset" else _step(env, arg)
            conn.send(("ok", result))
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception as exc:  # noqa: BLE001  (sent to the parent, raised there)
        tb = traceback.format_exc()
        try:
            conn.send(("error", (exc, tb)))
        except Exception:  # noqa: BLE001  (the exception itself does not pickle)
            conn.send(("error", (None, tb)))
    finally:
        if env is not None:
            env.close()
        conn.close()


class RemoteSlot:
    def __init__(self, factory: EnvFactory, ctx):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, factory), daemon=True)
        self.proc.start()
        child.close()
        self._started = False

    def _recv(self):
        try:
            status, payload = self.conn.recv()
        except EOFError:
            raise RuntimeError(
                f"env worker process {self.proc.pid} died (exit code {self.proc.exitcode})"
            ) from None
        if status == "error":
            exc, tb = payload
            if isinstance(exc, RQError):
                raise exc
            raise RuntimeError(f"env worker process failed:\n{tb}")
        return payload

    def _ensure_started(self) -> None:
        if not self._started:
            self._recv()  # the worker's "env built" message (or its error)
            self._started = True

    def reset_async(self, seed: int) -> None:
        self._ensure_started()
        self.conn.send(("reset", seed))

    def step_async(self, action) -> None:
        self.conn.send(("step", action))

    def wait(self):
        return self._recv()

    def close(self) -> None:
        try:
            if self.proc.is_alive():
                self.conn.send(("close", None))
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=5)
        self.conn.close()


def mp_context():
    # fork: workers inherit the task and add-on objects (no re-import, no pickling); they only
    # step envs (numpy), never torch. Elsewhere spawn, rebuilding the env from names.
    methods = mp.get_all_start_methods()
    return mp.get_context("fork" if "fork" in methods else "spawn")
