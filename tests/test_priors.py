"""Prior log-probabilities (rqcli/priors.py) and model loading (rqcli/models.py) on real SB3 zips."""

from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from fixtures import (
    cartpole_obs,
    dqn_model,
    gaussian_log_prob,
    mountaincar_obs,
    onpolicy_model,
    sac_model,
    save,
    soft_dqn_model,
    squashed_gaussian_log_prob,
    td3_model,
)

from rqcli.errors import RQError
from rqcli.priors import PriorPolicy
from rqcli.serialization import check_spaces, detect_algo, load_model, load_prior, read_zip_data
from rqcli.tasks import get_task

CARTPOLE = get_task("cartpole")
MOUNTAINCAR = get_task("mountaincar")


def _t(x):
    return th.as_tensor(x, dtype=th.float32)


# ---- soft DQN / DQN: Boltzmann over Q ----------------------------------------------------------------
def test_soft_dqn_log_pi_is_log_softmax_of_q_over_stored_alpha(tmp_path):
    model = soft_dqn_model(alpha=0.37)
    path = save(model, tmp_path / "soft.zip")
    obs = cartpole_obs(64)
    with th.no_grad():
        q = model.q_net(_t(obs))
    prior = load_prior(path, CARTPOLE)
    assert prior.algo == "soft-dqn" and prior.discrete
    assert prior.temperature == pytest.approx(0.37)
    got = prior.log_prob_all(obs)
    th.testing.assert_close(got, th.log_softmax(q / 0.37, dim=1), atol=1e-5, rtol=1e-5)
    # a temperature of 1 would be a different distribution: the stored alpha matters
    assert (got - th.log_softmax(q, dim=1)).abs().max() > 1e-2
    # log_prob of given actions = the gathered column
    acts = np.arange(64) % 2
    th.testing.assert_close(prior.log_prob(obs, acts), got[th.arange(64), th.as_tensor(acts)])
    # an explicit temperature overrides the stored alpha
    hot = load_prior(path, CARTPOLE, temperature=2.0)
    th.testing.assert_close(
        hot.log_prob_all(obs), th.log_softmax(q / 2.0, dim=1), atol=1e-5, rtol=1e-5
    )


def test_plain_dqn_needs_a_temperature_then_is_boltzmann(tmp_path):
    model = dqn_model()
    path = save(model, tmp_path / "dqn.zip")
    assert detect_algo(read_zip_data(path)) == "dqn"
    with pytest.raises(RQError, match="--prior-temperature"):
        load_prior(path, CARTPOLE)
    with pytest.raises(RQError, match="--prior-temperature"):
        load_prior(path, CARTPOLE, temperature=0.0)
    obs = cartpole_obs(32)
    prior = load_prior(path, CARTPOLE, temperature=0.3)
    with th.no_grad():
        q = model.q_net(_t(obs))
    th.testing.assert_close(
        prior.log_prob_all(obs), th.log_softmax(q / 0.3, dim=1), atol=1e-5, rtol=1e-5
    )


