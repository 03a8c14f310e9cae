"""Loading zips: weights-only fallback when the optimizer state can't be read."""

import zipfile

import numpy as np
import pytest

from rqcli.errors import RQError
from rqcli.serialization import load_model
from rqcli.tasks import get_task
from rqcli.training import train_prior


@pytest.mark.parametrize(
    ("task", "algo"), [("cartpole", "ppo"), ("cartpole", "soft-dqn"), ("mountaincar", "sac")]
)
def test_weights_only_fallback(tmp_path, task, algo):
    run = train_prior(
        task,
        algo,
        timesteps=128,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp={"learning_starts": 32} if algo != "ppo" else {"n_steps": 64, "n_envs": 2},
    )
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(run.model_path) as zi, zipfile.ZipFile(broken, "w") as zo:
        for name in zi.namelist():
            zo.writestr(name, b"not a torch file" if "optimizer" in name else zi.read(name))
    t = get_task(task)
    good, recovered = load_model(run.model_path, t), load_model(broken, t)
    assert "UnpicklingError" in recovered.rq_weights_only
    obs = np.random.default_rng(0).normal(size=(6, *t.spaces()[0].shape)).astype(np.float32)
    np.testing.assert_allclose(
        recovered.predict(obs, deterministic=True)[0], good.predict(obs, deterministic=True)[0]
    )
    if algo == "soft-dqn":
        assert recovered.alpha == good.alpha


def test_unloadable_policy_is_an_rq_error(tmp_path):
    run = train_prior(
        "cartpole",
        "ppo",
        timesteps=64,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp={"n_steps": 32, "n_envs": 2},
    )
    broken = tmp_path / "broken.zip"
    with zipfile.ZipFile(run.model_path) as zi, zipfile.ZipFile(broken, "w") as zo:
        for name in zi.namelist():
            zo.writestr(name, b"garbage" if name.endswith(".pth") else zi.read(name))
    with pytest.raises(RQError, match="cannot load"):
        load_model(broken, get_task("cartpole"))
