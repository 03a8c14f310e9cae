"""rl_zoo3's published agents (rl-trained-agents, zips saved by SB3 1.0-2.4) through rq's safe path.

``tests/data/rl-trained-agents`` holds six of them as published (see its LICENSE). Each is
loaded the way ``rq eval`` loads it (:func:`rqcli.evaluation.as_policy`: the run directory, its
VecNormalize statistics, the zip read without unpickling anything) and by SB3 itself with
``custom_objects`` for the entries today's stack cannot unpickle; on >= 1000 states of real
episodes both must act the same and normalize observations the same.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from rqcli import sources
from rqcli.algos import ALGOS
from rqcli.errors import RQError
from rqcli.evaluation import as_policy
from rqcli.inputs import recorded_task
from rqcli.serialization import load_model
from rqcli.sources import EnvVersionWarning, resolve_source
from rqcli.tasks import get_task

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "tests" / "data" / "rl-trained-agents"
MIN_STATES = 1000

# (algo, env id, rq task, VecNormalize'd, SB3 version that saved the zip)
AGENTS = [
    ("dqn", "CartPole-v1", "cartpole", False, "1.0rc0"),
    ("qrdqn", "CartPole-v1", "cartpole", False, "1.0rc1"),
    ("a2c", "CartPole-v1", "cartpole", False, "2.4"),
    ("ppo", "MountainCarContinuous-v0", "mountaincar", True, "1.0rc0"),
    ("sac", "Hopper-v3", "hopper", False, "1.3.1a0"),
    ("ppo", "Acrobot-v1", "Acrobot-v1", True, "1.0rc0"),
]


def run_dir(algo: str, env_id: str) -> Path:
    return DATA / algo / f"{env_id}_1"


def _refuse(*args, **kwargs):
    raise AssertionError("the safe path unpickled something")


class _RefusingUnpickler(pickle.Unpickler):
    def load(self):
        _refuse()


def _no_unpickling(monkeypatch) -> None:
    """pickle / cloudpickle raise while patched (torch's ``weights_only`` reader is its own)."""
    for module in (pickle, cloudpickle):
        monkeypatch.setattr(module, "loads", _refuse)
        monkeypatch.setattr(module, "load", _refuse)
    monkeypatch.setattr(pickle, "Unpickler", _RefusingUnpickler)


class _GymAsGymnasium(pickle.Unpickler):
    """What SB3 needs to unpickle a gym-era vecnormalize.pkl today (the reference only)."""

    def find_class(self, module, name):
        if module == "gym" or module.startswith("gym."):
            module = "gymnasium" + module[3:]
        return super().find_class(module, name)


def sb3_reference(algo: str, zip_path: Path, env):
    """SB3's own load: pickles included, ``custom_objects`` for what no longer unpickles."""
    custom = {
        "learning_rate": 0.0,
        "lr_schedule": lambda _: 0.0,
        "clip_range": lambda _: 0.0,
        "exploration_schedule": lambda _: 0.0,
        "observation_space": env.observation_space,
        "action_space": env.action_space,
    }
    return ALGOS[algo].load(zip_path, custom_objects=custom, device="cpu")


def _same_settings(ours, ref, hp: dict) -> None:
    """What the zip pickled (SB3 reads it by unpickling, rq by disassembling the pickle), and
    the schedules' constants, which only the run's config.yml records in readable form."""
    for attr in ("train_freq", "target_entropy", "gamma", "n_steps", "batch_size"):
        if hasattr(ref, attr):
            assert getattr(ours, attr) == getattr(ref, attr), attr
    if isinstance(hp.get("learning_rate"), float):
        assert ours.learning_rate == pytest.approx(hp["learning_rate"])
    if hasattr(ref, "clip_range"):
        assert ours.clip_range(1.0) == pytest.approx(hp.get("clip_range", 0.2))


@pytest.mark.parametrize(
    ("algo", "env_id", "task_name", "normalized", "version"),
    AGENTS,
    ids=[f"{a}-{e}" for a, e, *_ in AGENTS],
)
def test_an_rl_zoo3_agent_acts_as_sb3_loads_it(
    monkeypatch, algo, env_id, task_name, normalized, version
):
    run = run_dir(algo, env_id)
    source = resolve_source(run)
    with zipfile.ZipFile(source.zip) as zf:
        assert zf.read("_stable_baselines3_version").decode().startswith(version)
    task = recorded_task(source)
    assert task.name == task_name
    with monkeypatch.context() as patched:
        _no_unpickling(patched)
        policy = as_policy(run, task)  # what `rq eval RUN` does
    assert (policy.obs_norm is not None) == normalized
    assert policy.model.rq_loaded_algo == algo

    env = task.make()
    ref = sb3_reference(algo, source.zip, env)
    _same_settings(policy.model, ref, source.hyperparams)
    vecnorm = None
    if normalized:
        vecnorm = _GymAsGymnasium(source.stats.open("rb")).load()
    states, ours, theirs = [], [], []
    seed = 0
    while len(states) < MIN_STATES:
        obs, _ = env.reset(seed=seed)
        seed += 1
        done = False
        while not done:
            states.append(obs)
            action = policy.act([obs])[0]
            ref_obs = vecnorm.normalize_obs(obs[None]) if vecnorm else obs[None]
            ours.append(action)
            theirs.append(ref.predict(ref_obs, deterministic=True)[0][0])
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    ours, theirs = np.asarray(ours), np.asarray(theirs)
    if np.issubdtype(theirs.dtype, np.integer):
        np.testing.assert_array_equal(ours, theirs)
    else:
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-5)
    if normalized:
        batch = np.asarray(states)
        np.testing.assert_array_equal(policy.obs_norm(batch), vecnorm.normalize_obs(batch))