# ---- PPO / A2C --------------------------------------------------------------------------------------
@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_categorical_prior_is_the_policys_own_distribution(tmp_path, algo):
    model = onpolicy_model(algo, sharpen=300.0)
    path = save(model, tmp_path / f"{algo}.zip")
    assert detect_algo(read_zip_data(path)) == algo
    obs = cartpole_obs(32)
    prior = load_prior(path, CARTPOLE)
    with th.no_grad():
        dist = model.policy.get_distribution(_t(obs))
        expected = th.log(dist.distribution.probs)
        acts = th.as_tensor(np.arange(32) % 2)
        expected_a = dist.log_prob(acts)
    th.testing.assert_close(prior.log_prob_all(obs), expected, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(prior.log_prob(obs, acts), expected_a, atol=1e-5, rtol=1e-5)
    # not uniform: the test would be vacuous otherwise
    assert (expected[:, 0] - expected[:, 1]).abs().max() > 0.5


@pytest.mark.parametrize("task_name", ["mountaincar", "Pendulum-v1"])
def test_ppo_gaussian_log_prob_of_normalized_action_is_log_prob_of_env_action(tmp_path, task_name):
    task = get_task(task_name)
    model = onpolicy_model("ppo", env=task.make())
    path = save(model, tmp_path / "ppo.zip")
    prior = load_prior(path, task)
    assert not prior.discrete
    space = task.spaces()[1]
    n = 40
    obs = (
        np.random.default_rng(3)
        .uniform(-1, 1, size=(n, *task.spaces()[0].shape))
        .astype(np.float32)
    )
    a_norm = np.linspace(-1, 1, n, dtype=np.float32).reshape(n, 1)
    env_a = space.low + 0.5 * (a_norm + 1.0) * (space.high - space.low)  # the unscaled env action
    with th.no_grad():
        expected = model.policy.get_distribution(_t(obs)).log_prob(_t(env_a))
    got = prior.log_prob(obs, a_norm)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert th.isfinite(got).all()


# ---- SAC: tanh-squashed Gaussian ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def sac_prior(tmp_path_factory):
    model = sac_model()
    path = save(model, tmp_path_factory.mktemp("sac") / "sac.zip")
    return model, path, load_prior(path, MOUNTAINCAR)


def test_sac_log_prob_matches_actor_action_log_prob_on_sampled_actions(sac_prior):
    model, _, prior = sac_prior
    obs = _t(mountaincar_obs(256))
    th.manual_seed(0)
    with th.no_grad():
        actions, log_prob = model.actor.action_log_prob(obs)
    assert actions.abs().max() < 1.0
    th.testing.assert_close(prior.log_prob(obs, actions), log_prob, atol=1e-4, rtol=1e-5)


def test_sac_log_prob_by_hand_and_finite_at_the_bounds(sac_prior):
    model, _, prior = sac_prior
    obs = _t(mountaincar_obs(9))
    a = th.linspace(-0.95, 0.95, 9).reshape(9, 1)
    with th.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(obs)
    th.testing.assert_close(
        prior.log_prob(obs, a), squashed_gaussian_log_prob(a, mean, log_std), atol=1e-4, rtol=1e-5
    )
    edges = th.tensor([[1.0], [-1.0], [1.0], [-1.0]])
    lp = prior.log_prob(obs[:4], edges)
    assert th.isfinite(lp).all(), lp
    # at the bound: clipped just inside, so close to the density just inside the bound
    inside = prior.log_prob(obs[:4], edges * (1 - 1e-6))
    th.testing.assert_close(lp, inside, atol=1e-2, rtol=1e-3)


def test_sac_differentiable_log_prob_grads_actions_not_parameters(sac_prior):
    model, _, prior = sac_prior
    obs = _t(mountaincar_obs(8))
    a = th.linspace(-0.9, 0.9, 8).reshape(8, 1).requires_grad_(True)
    lp = prior.log_prob(obs, a, differentiable=True)
    assert lp.requires_grad
    lp.sum().backward()
    assert a.grad is not None and th.isfinite(a.grad).all() and a.grad.abs().sum() > 0
    # the gradient is d log pi / d a of the squashed Gaussian
    with th.no_grad():
        mean, log_std, _ = model.actor.get_action_dist_params(obs)
    a2 = a.detach().clone().requires_grad_(True)
    squashed_gaussian_log_prob(a2, mean, log_std).sum().backward()
    th.testing.assert_close(a.grad, a2.grad, atol=1e-3, rtol=1e-3)
    assert all(p.grad is None and not p.requires_grad for p in prior.model.policy.parameters())
    # default: no graph at all
    b = a.detach().clone().requires_grad_(True)
    assert not prior.log_prob(obs, b).requires_grad


# ---- TD3 / DDPG: only with an explicit std -----------------------------------------------------------
@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_deterministic_prior_needs_std_then_is_gaussian(tmp_path, algo):
    model = td3_model(algo)
    path = save(model, tmp_path / f"{algo}.zip")
    assert detect_algo(read_zip_data(path)) == algo
    with pytest.raises(RQError, match="--prior-std"):
        load_prior(path, MOUNTAINCAR)
    with pytest.raises(RQError, match="--prior-std"):
        load_prior(path, MOUNTAINCAR, std=0.0)
    prior = load_prior(path, MOUNTAINCAR, std=0.3)
    obs = _t(mountaincar_obs(16))
    a = th.linspace(-1, 1, 16).reshape(16, 1)
    with th.no_grad():
        mu = model.actor(obs)
    th.testing.assert_close(
        prior.log_prob(obs, a), gaussian_log_prob(a, mu, 0.3), atol=1e-5, rtol=1e-5
    )


# ---- shared properties -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["soft-dqn", "dqn", "ppo", "a2c"])
def test_log_prob_all_rows_are_distributions(tmp_path, kind):
    model = {
        "soft-dqn": lambda: soft_dqn_model(alpha=0.2, sharpen=10.0),
        "dqn": dqn_model,
        "ppo": lambda: onpolicy_model("ppo", sharpen=300.0),
        "a2c": lambda: onpolicy_model("a2c", sharpen=300.0),
    }[kind]()
    path = save(model, tmp_path / "m.zip")
    prior = load_prior(path, CARTPOLE, temperature=0.05 if kind == "dqn" else None)
    lp = prior.log_prob_all(cartpole_obs(100))
    assert lp.shape == (100, 2)
    assert th.isfinite(lp).all() and (lp <= 0).all()
    th.testing.assert_close(lp.exp().sum(dim=1), th.ones(100), atol=1e-5, rtol=0)


def test_log_prob_all_on_continuous_prior_is_an_error(sac_prior):
    with pytest.raises(RQError, match="discrete"):
        sac_prior[2].log_prob_all(mountaincar_obs(2))


def test_predict_is_the_mode_of_log_pi(tmp_path):
    model = onpolicy_model("ppo", sharpen=300.0)
    prior = load_prior(save(model, tmp_path / "ppo.zip"), CARTPOLE)
    obs = cartpole_obs(200)
    actions, _ = prior.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, prior.log_prob_all(obs).argmax(dim=1).numpy())


