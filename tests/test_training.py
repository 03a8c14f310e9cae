"""``rq train-prior``: RL priors, run directories, hyperparameters, resume, GAIL / BC / demos, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml
from fixtures import cartpole_obs, mountaincar_obs, sac_model, save, soft_dqn_model

import rqcli.training as training
from rqcli.errors import RQError
from rqcli.imitation_priors import collect_demos, load_demos, train_bc, train_gail
from rqcli.serialization import load_model, load_prior
from rqcli.tasks import get_task
from rqcli.training import resume, train_prior

REPO = Path(__file__).resolve().parents[1]
SMALL = "policy_kwargs=dict(net_arch=[32, 32])"
# tiny budgets: a few hundred steps, small nets, a handful of gradient steps
TINY_HP = {
    "soft-dqn": [SMALL, "learning_starts=100", "train_freq=50", "gradient_steps=10"],
    "dqn": [SMALL, "learning_starts=100", "train_freq=50", "gradient_steps=10"],
    "ppo": [SMALL, "n_epochs=2"],
    "a2c": [SMALL],
    "sac": [
        "policy_kwargs=dict(log_std_init=-3.67, net_arch=[32, 32])",
        "batch_size=64",
        "gradient_steps=8",
    ],
    "td3": [SMALL, "learning_starts=50", "batch_size=64", "train_freq=8", "gradient_steps=8"],
}
CLASSES = {
    "soft-dqn": "SoftDQN",
    "dqn": "DQN",
    "ppo": "PPO",
    "a2c": "A2C",
    "sac": "SAC",
    "td3": "TD3",
}


def _capture_saved_model(monkeypatch):
    """Keep the in-memory model that train_prior saves as model.zip (to compare with what loads)."""
    saved = {}
    original = training.save_model_atomic

    def spy(model, path):
        if Path(path).name == "model.zip":
            saved["model"] = model
        original(model, path)

    monkeypatch.setattr(training, "save_model_atomic", spy)
    return saved


@pytest.mark.parametrize(
    "algo,task",
    [
        ("soft-dqn", "cartpole"),
        ("dqn", "cartpole"),
        ("ppo", "cartpole"),
        ("a2c", "cartpole"),
        ("sac", "mountaincar"),
        ("td3", "mountaincar"),
    ],
)
def test_each_rl_algorithm_trains_and_saves_a_loadable_zip(tmp_path, monkeypatch, algo, task):
    saved = _capture_saved_model(monkeypatch)
    out = tmp_path / "run"
    result = train_prior(
        task,
        algo,
        timesteps=300,
        eval_episodes=0,
        progress=False,
        out=out,
        hp=TINY_HP[algo],
        command=["rq", "train-prior", "--algo", algo],
    )
    assert result.model_path == out / "model.zip" and result.model_path.exists()
    assert 300 <= result.metrics["timesteps"] <= 600  # rounded up to whole rollouts / train_freq
    loaded = load_model(result.model_path, get_task(task))
    assert type(loaded).__name__ == CLASSES[algo] and loaded.rq_loaded_algo == algo
    assert loaded.num_timesteps == result.metrics["timesteps"]
    obs = cartpole_obs(50) if task == "cartpole" else mountaincar_obs(50)
    trained, _ = saved["model"].predict(obs, deterministic=True)
    again, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(again, trained, atol=1e-6)
    if algo == "soft-dqn":
        assert loaded.alpha == pytest.approx(1.0)  # cartpole's alpha (Table 4) is stored in the zip
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["algo"] == algo and cfg["task"] == task and cfg["kind"] == "prior"
    assert cfg["hyperparams"]["policy_kwargs"] in (
        "dict(net_arch=[32, 32])",
        "dict(log_std_init=-3.67, net_arch=[32, 32])",
    )


def test_run_directory_contents(tmp_path):
    out = tmp_path / "run"
    command = ["rq", "train-prior", "--task", "cartpole", "--timesteps", "300"]
    result = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=300,
        eval_episodes=0,
        progress=False,
        out=out,
        hp=TINY_HP["soft-dqn"],
        command=command,
    )
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    hp = cfg["hyperparams"]
    # resolved values of soft-dqn.yml[cartpole] (Table 2 / 4) next to the overrides
    assert hp["learning_rate"] == pytest.approx(0.0023)
    assert hp["alpha"] == 1.0 and hp["gamma"] == 0.99 and hp["batch_size"] == 64
    assert hp["learning_starts"] == 100 and hp["n_timesteps"] == 300
    assert cfg["timesteps"] == 300 and cfg["seed"] == 0 and cfg["channel"] == "basic"
    assert (out / "command.txt").read_text().strip() == " ".join(command)
    versions = (out / "versions.txt").read_text()
    assert (
        versions.startswith("python ")
        and "stable_baselines3 2." in versions
        and "torch " in versions
    )
    import csv

    with open(out / "learning_curve.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and {
        "timesteps",
        "basic_return",
        "addon_return",
        "length",
        "success",
        "abs_x",
    } <= set(rows[0])
    assert [int(r["timesteps"]) for r in rows] == sorted(int(r["timesteps"]) for r in rows)
    assert sum(int(r["length"]) for r in rows) <= 300
    metrics = json.loads((out / "metrics.json").read_text())
    assert (
        metrics["timesteps"] == 300
        and metrics["train_episodes"] == len(rows)
        and metrics["eval"] is None
    )
    assert metrics == result.metrics
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = list((out / "tb").rglob("events.out.tfevents.*"))
    assert events
    acc = EventAccumulator(str(events[0].parent))
    acc.Reload()
    assert "rq/basic_return" in acc.Tags()["scalars"]
    values = [e.value for e in acc.Scalars("rq/basic_return")]
    assert values and all(np.isfinite(values))
    # the logged value is a running mean of the episode returns in learning_curve.csv
    returns = [float(r["basic_return"]) for r in rows]
    assert min(returns) - 1e-6 <= values[-1] <= max(returns) + 1e-6


def test_hp_overrides_and_config_file(tmp_path):
    flat = tmp_path / "flat.yaml"
    flat.write_text("learning_rate: 0.01\nbatch_size: 32\ngamma: 0.95\n")
    result = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=50,
        eval_episodes=0,
        progress=False,
        out=tmp_path / "a",
        config_file=flat,
        hp=["batch_size=16", SMALL, "learning_starts=1000"],
    )
    hp = yaml.safe_load((result.run_dir / "config.yaml").read_text())["hyperparams"]
    assert hp["learning_rate"] == 0.01 and hp["gamma"] == 0.95
    assert hp["batch_size"] == 16  # --hp wins over --config
    model = load_model(result.model_path)
    assert model.batch_size == 16 and model.gamma == pytest.approx(0.95)
    assert model.learning_rate == pytest.approx(0.01)
    assert model.policy.net_arch == [32, 32]
    # a config keyed by task: only the task's entry applies
    keyed = tmp_path / "keyed.yaml"
    keyed.write_text(
        "cartpole:\n  gamma: 0.9\n  target_update_interval: 7\nmountaincar:\n  gamma: 0.5\n"
    )
    result = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=50,
        eval_episodes=0,
        progress=False,
        out=tmp_path / "b",
        config_file=keyed,
        hp=[SMALL, "learning_starts=1000"],
    )
    model = load_model(result.model_path)
    assert model.gamma == pytest.approx(0.9) and model.target_update_interval == 7
    # a dict of overrides and a schedule string
    result = train_prior(
        "cartpole",
        "ppo",
        timesteps=64,
        eval_episodes=0,
        progress=False,
        out=tmp_path / "c",
        hp={
            "n_envs": 2,
            "n_steps": 32,
            "learning_rate": "lin_0.002",
            "policy_kwargs": "dict(net_arch=[8])",
        },
    )
    model = load_model(result.model_path)
    assert model.n_envs == 2 and model.n_steps == 32
    assert model.learning_rate(1.0) == pytest.approx(0.002) and model.learning_rate(
        0.5
    ) == pytest.approx(0.001)


def test_bad_hyperparameters_are_errors(tmp_path):
    with pytest.raises(RQError, match="bad hyperparameter"):
        train_prior(
            "cartpole",
            "soft-dqn",
            timesteps=10,
            eval_episodes=0,
            progress=False,
            out=tmp_path / "a",
            hp=["no_such_option=3"],
        )
    with pytest.raises(RQError, match="key=value"):
        train_prior(
            "cartpole",
            "soft-dqn",
            timesteps=10,
            eval_episodes=0,
            progress=False,
            out=tmp_path / "b",
            hp=["learning_rate"],
        )
    with pytest.raises(RQError, match="config file not found"):
        train_prior(
            "cartpole",
            "soft-dqn",
            timesteps=10,
            eval_episodes=0,
            progress=False,
            out=tmp_path / "c",
            config_file=tmp_path / "missing.yaml",
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("learning_rate: [1, 2\n")
    with pytest.raises(RQError, match="malformed YAML"):
        train_prior(
            "cartpole",
            "soft-dqn",
            timesteps=10,
            eval_episodes=0,
            progress=False,
            out=tmp_path / "d",
            config_file=bad,
        )
    with pytest.raises(RQError, match="policy_kwargs"):
        train_prior(
            "cartpole",
            "soft-dqn",
            timesteps=10,
            eval_episodes=0,
            progress=False,
            out=tmp_path / "e",
            hp=["policy_kwargs=dict(net_arch=__import__('os'))"],
        )


def _rows(text):
    import csv
    import io

    return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(io.StringIO(text))]


def _buffer(path):
    """The saved replay buffer (plain arrays: rq never pickles it)."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    pos, full, size, _ = (int(x) for x in arrays.pop("_meta"))
    return types.SimpleNamespace(**arrays, pos=pos, size=lambda: size if full else pos)


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory):
    """A 300-step soft-DQN run checkpointed every 100 steps, then resumed for 200 more."""
    out = tmp_path_factory.mktemp("resume") / "run"
    hp = [SMALL, "learning_starts=50", "train_freq=25", "gradient_steps=2"]
    first = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=300,
        eval_episodes=0,
        progress=False,
        out=out,
        hp=hp,
        checkpoint_every=100,
    )
    ckpt = out / "checkpoints"
    before = {
        "metrics": first.metrics,
        "state": json.loads((ckpt / "state.json").read_text()),
        "buffer": _buffer(ckpt / "replay_buffer.npz"),
        "curve": (out / "learning_curve.csv").read_text(),
    }
    second = resume(out, progress=False, extra_timesteps=200)
    after = {
        "metrics": second.metrics,
        "state": json.loads((ckpt / "state.json").read_text()),
        "buffer": _buffer(ckpt / "replay_buffer.npz"),
        "curve": (out / "learning_curve.csv").read_text(),
        "model": load_model(second.model_path),
    }
    return before, after


