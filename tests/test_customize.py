"""``rq customize``: residual Q-learning runs on real priors, Table 4 defaults, prior-scale measurement."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
import yaml
from fixtures import (
    cartpole_obs,
    dqn_model,
    mountaincar_obs,
    onpolicy_model,
    sac_model,
    save,
    scale_layer,
    soft_dqn_model,
    td3_model,
)

from rqcli.addons import load_addon
from rqcli.algos.prior_carrier import read_embedded_prior
from rqcli.customization import customize
from rqcli.errors import RQError
from rqcli.omega import (
    AUTO_RATIO,
    WARN_RATIO,
    WEAK_RATIO,
    _prior_gap,
    measure_prior_scale,
)
from rqcli.serialization import file_hash, load_model, load_prior
from rqcli.tasks import get_task
from rqcli.training import train_prior

REPO = Path(__file__).resolve().parents[1]
CARTPOLE = get_task("cartpole")
MOUNTAINCAR = get_task("mountaincar")
CART_ADDON = REPO / "rewards" / "cartpole_center.yaml"
MC_ADDON = REPO / "rewards" / "mountaincar_no_negative.py"
SAC_HP = {
    "batch_size": 32,
    "gradient_steps": 2,
    "train_freq": 16,
    "policy_kwargs": "dict(net_arch=[16, 16])",
}
DQN_HP = {"learning_starts": 50, "train_freq": 50, "gradient_steps": 2}


@pytest.fixture(scope="module")
def priors(tmp_path_factory):
    folder = tmp_path_factory.mktemp("priors")
    # an rq prior with its run directory (config.yaml: task and hyperparameters come from it)
    run = train_prior(
        "cartpole",
        "soft-dqn",
        timesteps=200,
        eval_episodes=0,
        progress=False,
        out=folder / "soft",
        hp=[
            "policy_kwargs=dict(net_arch=[16, 16])",
            "learning_starts=100",
            "train_freq=50",
            "gradient_steps=2",
        ],
    )
    return {
        "soft": run.model_path,
        # bare zips (no run directory): the task must be given, hyperparameters come from the yml files
        "sac": save(sac_model(), folder / "sac" / "sac.zip"),
        "dqn": save(dqn_model(), folder / "dqn" / "dqn.zip"),
        "td3": save(td3_model(), folder / "td3" / "td3.zip"),
        "soft_bare": save(
            soft_dqn_model(alpha=0.5, sharpen=3.0), folder / "soft_bare" / "soft.zip"
        ),
    }


def _config(run_dir):
    return yaml.safe_load((Path(run_dir) / "config.yaml").read_text())


def test_customize_soft_dqn_cartpole_prior(tmp_path, priors):
    scales = []
    result = customize(
        priors["soft"],
        CART_ADDON,
        timesteps=200,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        select_points=0,
        hp=DQN_HP,
        on_scale=scales.append,
        command=["rq", "customize"],
        checkpoint_every=200,
    )
    model = load_model(result.model_path, CARTPOLE)
    assert type(model).__name__ == "ResidualSoftDQN" and model.rq_loaded_algo == "residual-dqn"
    assert model.num_timesteps == 200
    # the prior travels inside the zip
    assert model.prior is not None and model.prior.algo == "soft-dqn"
    assert model.prior_hash == file_hash(priors["soft"])
    assert read_embedded_prior(result.model_path)[1]["sha256"] == file_hash(priors["soft"])
    original = load_prior(priors["soft"], CARTPOLE)
    obs = cartpole_obs(32)
    th.testing.assert_close(model.prior.log_prob_all(obs), original.log_prob_all(obs))
    # Table 4 (cartpole): omega' = alpha_hat = 1
    assert model.omega_prime == 1.0 and model.alpha_hat == 1.0
    cfg = _config(result.run_dir)
    assert (
        cfg["kind"] == "customized"
        and cfg["method"] == "residual"
        and cfg["algo"] == "residual-dqn"
    )
    assert cfg["task"] == "cartpole"  # inferred from the prior's run directory
    assert cfg["prior_sha256"] == file_hash(priors["soft"]) and cfg["prior_algo"] == "soft-dqn"
    assert cfg["prior_temperature"] == 1.0
    assert cfg["hyperparams"]["omega_prime"] == 1.0 and cfg["hyperparams"]["alpha_hat"] == 1.0
    assert cfg["hyperparams_from"] == "prior run"
    assert cfg["hyperparams"]["policy_kwargs"] == "dict(net_arch=[16, 16])"  # the prior's own
    assert cfg["hyperparams"]["learning_starts"] == 50  # --hp on top
    assert cfg["channel"] == "addon" and cfg["addon"].endswith("cartpole_center.yaml")
    assert len(scales) == 1 and cfg["prior_scale"]["prior_gap"] == pytest.approx(
        scales[0].prior_gap
    )
    metrics = json.loads((result.run_dir / "metrics.json").read_text())
    assert metrics["prior_scale"]["omega_prime"] == 1.0 and metrics["timesteps"] == 200
    # the residual learned from the add-on channel: the training curve records add-on returns
    curve = (result.run_dir / "learning_curve.csv").read_text().splitlines()
    assert len(curve) > 1 and "addon_return" in curve[0]
    # the residual learned from the add-on channel: every stored reward is r_R + c, r_R =
    # -|x'|/2.4 of the transition's next state (not the basic reward, which is positive near
    # x = 0), c the termination offset (CartPole ends on failure: c = -min r_R > 0)
    offset = cfg["hyperparams"]["addon_offset"]
    assert offset == pytest.approx(-cfg["prior_scale"]["addon_min"]) and offset > 0
    _assert_buffer_holds_addon(result.run_dir / "checkpoints" / "replay_buffer.npz", 200, offset)


def _assert_buffer_holds_addon(path, n, offset=0.0):
    with np.load(path, allow_pickle=False) as buffer:  # rq's own checkpoint of this test run
        rewards = buffer["rewards"][:n, 0]
        next_x = buffer["next_observations"][:n, 0, 0].astype(np.float64)
        pos = int(buffer["_meta"][0])
    addon = -np.abs(next_x) / 2.4 + offset
    assert pos == n and np.ptp(rewards) > 0
    np.testing.assert_allclose(rewards, addon, rtol=1e-6, atol=1e-7)


def test_customize_sac_mountaincar_prior_uses_table4_defaults(tmp_path, priors):
    result = customize(
        priors["sac"],
        MC_ADDON,
        task="mountaincar",
        timesteps=200,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp=SAC_HP,
    )
    model = load_model(result.model_path, MOUNTAINCAR)
    assert type(model).__name__ == "ResidualSAC" and model.rq_loaded_algo == "residual-sac"
    assert model.prior is not None and model.prior.algo == "sac"
    assert model.prior_hash == file_hash(priors["sac"])
    # Table 4 (mountaincar): omega' = 0.1, alpha_hat = 0.1 (SAC's fixed entropy coefficient)
    assert model.omega_prime == pytest.approx(0.1)
    assert float(model.ent_coef_tensor) == pytest.approx(0.1)
    cfg = _config(result.run_dir)
    assert cfg["hyperparams"]["omega_prime"] == pytest.approx(0.1)
    assert cfg["hyperparams"]["alpha_hat"] == pytest.approx(0.1)
    assert cfg["prior_sha256"] == file_hash(priors["sac"]) and cfg["prior_algo"] == "sac"
    assert cfg["hyperparams_from"] == "sac.yml[mountaincar]"
    assert cfg["hyperparams"]["gamma"] == pytest.approx(0.9999)  # from sac.yml[mountaincar]
    assert cfg["hyperparams"]["batch_size"] == 32  # --hp on top
    assert "ent_coef" not in cfg["hyperparams"]  # the prior's alpha is not the customized policy's
    acts = np.linspace(-1, 1, 16, dtype=np.float32).reshape(16, 1)
    original = load_prior(priors["sac"], MOUNTAINCAR)
    obs = mountaincar_obs(16)
    th.testing.assert_close(model.prior.log_prob(obs, acts), original.log_prob(obs, acts))


def test_explicit_omega_alpha_and_warm_start_are_used(tmp_path, priors):
    result = customize(
        priors["sac"],
        MC_ADDON,
        task="mountaincar",
        omega_prime=0.3,
        alpha_hat=0.05,
        warmstart_steps=1000,
        warmstart_scale=4.0,
        timesteps=100,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp=SAC_HP,
    )
    model = load_model(result.model_path)
    assert model.omega_prime == pytest.approx(0.3) and float(
        model.ent_coef_tensor
    ) == pytest.approx(0.05)
    assert model.warmstart_steps == 1000 and model.warmstart_scale == 4.0
    assert model.effective_omega_prime == pytest.approx(1.2)  # 100 steps < 1000: still warm
    hp = _config(result.run_dir)["hyperparams"]
    assert hp["omega_prime"] == 0.3 and hp["alpha_hat"] == 0.05 and hp["warmstart_steps"] == 1000


def test_customize_with_td3_prior_and_std(tmp_path, priors):
    result = customize(
        priors["td3"],
        MC_ADDON,
        task="mountaincar",
        prior_std=0.2,
        timesteps=100,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp=SAC_HP,
    )
    model = load_model(result.model_path)
    assert model.prior.algo == "td3" and model.prior.std == pytest.approx(0.2)
    assert read_embedded_prior(result.model_path)[1]["std"] == pytest.approx(0.2)
    cfg = _config(result.run_dir)
    assert cfg["prior_std"] == 0.2 and cfg["prior_algo"] == "td3"


def test_customized_run_resumes_with_its_prior(tmp_path, priors):
    from rqcli.training import resume

    out = tmp_path / "run"
    customize(
        priors["soft"],
        CART_ADDON,
        timesteps=200,
        out=out,
        eval_episodes=0,
        progress=False,
        select_points=0,
        hp=DQN_HP,
        checkpoint_every=100,
    )
    ckpt = load_model(out / "checkpoints" / "model.zip", CARTPOLE)
    assert ckpt.prior is not None and ckpt.prior_hash == file_hash(priors["soft"])
    result = resume(out, progress=False, extra_timesteps=100)
    model = load_model(result.model_path, CARTPOLE)
    assert model.num_timesteps == 300 and type(model).__name__ == "ResidualSoftDQN"
    assert model.prior_hash == file_hash(priors["soft"]) and model.omega_prime == 1.0
    # it kept training on the add-on channel (the checkpoint after the resumed 100 steps)
    offset = _config(out)["hyperparams"]["addon_offset"]
    _assert_buffer_holds_addon(out / "checkpoints" / "replay_buffer.npz", 300, offset)


# ---- prior-scale measurement ------------------------------------------------------------------------
def test_prior_gap_formula_on_a_fixed_batch(priors):
    prior = load_prior(priors["soft_bare"], CARTPOLE)
    batch = cartpole_obs(101)
    lp = prior.log_prob_all(batch).numpy()
    # median over states of log pi(best|s) - mean_{a != best} log pi(a|s) (2 actions: the other one)
    expected = np.median(lp.max(axis=1) - lp.min(axis=1))
    assert _prior_gap(prior, batch, np.random.default_rng(0)) == pytest.approx(
        float(expected), rel=1e-5
    )


def test_sharper_prior_has_a_larger_gap(priors):
    addon = load_addon(CART_ADDON, CARTPOLE)
    soft = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=1.0)
    sharp = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=0.01)
    s_soft = measure_prior_scale(soft, CARTPOLE, addon, 1.0, 1.0, steps=300, seed=0)
    s_sharp = measure_prior_scale(sharp, CARTPOLE, addon, 1.0, 1.0, steps=300, seed=0)
    assert s_soft.states == s_sharp.states == 300
    # log pi scales with 1/T, so the gap grows ~100x from T = 1 to T = 0.01
    assert s_sharp.prior_gap > 20 * s_soft.prior_gap > 0
    assert s_sharp.ratio > s_soft.ratio and s_sharp.dominated
    assert s_sharp.ratio == pytest.approx(1.0 * s_sharp.prior_gap / s_sharp.addon_range)
    assert s_sharp.addon_range > 0 and not s_sharp.auto
    d = s_sharp.as_dict()
    assert d["prior_term"] == pytest.approx(s_sharp.prior_gap) and d["warn_ratio"] == WARN_RATIO
    assert not s_sharp.weak and d["weak_ratio"] == WEAK_RATIO
    # the other side: a flat prior at a small omega' is outweighed by the add-on
    flat = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=100.0)
    s_flat = measure_prior_scale(flat, CARTPOLE, addon, 0.01, 1.0, steps=300, seed=0)
    assert s_flat.ratio < WEAK_RATIO and s_flat.weak and not s_flat.dominated


def test_auto_omega_prime(priors):
    addon = load_addon(CART_ADDON, CARTPOLE)
    sharp = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=0.01)
    scale = measure_prior_scale(sharp, CARTPOLE, addon, "auto", 1.0, steps=300, seed=0)
    assert scale.auto and scale.omega_prime < 1.0  # not capped
    # omega' * gap = AUTO_RATIO * addon_range
    assert scale.omega_prime * scale.prior_gap == pytest.approx(
        AUTO_RATIO * scale.addon_range, rel=1e-6
    )
    assert scale.ratio == pytest.approx(AUTO_RATIO, rel=1e-6) and not scale.dominated
    # a flat prior would need omega' > alpha_hat: capped at alpha_hat
    flat = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=100.0)
    capped = measure_prior_scale(flat, CARTPOLE, addon, "auto", 0.5, steps=300, seed=0)
    assert capped.omega_prime == pytest.approx(0.5)
    assert capped.omega_prime * capped.prior_gap < AUTO_RATIO * capped.addon_range


def test_measure_prior_scale_on_continuous_prior(tmp_path):
    # a trained-like (narrow) SAC prior; a broad squashed Gaussian's density is not highest at tanh(mean)
    model = sac_model()
    with th.no_grad():
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(-2.0)  # std = 0.14 everywhere
    path = save(model, tmp_path / "sac.zip")
    prior = load_prior(path, MOUNTAINCAR)
    addon = load_addon(MC_ADDON, MOUNTAINCAR)
    scale = measure_prior_scale(prior, MOUNTAINCAR, addon, 0.1, 0.1, steps=200, seed=0)
    assert np.isfinite(scale.prior_gap) and scale.prior_gap > 0  # the mode beats uniform actions
    assert scale.addon_range == pytest.approx(0.1)  # r_R is 0 or -0.1
    # same seed, same measurement, whatever the global torch stream (the prior samples actions)
    th.manual_seed(123)
    again = measure_prior_scale(prior, MOUNTAINCAR, addon, "auto", "auto", steps=200, seed=0)
    th.manual_seed(456)
    expected = th.rand(1)
    th.manual_seed(456)
    third = measure_prior_scale(prior, MOUNTAINCAR, addon, "auto", "auto", steps=200, seed=0)
    assert th.rand(1) == expected  # the caller's stream is untouched
    assert (again.prior_gap, again.prior_entropy) == (third.prior_gap, third.prior_entropy)
    assert again.prior_gap == scale.prior_gap


def test_customize_auto_records_the_chosen_omega(tmp_path, priors):
    result = customize(
        priors["soft"],
        CART_ADDON,
        omega_prime="auto",
        timesteps=60,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp=DQN_HP,
    )
    cfg = _config(result.run_dir)
    chosen = cfg["prior_scale"]["omega_prime"]
    assert cfg["prior_scale"]["auto"] is True and cfg["hyperparams"][
        "omega_prime"
    ] == pytest.approx(chosen)
    assert 0 < chosen <= 1.0  # capped at alpha_hat
    assert load_model(result.model_path).omega_prime == pytest.approx(chosen)


def test_omega_prime_prior_is_the_priors_own_temperature(tmp_path):
    # omega' = omega * alpha (omega = 1): SAC's learned ent_coef, SAC's fixed one, soft-DQN's alpha
    model_hp = {k: v for k, v in SAC_HP.items() if k != "policy_kwargs"}
    learned = sac_model(ent_coef="auto", **model_hp)
    with th.no_grad():
        learned.log_ent_coef.fill_(float(np.log(0.037)))
    fixed = sac_model(ent_coef=0.02, **model_hp)
    soft = soft_dqn_model(alpha=0.5)
    paths = {
        name: save(m, tmp_path / f"{name}.zip")
        for name, m in (("learned", learned), ("fixed", fixed), ("soft", soft))
    }
    assert load_prior(paths["learned"], MOUNTAINCAR).entropy_temperature() == pytest.approx(0.037)
    assert load_prior(paths["fixed"], MOUNTAINCAR).entropy_temperature() == pytest.approx(0.02)
    assert load_prior(paths["soft"], CARTPOLE).entropy_temperature() == pytest.approx(0.5)
    result = customize(
        paths["learned"],
        MC_ADDON,
        task="mountaincar",
        omega_prime="prior",
        alpha_hat="auto",
        timesteps=64,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp={**SAC_HP, "learning_starts": 32},
    )
    cfg = _config(result.run_dir)
    assert cfg["hyperparams"]["omega_prime"] == pytest.approx(0.037, rel=1e-5)
    assert load_model(result.model_path).omega_prime == pytest.approx(0.037, rel=1e-5)
    # a prior without a temperature: a clear error
    ppo = save(onpolicy_model(), tmp_path / "ppo.zip")
    with pytest.raises(RQError, match="needs a prior trained with an entropy temperature"):
        customize(
            ppo,
            CART_ADDON,
            task="cartpole",
            omega_prime="prior",
            out=tmp_path / "p",
            progress=False,
        )


# ---- bad input --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs,message",
    [
        (dict(omega_prime=0.0), "omega-prime must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(omega_prime=-1.0), "omega-prime must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(omega_prime=float("nan")), "omega-prime must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(omega_prime=float("inf")), "omega-prime must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(omega_prime="abc"), "omega-prime must be a positive number, 'auto' or 'prior'"),
        (dict(alpha_hat=0.0), "alpha-hat must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(alpha_hat=float("nan")), "alpha-hat must be a number in \\[1e-08, 1e\\+06\\]"),
        (dict(no_such_setting=1), "unknown customize setting"),
        (dict(alpha_hat="auto"), "only available for continuous actions"),
        (dict(timesteps=0), "positive number"),
        (dict(method="magic"), "unknown method"),
    ],
)
def test_bad_customize_arguments(tmp_path, priors, kwargs, message):
    with pytest.raises(RQError, match=message):
        customize(
            priors["soft"],
            CART_ADDON,
            out=tmp_path / "run",
            eval_episodes=0,
            progress=False,
            **kwargs,
        )
    assert not (tmp_path / "run" / "model.zip").exists()


def test_bad_priors_and_addons(tmp_path, priors):
    with pytest.raises(RQError, match="model not found"):
        customize(
            tmp_path / "missing.zip",
            CART_ADDON,
            task="cartpole",
            out=tmp_path / "a",
            progress=False,
        )
    with pytest.raises(RQError, match="written for task 'mountaincar'"):
        customize(priors["soft"], MC_ADDON, out=tmp_path / "b", progress=False)
    with pytest.raises(RQError, match="--prior-temperature"):
        customize(priors["dqn"], CART_ADDON, task="cartpole", out=tmp_path / "c", progress=False)
    with pytest.raises(RQError, match="--prior-std"):
        customize(priors["td3"], MC_ADDON, task="mountaincar", out=tmp_path / "d", progress=False)
    with pytest.raises(RQError, match="observation space"):
        customize(priors["sac"], CART_ADDON, task="cartpole", out=tmp_path / "e", progress=False)
    with pytest.raises(RQError, match="cannot tell the task"):
        no_task_addon = tmp_path / "addon.yaml"
        no_task_addon.write_text("name: x\nexpression: -abs(obs[0])\n")
        customize(priors["sac"], no_task_addon, out=tmp_path / "f", progress=False)
    out = tmp_path / "g"
    out.mkdir()
    (out / "model.zip").write_bytes(b"old")
    with pytest.raises(RQError, match="already holds a run"):
        customize(priors["soft"], CART_ADDON, out=out, progress=False)
    assert (out / "model.zip").read_bytes() == b"old"


# ---- CLI --------------------------------------------------------------------------------------------
def test_cli_customize_json(tmp_path, priors):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rqcli.cli",
            "customize",
            str(priors["dqn"]),
            "--addon",
            str(CART_ADDON),
            "--task",
            "cartpole",
            "--prior-temperature",
            "0.5",
            "--omega-prime",
            "0.7",
            "--timesteps",
            "60",
            "--hp",
            "learning_starts=1000",
            "--eval-episodes",
            "0",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["run_dir"] == str(out) and data["model"] == str(out / "model.zip")
    scale = data["prior_scale"]
    assert (
        scale["omega_prime"] == pytest.approx(0.7)
        and scale["prior_gap"] > 0
        and scale["auto"] is False
    )
    assert scale["ratio"] == pytest.approx(
        0.7 * scale["prior_gap"] / scale["addon_range"], rel=1e-6
    )
    cfg = _config(out)
    assert cfg["prior_algo"] == "dqn" and cfg["prior_temperature"] == 0.5
    model = load_model(out / "model.zip")
    assert model.prior.algo == "dqn" and model.prior.temperature == pytest.approx(0.5)


def test_cli_customize_bad_input_is_one_line(tmp_path, priors):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "rqcli.cli",
            "customize",
            str(priors["dqn"]),
            "--addon",
            str(CART_ADDON),
            "--task",
            "cartpole",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "--prior-temperature" in lines[0]
    assert "Traceback" not in proc.stderr


def test_check_task_kept_compares_prior_and_customized_on_the_same_episodes(monkeypatch, priors):
    from rqcli import evaluation
    from rqcli.task_kept import check_task_kept

    calls = []

    def fake_evaluate(model, task, addon=None, episodes=0, deterministic=True, **kw):
        calls.append((model, episodes, deterministic, kw.get("seed")))
        lost = isinstance(model, str) and deterministic  # the customized zip, deterministic
        summary = {
            "success_rate": 0.5 if lost else 1.0,
            "basic_return": {"mean": 200.0 if lost else 400.0, "std": 0.0},
        }
        return {"summary": summary}

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    prior = load_prior(priors["soft"], CARTPOLE)
    kept = check_task_kept(prior, "custom.zip", CARTPOLE, None, 7)
    assert [c[1:3] for c in calls] == [(7, True), (7, True), (7, False), (7, False)]
    no_addon = {"addon_return": None}
    assert kept["deterministic"]["customized"] == {
        "success": 0.5,
        "basic_return": 200.0,
        **no_addon,
    }
    assert kept["stochastic"]["customized"] == {"success": 1.0, "basic_return": 400.0, **no_addon}
    assert kept["kept"] is False and "deterministic: success 50%" in kept["line"]
    assert "LOST (success)" in kept["line"] and "raise --omega-prime" in kept["hint"]
    assert len(kept["warnings"]) == 2  # success and basic return, deterministic only
    assert "lost the task (deterministic): success 50% vs the prior's 100%" in kept["warnings"][0]
    assert kept["line"].startswith("kept the task? 7 episodes; deterministic: success 50%")
    # an evaluation already made (customize's final one) is not run again
    calls.clear()
    known = {"success_rate": 0.5, "basic_return": {"mean": 200.0}}
    again = check_task_kept(prior, "custom.zip", CARTPOLE, None, 7, customized_deterministic=known)
    assert [c[1:3] for c in calls] == [(7, True), (7, False), (7, False)]
    assert again["deterministic"] == kept["deterministic"] and again["warnings"] == kept["warnings"]


def test_init_actor_from_the_prior(priors):
    """--hp init_actor=prior: pi_hat starts as the prior's actor (same weights, same actions)."""
    from rqcli.customization import build_model

    prior = load_prior(priors["sac"], MOUNTAINCAR)
    hp = {**SAC_HP, "omega_prime": 0.1, "alpha_hat": 0.1, "init_actor": "prior"}
    model = build_model("residual-sac", MOUNTAINCAR, load_addon(MC_ADDON), prior, hp, 0, None)
    for (name, a), b in zip(
        model.actor.state_dict().items(), prior.model.actor.state_dict().values(), strict=True
    ):
        assert th.equal(a, b), name
    obs = np.array([[-0.5, 0.0], [0.3, 0.02]], dtype=np.float32)
    np.testing.assert_allclose(
        model.predict(obs, deterministic=True)[0],
        prior.predict(obs, deterministic=True)[0],
        atol=1e-6,
    )
    with pytest.raises(RQError, match="init_actor must be"):
        build_model(
            "residual-sac",
            MOUNTAINCAR,
            load_addon(MC_ADDON),
            prior,
            {**hp, "init_actor": "x"},
            0,
            None,
        )