# ---- loading: spaces, bad files, bounds --------------------------------------------------------------
def test_space_mismatch_is_an_error(tmp_path, sac_prior):
    cart = save(soft_dqn_model(), tmp_path / "cart.zip")
    with pytest.raises(RQError, match="observation space"):
        load_prior(cart, MOUNTAINCAR)
    with pytest.raises(RQError, match="observation space"):
        load_model(cart, MOUNTAINCAR)
    # same observation shape, different action space: MountainCar-v0 is discrete
    with pytest.raises(RQError, match="action space"):
        load_prior(sac_prior[1], get_task("MountainCar-v0"))


def test_check_spaces_ignores_bounds_but_not_shapes(tmp_path):
    data = read_zip_data(save(soft_dqn_model(), tmp_path / "m.zip"))
    obs_space, act_space = CARTPOLE.spaces()
    check_spaces(data, obs_space, act_space, "x.zip")
    check_spaces(data, gym.spaces.Box(-1, 1, (4,), np.float32), act_space, "x.zip")
    with pytest.raises(RQError, match="action space"):
        check_spaces(data, obs_space, gym.spaces.Discrete(3), "x.zip")


def test_corrupt_or_missing_zip_is_an_error(tmp_path):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(RQError, match="not a readable stable-baselines3 zip"):
        load_prior(bad, CARTPOLE)
    with pytest.raises(RQError, match="not found"):
        load_prior(tmp_path / "missing.zip", CARTPOLE)
    nodata = tmp_path / "nodata.zip"
    with zipfile.ZipFile(nodata, "w") as zf:
        zf.writestr("something", "else")
    with pytest.raises(RQError, match="not a readable"):
        load_prior(nodata, CARTPOLE)
    # a zip whose policy module is unknown
    odd = tmp_path / "odd.zip"
    with zipfile.ZipFile(odd, "w") as zf:
        zf.writestr("data", json.dumps({"policy_class": {"__module__": "somewhere.else"}}))
    with pytest.raises(RQError, match="cannot tell which algorithm"):
        load_prior(odd, CARTPOLE)