def test_resume_continues_step_count_and_replay_buffer(resumed_run):
    before, after = resumed_run
    assert before["metrics"]["timesteps"] == 300 and before["state"]["num_timesteps"] == 300
    assert after["metrics"]["timesteps"] == 500 and after["model"].num_timesteps == 500
    assert after["state"]["num_timesteps"] == 500
    # the replay buffer carried over: the old transitions are still there, the new ones follow
    n_old = before["buffer"].size()
    assert n_old >= 299
    assert after["buffer"].size() >= n_old + 199
    np.testing.assert_array_equal(
        after["buffer"].observations[:n_old], before["buffer"].observations[:n_old]
    )
    np.testing.assert_array_equal(after["buffer"].actions[:n_old], before["buffer"].actions[:n_old])
    # the learning curve continues too (same rows, as numbers, then new episodes)
    old_rows, new_rows = _rows(before["curve"]), _rows(after["curve"])
    assert new_rows[: len(old_rows)] == old_rows and len(new_rows) > len(old_rows)
    assert new_rows[len(old_rows)]["timesteps"] > 300


def test_checkpoint_replay_buffer_matches_its_step_count(resumed_run):
    before, after = resumed_run
    assert before["buffer"].size() == before["state"]["num_timesteps"]
    assert after["buffer"].size() == after["state"]["num_timesteps"]