@pytest.mark.filterwarnings("ignore::UserWarning")  # a zero add-on is constant, on purpose
@pytest.mark.parametrize(
    "kind, settings",
    [
        ("soft-dqn", {"omega_prime": "prior", "alpha_hat": 0.5}),
        ("ppo", {"omega_prime": 1.0, "alpha_hat": 1.0}),
        ("dqn", {"omega_prime": 1.0, "alpha_hat": 1.0, "prior_temperature": 0.5}),
    ],
)
def test_a_zero_addon_gives_back_the_prior(tmp_path, kind, settings):
    """r_R = 0 with alpha_hat = omega': the residual fixed point is Q_R = 0, i.e. pi_hat = pi.
    Training moves the customized policy toward the prior: its total-variation distance to the
    prior over 2000 states falls below its value at initialisation and below 0.01, and the
    greedy actions agree on >= 99 % of the states where the prior prefers an action (p > 0.6;
    8000 steps). Priors: a soft DQN (its own alpha), a PPO
    (its categorical policy), a plain DQN read at a Boltzmann temperature."""
    model = {
        "soft-dqn": lambda: soft_dqn_model(alpha=0.5, sharpen=4.0),
        "ppo": lambda: onpolicy_model("ppo", sharpen=60.0),
        "dqn": lambda: dqn_model(sharpen=4.0),
    }[kind]()
    prior_path = save(model, tmp_path / "prior.zip")
    zero = tmp_path / "zero.yaml"
    zero.write_text("task: cartpole\nexpression: 0 * x\n")
    prior = load_prior(
        prior_path, get_task("cartpole"), temperature=settings.get("prior_temperature")
    )
    obs = cartpole_obs(2000, seed=1)
    p_prior = th.exp(prior.log_prob_all(obs))

    def distance(steps: int) -> tuple[float, float]:
        result = customize(
            prior_path, zero, task="cartpole", timesteps=steps, out=tmp_path / f"run{steps}",
            eval_episodes=0, progress=False,
        select_points=0, **settings,
            hp=["policy_kwargs=dict(net_arch=[16, 16])", "learning_starts=100"],
        )  # fmt: skip
        model = load_model(result.model_path)
        with th.no_grad():
            p_hat = th.softmax(model.action_logits(th.as_tensor(obs, dtype=th.float32)), 1)
        tv = float((0.5 * (p_hat - p_prior).abs().sum(1)).mean())
        # greedy agreement where the prior has a preference (its argmax is noise elsewhere)
        decided = p_prior.max(1).values > 0.6
        assert decided.sum() >= 500  # the prior has preferences to keep
        same = p_hat.argmax(1) == p_prior.argmax(1)
        agree = float(same[decided].float().mean())
        return tv, agree

    tv0, _ = distance(50)  # no update yet: the freshly initialised Q_R
    tv, agree = distance(8000)
    assert tv < tv0 and tv < 0.01, (tv0, tv)
    assert agree >= 0.99, agree


