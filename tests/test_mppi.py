"""Residual MPPI and its batched rollouts: the batch simulators against real env steps, the
weighted update on a toy with a known optimum, the plan following the prior when the add-on
is zero, and the library call end to end."""

from __future__ import annotations

import numpy as np
import pytest
from fixtures import sac_model, save

from rqcli.addons import load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.planning import MPPISettings, mppi_update, plan
from rqcli.planning.batch_sims import LoopBatch, MountainCarBatch, MujocoBatch, batch_simulator
from rqcli.planning.simulators import snapshot
from rqcli.tasks import get_task


def _setup(name: str, warmup: int, seed: int = 3):
    task = get_task(name)
    addon = load_addon(task.default_addon_path, task)

    def make():
        return make_env(task, addon, channel="addon", monitor=False)

    real = make()
    obs, _ = real.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(warmup):
        obs, *_ = real.step(rng.uniform(-1, 1, real.action_space.shape))
    return task, addon, make, real, obs


@pytest.mark.parametrize(
    "name, kind, horizon",
    [("mountaincar", MountainCarBatch, 12), ("hopper", MujocoBatch, 40), ("ant", MujocoBatch, 8)],
)
def test_batched_rollouts_equal_sequential_env_steps(name, kind, horizon):
    task, addon, make, real, obs = _setup(name, warmup=5)
    state = snapshot(real)
    actions = np.random.default_rng(0).uniform(-1, 1, (5, horizon, real.action_space.shape[0]))
    fast = batch_simulator(task, addon, make)
    loop = batch_simulator(task, addon, make, kind="loop")
    assert isinstance(fast, kind) and isinstance(loop, LoopBatch)
    a, b = fast.rollout(state, obs, actions), loop.rollout(state, obs, actions)
    # the loop is real env.step calls through rq's reward channels, one env copy per sample
    np.testing.assert_array_equal(a.alive, b.alive)
    np.testing.assert_array_equal(a.terminated[a.alive], b.terminated[b.alive])
    m = b.alive
    np.testing.assert_allclose(a.obs[m], b.obs[m], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a.basic[m], b.basic[m], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a.addon[m], b.addon[m], rtol=1e-6, atol=1e-6)
    assert a.env_steps == b.env_steps == int(m.sum())
    if name == "hopper":  # random torques topple the hopper: terminations are covered
        assert b.terminated.any()
    # and the snapshot was not disturbed: the real env goes on as if never planned from
    before = real.step(actions[0, 0])[0]
    assert np.allclose(before, b.obs[0, 1])
    fast.close()
    loop.close()


def test_weighted_update_moves_toward_the_optimum():
    rng = np.random.default_rng(0)
    seqs = rng.uniform(-1, 1, (256, 1, 1))
    scores = -((seqs[:, 0, 0] - 0.5) ** 2) / 0.01  # a known optimum at u = 0.5
    sharp, ess_sharp = mppi_update(seqs, scores, lam=1.0)
    flat, ess_flat = mppi_update(seqs, scores, lam=1e4)
    assert abs(sharp[0, 0] - 0.5) < 0.05
    assert abs(flat[0, 0] - seqs.mean()) < 0.01  # a huge lambda: the plain average
    assert ess_sharp < ess_flat <= 256
    with np.errstate(over="raise"):  # scores far from zero do not overflow
        big, _ = mppi_update(seqs, scores - 1e6, lam=1.0)
    np.testing.assert_allclose(big, sharp)


@pytest.fixture(scope="module")
def mc_prior(tmp_path_factory):
    return save(sac_model(seed=2), tmp_path_factory.mktemp("mppi") / "sac.zip")


def test_zero_addon_plan_follows_the_prior_mean(mc_prior, tmp_path):
    from rqcli.planning.mppi import ResidualMPPI
    from rqcli.serialization import load_prior

    zero = tmp_path / "zero.yaml"
    zero.write_text("task: mountaincar\nexpression: 0 * force\n")
    task = get_task("mountaincar")
    prior, addon = load_prior(mc_prior, task), load_addon(zero, task)

    def make():
        return make_env(task, addon, channel="addon", monitor=False)

    settings = MPPISettings(samples=64, horizon=8, noise_std=0.02, omega_prime=1.0)
    planner = ResidualMPPI(prior, settings, batch_simulator(task, addon, make))
    real = make()
    obs, _ = real.reset(seed=5)
    planner.reset([5, 0])
    for _ in range(6):
        action = planner.plan(obs, snapshot(real))
        mean, _ = prior.predict(obs[None], deterministic=True)
        # the add-on is zero: the weights only follow log pi, whose mode is the mean action
        assert np.all(np.abs(action - mean.reshape(-1)) < 0.02), (action, mean)
        obs, *_ = real.step(action)
    # K x H sampled steps plus the prior's own H-step rollout that centres them
    assert planner.stats.iterations == 1 and planner.stats.env_steps == 64 * 8 + 8
    planner.close()


def test_plan_mppi_is_reproducible_and_batched_equals_loop(mc_prior):
    kw = dict(samples=16, horizon=6, omega_prime=0.1, max_steps=8)
    a = plan("mountaincar", mc_prior, None, MPPISettings(**kw), episodes=2, seed=0)
    b = plan("mountaincar", mc_prior, None, MPPISettings(**kw), episodes=2, seed=0)
    c = plan(
        "mountaincar", mc_prior, None, MPPISettings(simulator="loop", **kw), episodes=2, seed=0
    )
    ra = [e["addon_return"] for e in a["episodes"]]
    assert ra == [e["addon_return"] for e in b["episodes"]]
    np.testing.assert_allclose(ra, [e["addon_return"] for e in c["episodes"]], atol=1e-9)
    assert a["summary"]["env_steps_per_decision"] == pytest.approx(16 * 6, rel=0.2)


def test_plan_mppi_resolves_auto_omega_prime(mc_prior):
    result = plan(
        "mountaincar", mc_prior, None, MPPISettings(samples=8, horizon=4, max_steps=2), episodes=1
    )
    w = result["summary"]["planner"]["omega_prime"]
    assert isinstance(w, float) and 0 < w <= 1.0  # auto is capped at lambda (= 1)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"samples": 0}, "--samples"),
        ({"horizon": 0}, "--horizon"),
        ({"lam": float("nan")}, "--lambda"),
        ({"noise_std": -1.0}, "--noise-std"),
        ({"simulator": "gpu"}, "simulator"),
    ],
)
def test_mppi_settings_refuse_bad_values(kwargs, message):
    with pytest.raises(RQError, match=message):
        MPPISettings(**kwargs)


def test_mppi_refuses_a_discrete_task(mc_prior):
    with pytest.raises(RQError, match="MPPI planner needs continuous"):
        plan("cartpole", mc_prior, None, MPPISettings())


def test_plan_mppi_on_parking_restores_into_its_simulator(tmp_path):
    # parking's env class is built by a factory: every env made must share one class, or the
    # real env's snapshot cannot be restored into the planner's copy (a bug once)
    prior = save(sac_model(seed=0, task="parking"), tmp_path / "sac.zip")
    kw = dict(samples=4, horizon=3, omega_prime=0.1, max_steps=2)
    a = plan("parking", prior, None, MPPISettings(**kw), episodes=1, seed=0)
    b = plan("parking", prior, None, MPPISettings(**kw), episodes=1, seed=0)
    assert a["summary"]["planner"]["planner"] == "mppi"
    assert [e["addon_return"] for e in a["episodes"]] == [e["addon_return"] for e in b["episodes"]]
    assert a["episodes"][0]["length"] == 2