def test_an_older_gym_env_version_is_stated_once(monkeypatch):
    monkeypatch.setattr(sources, "_NOTED", set())
    with pytest.warns(EnvVersionWarning, match="Hopper-v3; rq's task hopper is Hopper-v5"):
        resolve_source(run_dir("sac", "Hopper-v3"))
    with warnings.catch_warnings(record=True) as again:
        warnings.simplefilter("always")
        resolve_source(run_dir("sac", "Hopper-v3"))
        resolve_source(run_dir("dqn", "CartPole-v1"))  # the same version: nothing to say
    assert not [w for w in again if issubclass(w.category, EnvVersionWarning)]


def _without_obs_shape(tmp_path: Path) -> Path:
    src = run_dir("dqn", "CartPole-v1") / "CartPole-v1.zip"
    dst = tmp_path / "CartPole-v1.zip"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                del data["observation_space"]["shape"]
                content = json.dumps(data).encode()
            zout.writestr(item, content)
    return dst


def test_an_unreadable_observation_shape_is_named(tmp_path):
    bad = _without_obs_shape(tmp_path)
    for task in (get_task("cartpole"), None):  # checked against a task, or rebuilt from JSON
        with pytest.raises(RQError, match=r"observation space: no readable shape in `data`") as e:
            load_model(bad, task)
        assert "gym.spaces.box.Box" in str(e.value) and "box()" not in str(e.value)


def _rq(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "rqcli.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )


def test_customizing_the_dqn_cartpole_run_gives_a_model_rq_evaluates(tmp_path):
    run = tmp_path / "CartPole-v1_1"
    shutil.copytree(run_dir("dqn", "CartPole-v1"), run)
    out = tmp_path / "custom"
    tiny = ["--hp", "learning_starts=100", "--hp", "train_freq=50", "--hp", "batch_size=16"]
    proc = _rq(
        "customize",
        run,
        "--addon",
        REPO / "rewards" / "cartpole_center.yaml",
        "--prior-temperature",
        "0.5",
        "--timesteps",
        200,
        "--eval-episodes",
        1,
        "--out",
        out,
        *tiny,
        "--json",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-800:]
    assert json.loads(proc.stdout)["model"] == str(out / "model.zip")
    proc = _rq("eval", out / "model.zip", "--episodes", 2, "--json", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-800:]
    result = json.loads(proc.stdout)
    assert result["task"] == "cartpole" and result["episodes"] == 2