def test_termination_offset_follows_how_episodes_end(priors):
    """Failure-terminated CartPole: r_R + c >= 0 on the measured steps; goal-terminated Mountain
    Car with a never-positive add-on: c = 0; an add-on of the right sign is left alone."""
    from rqcli.omega import resolve_addon_offset, termination_offset

    prior = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=1.0)
    scale = measure_prior_scale(
        prior, CARTPOLE, load_addon(CART_ADDON, CARTPOLE), 1.0, 1.0, steps=300, seed=0
    )
    assert scale.addon_min < 0 <= -scale.addon_max  # -|x|/2.4: never positive
    c = termination_offset(CARTPOLE, scale)
    assert c == pytest.approx(-scale.addon_min) and c > 0
    assert scale.as_dict()["addon_min"] == scale.addon_min
    assert resolve_addon_offset("auto", CARTPOLE, scale) == c
    assert resolve_addon_offset(0.25, CARTPOLE, scale) == 0.25
    with pytest.raises(RQError, match="addon_offset must be 'auto' or a number"):
        resolve_addon_offset("nan", CARTPOLE, scale)
    mc = measure_prior_scale(
        load_prior(priors["sac"], MOUNTAINCAR),
        MOUNTAINCAR,
        load_addon(MC_ADDON, MOUNTAINCAR),
        0.1,
        0.1,
        steps=200,
        seed=0,
    )
    assert MOUNTAINCAR.terminates_at == "goal" and termination_offset(MOUNTAINCAR, mc) == 0.0
    # a positive add-on on a failure-terminated task already pays for staying alive
    positive = type(scale)(**{**scale.__dict__, "addon_min": 0.7, "addon_max": 1.4})
    assert termination_offset(CARTPOLE, positive) == 0.0
    # a positive add-on on a goal-terminated task would pay for not finishing: c = -max
    assert termination_offset(MOUNTAINCAR, positive) == pytest.approx(-1.4)