def test_resume_needs_a_checkpoint(tmp_path):
    out = tmp_path / "run"
    train_prior(
        "cartpole",
        "ppo",
        timesteps=64,
        eval_episodes=0,
        progress=False,
        out=out,
        hp={"n_envs": 2, "n_steps": 32, "policy_kwargs": "dict(net_arch=[8])"},
    )
    with pytest.raises(RQError, match="no checkpoint"):
        resume(out, progress=False)
    with pytest.raises(RQError, match="not a run directory"):
        resume(tmp_path / "nowhere", progress=False)


@pytest.mark.parametrize(
    "args,message",
    [
        (dict(task="cartpole", algo="nope"), "unknown algorithm 'nope'"),
        (dict(task="cartpole", algo="residual-dqn"), "not a prior algorithm"),
        (dict(task="mountaincar", algo="dqn"), "needs discrete actions"),
        (dict(task="mountaincar", algo="soft-dqn"), "needs discrete actions"),
        (dict(task="cartpole", algo="sac"), "needs continuous actions"),
        (dict(task="cartpole", algo="soft-dqn", timesteps=0), "positive number"),
        (dict(task="cartpole", algo="soft-dqn", timesteps=-5), "positive number"),
        (dict(task="cartpole", algo="soft-dqn", checkpoint_every=0), "at least 1 step"),
        (dict(task="no-such-task", algo="soft-dqn"), "unknown task"),
    ],
)
def test_bad_input_is_an_rqerror(tmp_path, args, message):
    with pytest.raises(RQError, match=message):
        train_prior(**args, eval_episodes=0, progress=False, out=tmp_path / "run")
    assert not (tmp_path / "run" / "model.zip").exists()