class _WideBounds(gym.ObservationWrapper):
    """Same shape as CartPole's observation space, different bounds (like an older gymnasium)."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-100.0, 100.0, (4,), np.float32)

    def observation(self, observation):
        return observation


def test_zip_with_other_observation_bounds_loads_with_the_task(tmp_path):
    model = dqn_model(env=_WideBounds(CARTPOLE.make()))
    path = save(model, tmp_path / "wide.zip")
    prior = load_prior(path, CARTPOLE, temperature=0.5)
    assert prior.observation_space == CARTPOLE.spaces()[0]
    obs = cartpole_obs(16)
    with th.no_grad():
        q = model.q_net(_t(obs))
    th.testing.assert_close(
        prior.log_prob_all(obs), th.log_softmax(q / 0.5, dim=1), atol=1e-5, rtol=1e-5
    )


# ---- VecNormalize statistics -------------------------------------------------------------------------
def _vecnormalized_ppo(folder):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([CARTPOLE.make]), norm_reward=False, clip_obs=5.0)
    venv.obs_rms.mean = np.array([0.5, -1.0, 0.1, 2.0])
    venv.obs_rms.var = np.array([4.0, 0.25, 0.01, 9.0])
    model = onpolicy_model("ppo", env=venv, sharpen=300.0)
    folder.mkdir(parents=True, exist_ok=True)
    save(model, folder / "model.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    return model, venv, folder / "model.zip"


def test_vecnormalize_statistics_are_applied(tmp_path):
    model, venv, path = _vecnormalized_ppo(tmp_path / "vn")
    prior = load_prior(path, CARTPOLE)
    assert prior.obs_norm.clip_obs == 5.0
    obs = cartpole_obs(64) * 3  # some observations get clipped at +-5
    normalized = venv.normalize_obs(obs).astype(np.float32)  # SB3's own normalization
    assert np.abs(normalized).max() == pytest.approx(5.0)
    with th.no_grad():
        expected = th.log(model.policy.get_distribution(_t(normalized)).distribution.probs)
        raw = th.log(model.policy.get_distribution(_t(obs)).distribution.probs)
    got = prior.log_prob_all(obs)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert (got - raw).abs().max() > 0.1  # the statistics change the answer


def test_predict_applies_vecnormalize_statistics_too(tmp_path):
    _, _, path = _vecnormalized_ppo(tmp_path / "vn")
    prior = load_prior(path, CARTPOLE)
    obs = cartpole_obs(200)
    actions, _ = prior.predict(obs, deterministic=True)
    np.testing.assert_array_equal(actions, prior.log_prob_all(obs).argmax(dim=1).numpy())


def test_unknown_prior_algorithm_is_an_error(tmp_path):
    model = soft_dqn_model()
    with pytest.raises(RQError, match="cannot get log-probabilities"):
        PriorPolicy(model, "residual-dqn")
    with pytest.raises(RQError, match="unknown algorithm"):
        load_prior(save(model, tmp_path / "m.zip"), CARTPOLE, algo="nope")


def test_describe_names_algo_and_temperature(tmp_path):
    prior = load_prior(save(soft_dqn_model(alpha=0.25), tmp_path / "m.zip"), CARTPOLE)
    text = prior.describe()
    assert "soft-dqn" in text and "0.25" in text and "m.zip" in text


def _vecnormalized_sac(folder):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([MOUNTAINCAR.make]), norm_reward=False)
    venv.obs_rms.mean = np.array([-0.5, 0.01])
    venv.obs_rms.var = np.array([0.09, 0.0004])
    model = sac_model()
    folder.mkdir(parents=True, exist_ok=True)
    save(model, folder / "model.zip")
    venv.save(str(folder / "vecnormalize.pkl"))
    return model, venv, folder / "model.zip"


@pytest.mark.parametrize("kind", ["categorical", "squashed-gaussian"])
def test_log_prob_applies_vecnormalize_statistics_once(tmp_path, kind):
    if kind == "categorical":
        model, venv, path = _vecnormalized_ppo(tmp_path / "vn")
        task, obs = CARTPOLE, cartpole_obs(64)
        acts = th.as_tensor(np.arange(64) % 2)
    else:
        model, venv, path = _vecnormalized_sac(tmp_path / "vn")
        task, obs = MOUNTAINCAR, mountaincar_obs(64)
        acts = th.linspace(-0.9, 0.9, 64).reshape(64, 1)
    prior = load_prior(path, task)
    normalized = _t(venv.normalize_obs(obs))
    with th.no_grad():
        if kind == "categorical":
            expected = model.policy.get_distribution(normalized).log_prob(acts)
        else:
            mean, log_std, _ = model.actor.get_action_dist_params(normalized)
            expected = squashed_gaussian_log_prob(acts, mean, log_std)
    th.testing.assert_close(prior.log_prob(obs, acts), expected, atol=1e-4, rtol=1e-5)


def test_squashed_prior_log_prob_from_the_pre_tanh_action():
    """log pi(tanh(u)) from u equals the atanh route where that is exact, and stays right where
    float32's tanh rounds to 1 (the atanh route clips the action and returns another density)."""
    import tempfile
    from pathlib import Path

    import torch as th
    from fixtures import sac_model, save

    from rqcli.serialization import load_prior
    from rqcli.tasks import get_task

    with tempfile.TemporaryDirectory() as d:
        prior = load_prior(save(sac_model(seed=4), Path(d) / "sac.zip"), get_task("mountaincar"))
    obs = th.tensor([[-0.5, 0.01], [-0.3, -0.02], [0.2, 0.03]])
    params = prior.gaussian_params(obs)
    u = th.tensor([[0.3], [-1.2], [2.0]], requires_grad=True)
    direct = prior.gaussian_log_prob_pre_tanh(params, u)
    via_atanh = prior.gaussian_log_prob(params, th.tanh(u))
    th.testing.assert_close(direct, via_atanh, rtol=1e-4, atol=1e-4)
    direct.sum().backward()
    assert th.isfinite(u.grad).all()
    # far in the tail: tanh(9) == 1 in float32; the exact value is finite and much lower
    far = th.tensor([[9.0], [9.0], [9.0]])
    exact = prior.gaussian_log_prob_pre_tanh(params, far)
    clipped = prior.gaussian_log_prob(params, th.tanh(far))
    u64 = far.double()
    want = (
        -0.5 * ((u64 - params.loc.double()) / params.scale.double()) ** 2
        - th.log(params.scale.double())
        - 0.5 * th.log(th.tensor(2 * th.pi, dtype=th.float64))
        - 2 * (th.log(th.tensor(2.0, dtype=th.float64)) - u64 - th.nn.functional.softplus(-2 * u64))
    ).sum(1)
    th.testing.assert_close(exact.double(), want, rtol=1e-5, atol=1e-3)
    assert (clipped - exact).abs().min() > 1.0  # the clipped route is off by nats there