def test_the_addon_channel_trains_on_the_offset_reward_and_reports_the_addon():
    from rqcli.channels import make_env

    addon = load_addon(CART_ADDON, CARTPOLE)
    env = make_env(CARTPOLE, addon, channel="addon", monitor=False, addon_offset=0.5)
    env.reset(seed=3)
    total_raw, total_reward = 0.0, 0.0
    for _ in range(500):
        _, reward, term, trunc, info = env.step(env.action_space.sample())
        assert reward == pytest.approx(info["rq"]["addon"] + 0.5)
        total_raw += info["rq"]["addon"]
        total_reward += reward
        if term or trunc:
            break
    assert info["rq_episode"]["addon_return"] == pytest.approx(total_raw)
    assert total_reward == pytest.approx(total_raw + 0.5 * info["rq_episode"]["length"])


def test_customize_records_the_offset_and_ties_alpha_hat(tmp_path, priors):
    result = customize(
        priors["soft"],
        CART_ADDON,
        omega_prime=0.3,
        alpha_hat="omega",
        timesteps=60,
        out=tmp_path / "run",
        eval_episodes=0,
        progress=False,
        hp=DQN_HP,
    )
    hp = _config(result.run_dir)["hyperparams"]
    scale = _config(result.run_dir)["prior_scale"]
    assert hp["alpha_hat"] == pytest.approx(0.3) and hp["omega_prime"] == pytest.approx(0.3)
    assert hp["addon_offset"] == pytest.approx(-scale["addon_min"]) and hp["addon_offset"] > 0
    model = load_model(result.model_path, CARTPOLE)
    assert model.alpha_hat == pytest.approx(0.3)
    # a baseline trains on r_R as it is unless told otherwise
    greedy = customize(
        priors["soft"],
        CART_ADDON,
        method="greedy",
        timesteps=60,
        out=tmp_path / "greedy",
        eval_episodes=0,
        progress=False,
        hp=DQN_HP,
    )
    assert _config(greedy.run_dir)["hyperparams"]["addon_offset"] == 0.0