def test_existing_model_zip_in_out_is_an_error(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "model.zip").write_bytes(b"keep me")
    with pytest.raises(RQError, match="already holds a run"):
        train_prior("cartpole", "soft-dqn", timesteps=10, eval_episodes=0, progress=False, out=out)
    assert (out / "model.zip").read_bytes() == b"keep me"


# ---- imitation: demos, GAIL, BC ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def experts(tmp_path_factory):
    folder = tmp_path_factory.mktemp("experts")
    return {
        "cartpole": save(soft_dqn_model(alpha=1.0, sharpen=4.0), folder / "cart_expert.zip"),
        "mountaincar": save(sac_model(), folder / "mc_expert.zip"),
    }


def _check_prior(path, task_name):
    task = get_task(task_name)
    prior = load_prior(path, task)
    if task_name == "cartpole":
        lp = prior.log_prob_all(cartpole_obs(32))
        assert lp.shape == (32, 2)
        np.testing.assert_allclose(lp.exp().sum(dim=1).numpy(), 1.0, atol=1e-5)
    else:
        acts = np.linspace(-1, 1, 32, dtype=np.float32).reshape(32, 1)
        lp = prior.log_prob(mountaincar_obs(32), acts)
    assert np.isfinite(lp.numpy()).all()
    return prior


def test_gail_prior_on_cartpole(tmp_path, experts):
    result = train_gail(
        "cartpole",
        expert=experts["cartpole"],
        timesteps=2048,
        hp={"demo_episodes": 2},
        out=tmp_path / "gail",
        progress=False,
        eval_episodes=0,
    )
    assert (
        result.metrics["method"] == "gail" and result.metrics["algo"] == "soft-dqn"
    )  # the expert's family
    assert result.metrics["timesteps"] == 2048 and result.metrics["demo_stats"]["episodes"] == 2
    prior = _check_prior(result.model_path, "cartpole")
    assert prior.algo == "soft-dqn"
    cfg = yaml.safe_load((result.run_dir / "config.yaml").read_text())
    assert (
        cfg["method"] == "gail"
        and cfg["gail"]["demo_episodes"] == 2
        and cfg["expert"] == str(experts["cartpole"])
    )


