"""Model sources: a zip, an rq run directory, an rl_zoo3 run directory (its real file layout)."""

from __future__ import annotations

import shutil
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import yaml
from fixtures import onpolicy_model, save

from rqcli.errors import RQError
from rqcli.evaluation import evaluate
from rqcli.inputs import infer_task, task_for_env_id
from rqcli.serialization import load_prior
from rqcli.sources import read_zoo_yaml, resolve_source
from rqcli.tasks import get_task

CARTPOLE = get_task("cartpole")


def zoo_run(folder: Path, normalize: bool = True, stats: bool = True) -> Path:
    """The layout rl_zoo3's train.py writes: ``<env>.zip``, ``best_model.zip``, checkpoints and
    ``<env>/{args.yml, config.yml, vecnormalize.pkl}`` (YAML dumped from OrderedDicts)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    env_id = "CartPole-v1"
    run = folder / f"{env_id}_1"
    (run / env_id).mkdir(parents=True)
    venv = VecNormalize(DummyVecEnv([CARTPOLE.make]), norm_reward=False, clip_obs=5.0)
    venv.obs_rms.mean = np.array([0.5, -1.0, 0.1, 2.0])
    venv.obs_rms.var = np.array([4.0, 0.25, 0.01, 9.0])
    model = onpolicy_model("ppo", sharpen=3.0, env=venv)
    save(model, run / f"{env_id}.zip")
    save(onpolicy_model("ppo", seed=1, sharpen=3.0), run / "best_model.zip")
    save(model, run / "rl_model_2000_steps.zip")
    if stats:
        venv.save(str(run / env_id / "vecnormalize.pkl"))
    args = OrderedDict(sorted({"algo": "ppo", "env": env_id, "seed": 1, "n_timesteps": -1}.items()))
    (run / env_id / "args.yml").write_text(yaml.dump(args))
    config = OrderedDict([("n_envs", 1), ("normalize", normalize), ("policy", "MlpPolicy")])
    (run / env_id / "config.yml").write_text(yaml.dump(config))
    return run


def test_zoo_yaml_is_read_without_python_objects(tmp_path):
    run = zoo_run(tmp_path)
    text = (run / "CartPole-v1" / "args.yml").read_text()
    assert "!!python/object/apply:collections.OrderedDict" in text  # rl_zoo3's real format
    assert read_zoo_yaml(run / "CartPole-v1" / "args.yml")["env"] == "CartPole-v1"
    evil = tmp_path / "evil.yml"
    evil.write_text("!!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(RQError, match="cannot read"):
        read_zoo_yaml(evil)


def test_a_zoo_run_gives_the_same_numbers_as_its_zip_with_stats_beside_it(tmp_path):
    run = zoo_run(tmp_path)
    source = resolve_source(run, pick="final")
    assert source.layout == "rl_zoo3" and source.env_id == "CartPole-v1" and source.normalize
    assert source.zip == run / "CartPole-v1.zip"
    assert source.stats == run / "CartPole-v1" / "vecnormalize.pkl"
    assert infer_task(run, None, None).name == "cartpole"
    plain = tmp_path / "plain"
    plain.mkdir()
    shutil.copy(source.zip, plain / "model.zip")
    shutil.copy(source.stats, plain / "vecnormalize.pkl")
    a = evaluate(source.zip, CARTPOLE, episodes=8)["episodes"]
    b = evaluate(plain / "model.zip", CARTPOLE, episodes=8)["episodes"]
    assert [r["length"] for r in a] == [r["length"] for r in b]
    # and the statistics matter: without them the same weights act differently
    raw = tmp_path / "raw"
    raw.mkdir()
    shutil.copy(source.zip, raw / "model.zip")
    obs = np.random.default_rng(0).normal(size=(64, 4)).astype(np.float32)
    normed = load_prior(plain / "model.zip", CARTPOLE).log_prob_all(obs)
    unnormed = load_prior(raw / "model.zip", CARTPOLE).log_prob_all(obs)
    assert float((normed - unnormed).abs().max()) > 1e-3  # (an untrained, nearly flat net)


def test_a_zoo_run_picks_best_final_and_checkpoints(tmp_path):
    run = zoo_run(tmp_path)
    assert resolve_source(run).zip == run / "best_model.zip"  # the default: best, else final
    assert resolve_source(run, pick="best").zip == run / "best_model.zip"
    assert resolve_source(run, checkpoint=2000).zip == run / "rl_model_2000_steps.zip"
    with pytest.raises(RQError, match=r"no checkpoint at 5 steps; it has \[2000\]"):
        resolve_source(run, checkpoint=5)
    (run / "best_model.zip").unlink()
    assert resolve_source(run).zip == run / "CartPole-v1.zip"
    with pytest.raises(RQError, match="has no best_model.zip"):
        resolve_source(run, pick="best")


def test_a_zoo_run_refuses_a_mismatched_task_and_missing_statistics(tmp_path):
    run = zoo_run(tmp_path / "a")
    with pytest.raises(RQError, match="trained on CartPole-v1 .* but --task is mountaincar"):
        infer_task(run, None, "mountaincar")
    missing = zoo_run(tmp_path / "b", stats=False)
    with pytest.raises(RQError, match="trained with observation normalization .* missing"):
        resolve_source(missing)
    with pytest.raises(RQError, match="trained with observation normalization"):
        evaluate(missing / "CartPole-v1.zip", CARTPOLE, episodes=1)
    unnormalized = zoo_run(tmp_path / "c", normalize=False, stats=False)
    assert resolve_source(unnormalized).stats is None


def test_old_env_ids_map_to_the_tasks():
    assert task_for_env_id("CartPole-v1").name == "cartpole"
    assert task_for_env_id("Hopper-v3").name == "hopper"  # gym's id in rl_zoo3's zoo
    assert task_for_env_id("MountainCarContinuous-v0").name == "mountaincar"
    assert task_for_env_id("Pendulum-v1").env_id == "Pendulum-v1"  # a generic task


def test_an_rq_run_directory_gives_its_best_model(tmp_path):
    from rqcli.training import train_prior

    result = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=300,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp={"learning_starts": 50, "eval_freq": 100, "policy_kwargs": "dict(net_arch=[8])"},
    )
    run = result.run_dir
    assert (run / "best_model.zip").is_file()
    source = resolve_source(run)
    assert source.layout == "rq" and source.zip == run / "best_model.zip"
    assert source.task == "cartpole" and source.stats is None and source.normalize is None
    assert resolve_source(run, pick="final").zip == run / "model.zip"
    assert resolve_source(run / "model.zip").zip == run / "model.zip"  # a zip is taken as given
    assert load_prior(run).source == str(run / "best_model.zip")
    with pytest.raises(RQError, match="neither an rq nor an rl_zoo3 run directory"):
        resolve_source(tmp_path)