@pytest.mark.filterwarnings("ignore::UserWarning")  # a zero add-on is constant, on purpose
def test_a_zero_addon_gives_back_a_sac_prior(tmp_path):
    """Residual SAC, r_R = 0, alpha_hat = omega', pi_hat started from the prior's actor
    (``init_actor=prior``): the fixed point is Q_R = 0, pi_hat = pi, and 3000 steps of training
    leave it there: on 2000 states the mean actions stay within 0.05 of the prior's (in [-1, 1]
    action units) and the log-std within 0.1, while an add-on that pays for pushing right moves
    the mean actions by more than that."""
    model = sac_model()
    with th.no_grad():
        model.actor.log_std.weight.zero_()
        model.actor.log_std.bias.fill_(-1.5)  # std 0.22: a trained-like, narrow prior
        scale_layer(model.actor.mu, 2.0)
    prior_path = save(model, tmp_path / "prior.zip")
    obs = th.as_tensor(mountaincar_obs(2000, seed=2))
    with th.no_grad():
        mean0, log_std0, _ = model.actor.get_action_dist_params(obs)
    hp = {
        "policy_kwargs": "dict(net_arch=[16, 16])",
        "init_actor": "prior",
        "use_sde": False,  # as the prior (Mountain Car's sac.yml entry uses gSDE)
        "learning_starts": 200,
        "batch_size": 64,
        "train_freq": 1,
        "gradient_steps": 1,
    }

    def moved(expression: str, name: str) -> tuple[float, float]:
        addon = tmp_path / f"{name}.yaml"
        addon.write_text(f"task: mountaincar\nexpression: {expression}\n")
        result = customize(
            prior_path, addon, task="mountaincar", timesteps=3000, out=tmp_path / name,
            omega_prime=0.1, alpha_hat="omega", eval_episodes=0, progress=False,
        select_points=0, hp=hp,
        )  # fmt: skip
        custom = load_model(result.model_path)
        with th.no_grad():
            mean, log_std, _ = custom.actor.get_action_dist_params(obs)
        d_mean = float((th.tanh(mean) - th.tanh(mean0)).abs().mean())
        return d_mean, float((log_std - log_std0).abs().mean())

    d_mean, d_std = moved("0 * force", "zero")
    assert d_mean < 0.05 and d_std < 0.1, (d_mean, d_std)
    pushed, _ = moved("1.0 * force", "right")
    assert pushed > 0.05 and pushed > 3 * d_mean, (pushed, d_mean)