def test_gail_prior_on_mountaincar(tmp_path, experts):
    result = train_gail(
        "mountaincar",
        expert=experts["mountaincar"],
        timesteps=1500,
        hp={"demo_episodes": 2, "gen_train_timesteps": 1024},
        out=tmp_path / "gail",
        progress=False,
        eval_episodes=0,
    )
    # imitation trains whole rounds: 1500 asked is 2 rounds of 1024, and the record says so
    assert result.metrics["algo"] == "sac" and result.metrics["timesteps"] == 2048
    config = yaml.safe_load((result.run_dir / "config.yaml").read_text())
    assert config["timesteps"] == 2048 and config["timesteps_requested"] == 1500
    assert result.metrics["demo_stats"]["transitions"] == 2 * 999
    prior = _check_prior(result.model_path, "mountaincar")
    assert prior.algo == "sac"
    assert not load_model(result.model_path).use_sde  # imitation needs a plain squashed Gaussian


@pytest.mark.parametrize("task_name", ["cartpole", "mountaincar"])
def test_bc_prior(tmp_path, experts, task_name):
    result = train_bc(
        task_name,
        expert=experts[task_name],
        hp={"demo_episodes": 2, "n_epochs": 2},
        out=tmp_path / "bc",
        progress=False,
        eval_episodes=0,
    )
    assert result.metrics["method"] == "bc" and result.metrics["demo_stats"]["episodes"] == 2
    prior = _check_prior(result.model_path, task_name)
    assert prior.algo == "ppo"


def test_bc_imitates_a_deterministic_expert(tmp_path, experts):
    """A few epochs of BC on the expert's own states: the prior's mode agrees with the expert's action."""
    demos = collect_demos(experts["cartpole"], "cartpole", episodes=3, seed=0)
    result = train_bc(
        "cartpole",
        expert=experts["cartpole"],
        hp={"demo_episodes": 3, "n_epochs": 60},
        out=tmp_path / "bc",
        progress=False,
        eval_episodes=0,
    )
    prior = load_prior(result.model_path, get_task("cartpole"))
    obs = np.concatenate([d.obs[:-1] for d in demos]).astype(np.float32)
    acts = np.concatenate([d.acts for d in demos])
    agree = np.mean(prior.log_prob_all(obs).argmax(dim=1).numpy() == acts)
    assert agree > 0.8, agree