@pytest.mark.filterwarnings("ignore::UserWarning")  # an untrained prior: no preference to weigh
def test_critic_warmup_holds_the_actor_while_the_critics_learn(tmp_path):
    """``--hp critic_warmup_steps=N``: until N env steps only the critics learn (the actor and a
    learned alpha_hat keep their values), afterwards the actor learns too; kept in the zip.
    With ``init_actor=prior`` the prior's actor collects the ``learning_starts`` steps."""
    narrow = sac_model()
    with th.no_grad():
        narrow.actor.log_std.weight.zero_()
        narrow.actor.log_std.bias.fill_(-2.0)  # std 0.14
    prior_path = save(narrow, tmp_path / "prior.zip")
    hp = {
        "policy_kwargs": "dict(net_arch=[16, 16])",
        "use_sde": False,
        "init_actor": "prior",
        "learning_starts": 50,
        "batch_size": 32,
        "train_freq": 1,
        "gradient_steps": 1,
        "critic_warmup_steps": 400,
    }
    prior = load_model(prior_path, MOUNTAINCAR)
    actor0 = {k: v.clone() for k, v in prior.actor.state_dict().items()}

    def run(steps):
        result = customize(
            prior_path, MC_ADDON, task="mountaincar", timesteps=steps,
            out=tmp_path / f"run{steps}", omega_prime=0.1, alpha_hat="auto",
            eval_episodes=0, progress=False,
        select_points=0, hp=hp, checkpoint_every=steps,
        )  # fmt: skip
        return load_model(result.model_path, MOUNTAINCAR)

    held = run(300)
    assert held.critic_warmup_steps == 400 and held.actor_collects_from_start
    # the learning_starts steps were collected by the prior's actor, not uniformly at random
    with np.load(tmp_path / "run300" / "checkpoints" / "replay_buffer.npz") as buffer:
        obs = th.as_tensor(buffer["observations"][:50, 0])
        acts = buffer["actions"][:50, 0]
    with th.no_grad():
        mean = th.tanh(prior.actor.get_action_dist_params(obs)[0]).numpy()
    spread = float(np.abs(acts - mean).mean())
    uniform = float(np.abs(np.random.default_rng(0).uniform(-1, 1, acts.shape) - mean).mean())
    assert spread < 0.5 * uniform, (spread, uniform)
    for k, v in held.actor.state_dict().items():
        assert th.equal(v, actor0[k]), k
    assert float(th.exp(held.log_ent_coef.detach())) == pytest.approx(0.1, rel=1e-5)
    moved = run(600)
    diff = sum(float((v - actor0[k]).abs().sum()) for k, v in moved.actor.state_dict().items())
    assert diff > 0
    assert float(th.exp(moved.log_ent_coef.detach())) != pytest.approx(0.1, rel=1e-5)


def test_rl_full_sac_honours_the_actor_hooks(tmp_path):
    """``--method full`` on a SAC prior trains SB3's SAC updates as HookedSAC, so
    ``init_actor=prior``, ``critic_warmup_steps`` and the actor's learning-rate schedule hold
    there too (a plain SAC took them as attributes and ignored them)."""
    prior_path = save(sac_model(), tmp_path / "prior.zip")
    hp = {"policy_kwargs": "dict(net_arch=[16, 16])", "use_sde": False, "init_actor": "prior",
          "learning_starts": 20, "batch_size": 16, "critic_warmup_steps": 200,
          "actor_lr_scale": 0.5}  # fmt: skip
    actor0 = {k: v.clone() for k, v in load_model(prior_path).actor.state_dict().items()}
    result = customize(prior_path, MC_ADDON, task="mountaincar", method="full", timesteps=100,
                       out=tmp_path / "full", eval_episodes=0, progress=False, hp=hp)  # fmt: skip
    full = load_model(result.model_path, MOUNTAINCAR)
    assert (full.critic_warmup_steps, full.actor_lr_scale) == (200, 0.5)
    for k, v in full.actor.state_dict().items():
        assert th.equal(v, actor0[k]), k  # held: 100 < 200 steps


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_the_default_knob_ties_alpha_hat_for_priors_without_a_temperature(tmp_path, priors):
    """A PPO prior with no omega'/alpha_hat given: omega' = auto at the tied ratio and
    alpha_hat = omega'; a soft-DQN prior keeps appendix Table 4 (omega' = alpha_hat = 1)."""
    from rqcli.omega import TIED_AUTO_RATIO

    ppo = save(onpolicy_model("ppo", sharpen=60.0), tmp_path / "ppo.zip")
    result = customize(
        ppo, CART_ADDON, task="cartpole", timesteps=60, out=tmp_path / "ppo_run",
        eval_episodes=0, progress=False, hp=DQN_HP,
    )  # fmt: skip
    cfg = _config(result.run_dir)
    hp, scale = cfg["hyperparams"], cfg["prior_scale"]
    assert cfg["knob"].startswith("no-temperature prior")
    assert scale["tied"] and scale["auto"] and scale["auto_ratio"] == TIED_AUTO_RATIO
    assert hp["alpha_hat"] == pytest.approx(hp["omega_prime"])
    assert scale["ratio"] == pytest.approx(TIED_AUTO_RATIO, rel=1e-6)
    # given explicitly, the user's values stand
    given = customize(
        ppo, CART_ADDON, task="cartpole", timesteps=60, out=tmp_path / "ppo_given",
        omega_prime=0.5, eval_episodes=0, progress=False, hp=DQN_HP,
    )  # fmt: skip
    g = _config(given.run_dir)
    assert g["hyperparams"]["omega_prime"] == 0.5 and g["hyperparams"]["alpha_hat"] == 1.0
    assert not g["prior_scale"]["tied"]
    soft = customize(
        priors["soft"], CART_ADDON, timesteps=60, out=tmp_path / "soft_run",
        eval_episodes=0, progress=False, hp=DQN_HP,
    )  # fmt: skip
    s = _config(soft.run_dir)["hyperparams"]
    assert s["omega_prime"] == 1.0 and s["alpha_hat"] == 1.0