def test_rq_demos_output_is_readable_and_feeds_bc(tmp_path, experts):
    out = tmp_path / "demos"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rqcli.cli",
            "demos",
            str(experts["cartpole"]),
            "--task",
            "cartpole",
            "--episodes",
            "3",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    stats = json.loads(proc.stdout)
    assert stats["episodes"] == 3 and stats["out"] == str(out)
    trajs = load_demos(out)
    assert len(trajs) == 3 and sum(len(t.acts) for t in trajs) == stats["transitions"]
    assert all(t.obs.shape[1:] == (4,) and len(t.obs) == len(t.acts) + 1 for t in trajs)
    # the same rollouts the library makes (deterministic expert, same seed)
    direct = collect_demos(experts["cartpole"], "cartpole", episodes=3, seed=0)
    np.testing.assert_array_equal(
        np.concatenate([t.acts for t in trajs]), np.concatenate([t.acts for t in direct])
    )
    # ... and `rq train-prior --method bc --demos` trains on them
    proc = subprocess.run(
        [sys.executable, "-m", "rqcli.cli", "train-prior", "--task", "cartpole", "--method", "bc"]
        + ["--demos", str(out), "--hp", "n_epochs=1", "--out", str(tmp_path / "bc")]
        + ["--eval-episodes", "0", "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    run_dir = Path(json.loads(proc.stdout)["run_dir"])
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert cfg["method"] == "bc" and cfg["demos"] == str(out)
    assert cfg["demo_stats"]["episodes"] == 3
    _check_prior(run_dir / "model.zip", "cartpole")
    # demonstrations of another task are refused
    with pytest.raises(RQError, match="shape"):
        train_bc("mountaincar", demos=out, out=tmp_path / "bc2", progress=False, eval_episodes=0)


def test_imitation_bad_input(tmp_path, experts):
    with pytest.raises(RQError, match="observation space"):
        train_bc(
            "mountaincar",
            expert=experts["cartpole"],
            hp={"demo_episodes": 1},
            out=tmp_path / "a",
            progress=False,
            eval_episodes=0,
        )
    with pytest.raises(RQError, match="observation space"):
        train_gail(
            "mountaincar",
            expert=experts["cartpole"],
            timesteps=1024,
            hp={"demo_episodes": 1},
            out=tmp_path / "b",
            progress=False,
            eval_episodes=0,
        )
    with pytest.raises(
        RQError, match=r"--episodes \(demonstration episodes\) must be an integer in \[1, "
    ):
        collect_demos(experts["cartpole"], "cartpole", episodes=0)
    with pytest.raises(RQError, match="demonstrations not found"):
        train_bc(
            "cartpole",
            demos=tmp_path / "missing",
            out=tmp_path / "c",
            progress=False,
            eval_episodes=0,
        )
    with pytest.raises(RQError, match="--expert"):
        train_bc("cartpole", out=tmp_path / "d", progress=False, eval_episodes=0)
    with pytest.raises(RQError, match="--gen-algo"):
        train_gail(
            "cartpole",
            demos=tmp_path / "missing",
            timesteps=1024,
            out=tmp_path / "e",
            progress=False,
        )
    with pytest.raises(RQError, match="positive number"):
        train_gail(
            "cartpole", expert=experts["cartpole"], timesteps=0, out=tmp_path / "f", progress=False
        )


# ---- the CLI: exit code 2 and one line, no traceback ------------------------------------------------
@pytest.mark.parametrize(
    "argv,message",
    [
        (["train-prior", "--algo", "nope"], "unknown algorithm 'nope'"),
        (["train-prior", "--task", "mountaincar", "--algo", "dqn"], "needs discrete actions"),
        (["train-prior", "--timesteps", "0"], "--timesteps must be a positive number"),
        (["demos", "missing_expert.zip", "--task", "cartpole"], "model file not found"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(tmp_path, argv, message):
    proc = subprocess.run(
        [sys.executable, "-m", "rqcli.cli", *argv, "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and message in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout


def test_gail_reward_sign_follows_how_episodes_end(tmp_path, experts):
    """Goal-terminated tasks get r = log D <= 0 (no survival bonus), failure-terminated -log(1-D)."""
    import torch
    from imitation.rewards.reward_nets import BasicRewardNet
    from stable_baselines3 import SAC

    from rqcli.channels import make_vec_env
    from rqcli.imitation_priors import _gail_class, gail_reward_sign

    assert gail_reward_sign(get_task("mountaincar"), {}) == "negative"
    assert gail_reward_sign(get_task("parking"), {}) == "negative"
    assert gail_reward_sign(get_task("cartpole"), {}) == "positive"
    assert gail_reward_sign(get_task("mountaincar"), {"gail_reward": "positive"}) == "positive"
    with pytest.raises(RQError, match="gail_reward must be"):
        gail_reward_sign(get_task("cartpole"), {"gail_reward": "up"})

    trajs = collect_demos(experts["mountaincar"], "mountaincar", episodes=1)
    venv = make_vec_env(get_task("mountaincar"), channel="basic", n_envs=1, seed=0)
    net = BasicRewardNet(venv.observation_space, venv.action_space)
    gail = _gail_class("negative")(
        demonstrations=trajs,
        demo_batch_size=64,
        venv=venv,
        gen_algo=SAC("MlpPolicy", venv, seed=0, device="cpu"),
        reward_net=net,
        allow_variable_horizon=True,
        init_tensorboard=False,
    )
    obs = np.asarray(trajs[0].obs[:-1], dtype=np.float32)[:50]
    acts = np.asarray(trajs[0].acts, dtype=np.float32)[:50]
    nxt = np.asarray(trajs[0].obs[1:], dtype=np.float32)[:50]
    dones = np.zeros(len(obs), dtype=bool)
    # the generator is trained on this reward (imitation wraps venv with reward_train)
    r = gail.reward_train.predict(obs, acts, nxt, dones)
    with torch.no_grad():
        logits = net(*net.preprocess(obs, acts, nxt, dones)).numpy()
    np.testing.assert_allclose(r, np.log(1 / (1 + np.exp(-logits))), rtol=1e-5, atol=1e-6)
    assert (r <= 0).all()
    positive = _gail_class("positive")(
        demonstrations=trajs,
        demo_batch_size=64,
        venv=venv,
        gen_algo=SAC("MlpPolicy", venv, seed=0, device="cpu"),
        reward_net=net,
        allow_variable_horizon=True,
        init_tensorboard=False,
    )
    r_pos = positive.reward_train.predict(obs, acts, nxt, dones)
    np.testing.assert_allclose(r_pos, -np.log(1 / (1 + np.exp(logits))), rtol=1e-5, atol=1e-6)
    assert (r_pos >= 0).all()


def test_init_from_starts_a_new_run_from_a_saved_models_weights(tmp_path):
    """--init-from copies the source's networks and SAC's learned alpha into a fresh run: with
    learning_starts beyond the run's steps (no gradient step) the run's model equals the source."""
    import torch as th

    hp = [*TINY_HP["sac"], "buffer_size=2000", "ent_coef=auto"]

    def run(name, steps, starts, **kw):
        result = train_prior(
            "mountaincar",
            "sac",
            timesteps=steps,
            out=tmp_path / name,
            eval_episodes=0,
            hp=[*hp, f"learning_starts={starts}"],
            progress=False,
            **kw,
        )
        return load_model(result.model_path).policy.state_dict(), result

    source_weights, src = run("src", 300, 50)
    source = load_model(src.model_path)
    assert source.log_ent_coef.item() != 0.0  # alpha was learned away from SB3's start at 1
    warm_weights, warm = run("warm", 100, 1000, seed=3, init_from=src.model_path)
    for name, tensor in source_weights.items():
        assert th.equal(warm_weights[name], tensor), name
    assert load_model(warm.model_path).log_ent_coef.item() == pytest.approx(
        source.log_ent_coef.item()
    )
    record = yaml.safe_load((tmp_path / "warm" / "config.yaml").read_text())["init_from"]
    assert record["source_timesteps"] == source.num_timesteps >= 300 and len(record["sha256"]) == 64
    assert record["ent_coef"] == pytest.approx(float(np.exp(source.log_ent_coef.item())))
    # SAC refills its buffer with the source's actor, then only the critics learn for
    # learning_starts more steps: at 90 steps of (50 + 50) the actor is the source's, the
    # critics have moved
    assert record["refill"] == "the source's actor, 1000 steps"
    held, _ = run("held", 90, 50, seed=3, init_from=src.model_path)
    assert (
        yaml.safe_load((tmp_path / "held" / "config.yaml").read_text())["init_from"][
            "actor_holds_until"
        ]
        == 100
    )
    moved = {n.split(".")[0] for n, t in source_weights.items() if not th.equal(held[n], t)}
    assert moved == {"critic", "critic_target"}, moved
    # a resumed --init-from run keeps the hold: interrupted at 60 of 100 held steps (a
    # checkpoint every 20), extended to 90, its actor is still the source's
    run("cut", 60, 50, seed=3, init_from=src.model_path, checkpoint_every=20)
    (tmp_path / "cut" / "model.zip").unlink()  # as if stopped at the 60-step checkpoint
    resumed = resume(tmp_path / "cut", progress=False, eval_episodes=0, extra_timesteps=30)
    after = load_model(resumed.model_path).policy.state_dict()
    assert all(th.equal(after[n], t) for n, t in source_weights.items() if n.startswith("actor"))
    # the same seed without --init-from starts elsewhere
    cold_weights, _ = run("cold", 100, 1000, seed=3)
    first = next(iter(source_weights))
    assert not th.equal(cold_weights[first], source_weights[first])


def test_init_from_actor_learning_rate_starts_scaled_and_ramps_to_the_runs(tmp_path):
    """--hp actor_lr_scale=s --hp actor_lr_ramp_steps=N: from the end of the hold the actor's
    learning rate is lr (s + (1 - s) min(1, (t - hold) / N)); the critics keep lr."""
    from rqcli.algos import HookedSAC
    from rqcli.serialization import read_zip_data

    model = HookedSAC("MlpPolicy", "Pendulum-v1", learning_starts=10, seed=0, learning_rate=1e-3)
    model.critic_warmup_steps, model.actor_lr_scale, model.actor_lr_ramp_steps = 10, 0.1, 20
    model.learn(20)  # the last update at t = 20: 0.1 + 0.9 * (10 / 20) = 0.55
    assert model.actor.optimizer.param_groups[0]["lr"] == pytest.approx(0.55e-3)
    assert model.critic.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    for t, factor in ((5, 0.1), (10, 0.1), (25, 0.775), (30, 1.0), (10_000, 1.0)):
        model.num_timesteps = t
        assert model.actor_lr_factor() == pytest.approx(factor), t
    model.actor_lr_ramp_steps = 0
    assert model.actor_lr_factor() == pytest.approx(0.1)  # no ramp: scaled throughout
    # through train-prior: set on the --init-from run's model and saved with it
    hp = [*TINY_HP["sac"], "learning_starts=20", "actor_lr_scale=0.25", "actor_lr_ramp_steps=7"]
    src = train_prior("mountaincar", "sac", 30, hp=TINY_HP["sac"], out=tmp_path / "src",
                      eval_episodes=0, progress=False)  # fmt: skip
    warm = train_prior("mountaincar", "sac", 30, hp=hp, out=tmp_path / "warm", eval_episodes=0,
                       progress=False, init_from=src.model_path)  # fmt: skip
    data = read_zip_data(warm.model_path)
    assert (data["actor_lr_scale"], data["actor_lr_ramp_steps"]) == (0.25, 7)
    # a run with no held actor refuses it, before anything is written
    with pytest.raises(RQError, match="actor_lr_scale applies to SAC runs started with"):
        train_prior("mountaincar", "sac", 10, hp=[*TINY_HP["sac"], "actor_lr_scale=0.5"],
                    out=tmp_path / "cold", progress=False)  # fmt: skip
    assert not (tmp_path / "cold").exists()


def test_init_from_refuses_another_algorithm_or_network(tmp_path):
    save(sac_model(), tmp_path / "sac.zip")
    cases = {
        "a": ("td3", [], "is a sac model; this run trains td3: pass --algo sac"),
        "b": ("sac", TINY_HP["sac"], "its network differs from this run's"),
    }
    for out, (algo, hp, message) in cases.items():
        with pytest.raises(RQError, match=message):
            train_prior("mountaincar", algo, 10, hp=hp, out=tmp_path / out, progress=False,
                        init_from=tmp_path / "sac.zip")  # fmt: skip
        assert not (tmp_path / out).exists()


def test_periodic_evaluation_episodes_and_frequency_are_hyperparameters(tmp_path):
    """--hp eval_freq=N --hp eval_episodes=K: an evaluation of K episodes every N steps
    (rl_zoo3's --eval-freq / --eval-episodes; 5 episodes when unset)."""
    hp = [*TINY_HP["soft-dqn"], "eval_freq=100", "eval_episodes=3"]
    train_prior("cartpole", "soft-dqn", 300, hp=hp, out=tmp_path / "r", eval_episodes=0,
                progress=False)  # fmt: skip
    with np.load(tmp_path / "r" / "eval" / "evaluations.npz", allow_pickle=False) as d:
        assert d["timesteps"].tolist() == [100, 200, 300] and d["results"].shape == (3, 3)
    with pytest.raises(RQError, match="eval_episodes"):
        train_prior("cartpole", "soft-dqn", 10, hp=["eval_episodes=0"], out=tmp_path / "z",
                    progress=False)  # fmt: skip