def test_a_nearly_constant_addon_does_not_drive_auto_omega_to_zero(priors, tmp_path):
    prior = load_prior(priors["soft_bare"], CARTPOLE, algo="dqn", temperature=1.0)
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text("task: cartpole\nexpression: 1e-9 * x\n")
    zero = tmp_path / "zero.yaml"
    zero.write_text("task: cartpole\nexpression: 0 * x\n")
    scales = [
        measure_prior_scale(prior, CARTPOLE, load_addon(f, CARTPOLE), "auto", "omega", 300)
        for f in (tiny, zero)
    ]
    from rqcli.omega import TIED_AUTO_RATIO

    for s in scales:
        assert s.addon_range == 1.0
        assert s.omega_prime * s.prior_gap == pytest.approx(TIED_AUTO_RATIO)


@pytest.mark.parametrize(
    "alpha_hat, warm, start, target",
    [
        ("auto", 0, 0.1, -1.0),
        ("auto", 4.0, 0.4, -1.0),  # the warm start's omega'_t = 4 x 0.1
        ("auto_1.0", 0, 1.0, -1.0),
        ("auto_0.5", 4.0, 0.5, -1.0),
    ],
)
def test_learned_alpha_hat_start_and_target(tmp_path, priors, alpha_hat, warm, start, target):
    """``auto``: alpha_hat starts at the first step's omega'_t, SB3's ``auto_<init>`` at <init>;
    both aim at SB3's -|A| (the prior's entropy as target lost parking: docs/method.md)."""
    warmstart = {"warmstart_steps": 500, "warmstart_scale": warm} if warm else {}
    result = customize(
        priors["sac"], MC_ADDON, task="mountaincar", timesteps=100, omega_prime=0.1,
        alpha_hat=alpha_hat, out=tmp_path / "run", eval_episodes=0, progress=False,
        hp={**SAC_HP, "learning_starts": 1000, **warmstart},
    )  # fmt: skip
    model = load_model(result.model_path, MOUNTAINCAR)
    assert float(th.exp(model.log_ent_coef.detach())) == pytest.approx(start, rel=1e-5)
    cfg = _config(result.run_dir)
    assert model.target_entropy == pytest.approx(target)  # -dim(A), SB3's "auto"
    assert "target_entropy" not in cfg["hyperparams"]
    recorded = cfg["hyperparams"]["alpha_hat"]
    assert recorded.startswith("auto_") and float(recorded[5:]) == pytest.approx(start)


@pytest.mark.parametrize(
    "method, init_actor, omega, start",
    [
        ("greedy", "prior", 1.0, 0.03),  # the prior's alpha, not SB3's 1.0
        ("full", "prior", 2.0, 0.06),  # omega x alpha: full's reward is omega r + r_R
        ("greedy", "fresh", 1.0, 1.0),  # a fresh actor: SB3's start
    ],
)
@pytest.mark.filterwarnings("ignore::UserWarning")  # an untrained prior: no preference to weigh
def test_baselines_learned_temperature_starts_at_the_priors_alpha(
    tmp_path, method, init_actor, omega, start
):
    """Greedy and RL full whose actor starts as the prior's start a learned alpha_hat at the
    prior's alpha (SB3's 1.0 was 40x Humanoid's and cost greedy the gait); recorded as auto_<x>."""
    model = sac_model(ent_coef="auto_0.03")
    prior_path = save(model, tmp_path / "prior.zip")
    hp = {"policy_kwargs": "dict(net_arch=[16, 16])", "use_sde": False, "init_actor": init_actor,
          "learning_starts": 1000, "alpha_hat": "auto"}  # fmt: skip
    result = customize(
        prior_path, MC_ADDON, task="mountaincar", method=method, timesteps=50, omega=omega,
        omega_prime=0.1, out=tmp_path / "run", eval_episodes=0, progress=False, hp=hp,
    )  # fmt: skip
    trained = load_model(result.model_path, MOUNTAINCAR)
    assert float(th.exp(trained.log_ent_coef.detach())) == pytest.approx(start, rel=1e-5)
    recorded = _config(result.run_dir)["hyperparams"]["alpha_hat"]
    assert recorded == ("auto" if start == 1.0 else f"auto_{start:.6g}")
