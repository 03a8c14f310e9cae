"""Exactness of residual soft value iteration on random finite MDPs (method.md, sanity facts)."""

import itertools

import numpy as np
import pytest

from rqcli.errors import RQError
from rqcli.tabular import (
    greedy_customized_policy,
    logsumexp,
    random_mdp,
    residual_soft_value_iteration,
    soft_value_iteration,
)

TOL = 1e-8


def _bellman_residual(P, r, gamma, alpha, q):
    v = alpha * logsumexp(q / alpha, axis=1)
    return np.max(np.abs(r + gamma * P @ v - q))


def test_logsumexp_is_stable():
    x = np.array([[1000.0, 1000.0], [-1000.0, -np.inf], [-np.inf, -np.inf]])
    out = logsumexp(x, axis=1)
    assert out[0] == pytest.approx(1000.0 + np.log(2.0))
    assert out[1] == pytest.approx(-1000.0)
    assert np.isneginf(out[2])


@pytest.mark.parametrize("gamma", [0.5, 0.9, 0.95])
def test_soft_value_iteration_is_a_fixed_point(gamma):
    rng = np.random.default_rng(0)
    P, r = random_mdp(20, 4, rng)
    q, v, pi = soft_value_iteration(P, r, gamma, alpha=0.7)
    assert _bellman_residual(P, r, gamma, 0.7, q) < 1e-10
    np.testing.assert_allclose(pi.sum(axis=1), 1.0, atol=1e-12)
    # alpha log pi = Q - V
    np.testing.assert_allclose(0.7 * np.log(pi), q - v[:, None], atol=1e-10)


CASES = list(
    itertools.product(
        [0.5, 0.9, 0.95],  # gamma
        [0.3, 1.0, 2.0],  # alpha (prior temperature)
        [0.5, 1.0, 3.0],  # alpha_hat
        [0.5, 1.0, 2.0],  # omega
    )
)


@pytest.mark.parametrize("gamma,alpha,alpha_hat,omega", CASES)
def test_residual_iteration_is_exact(gamma, alpha, alpha_hat, omega):
    seed = CASES.index((gamma, alpha, alpha_hat, omega))
    rng = np.random.default_rng(seed)
    n_states, n_actions = 24, 5
    P, r = random_mdp(n_states, n_actions, rng)
    r_R = rng.uniform(-1.0, 1.0, size=(n_states, n_actions))

    q_star, _, pi = soft_value_iteration(P, r, gamma, alpha)
    q_hat, _, pi_full = soft_value_iteration(P, omega * r + r_R, gamma, alpha_hat)
    q_r, pi_hat = residual_soft_value_iteration(P, r_R, np.log(pi), gamma, alpha_hat, omega * alpha)

    # Q_R = Q_hat - omega Q*, and pi_hat is the soft-optimal policy of omega r + r_R
    assert np.max(np.abs(q_r - (q_hat - omega * q_star))) <= TOL
    assert np.max(np.abs(pi_hat - pi_full)) <= TOL


@pytest.mark.parametrize(
    "gamma,alpha,alpha_hat", [(0.5, 1.0, 1.0), (0.9, 0.3, 2.0), (0.95, 2.0, 0.5)]
)
def test_zero_addon_reproduces_prior(gamma, alpha, alpha_hat):
    rng = np.random.default_rng(7)
    P, r = random_mdp(20, 4, rng)
    _, _, pi = soft_value_iteration(P, r, gamma, alpha)
    q_r, pi_hat = residual_soft_value_iteration(
        P, np.zeros_like(r), np.log(pi), gamma, alpha_hat, alpha_hat
    )
    assert np.max(np.abs(q_r)) <= TOL
    assert np.max(np.abs(pi_hat - pi)) <= TOL


def test_zero_probability_actions_get_zero_probability():
    rng = np.random.default_rng(3)
    P, r = random_mdp(20, 4, rng)
    log_pi = np.log(np.full((20, 4), 1 / 3))
    log_pi[:, 0] = -np.inf
    _, pi_hat = residual_soft_value_iteration(P, r, log_pi, 0.9, 1.0, 1.0)
    assert np.all(pi_hat[:, 0] == 0.0)
    np.testing.assert_allclose(pi_hat.sum(axis=1), 1.0, atol=1e-12)


def test_greedy_differs_from_exact():
    # Appendix F.1: summing the soft Q of r_R alone with the prior is a greedy approximation.
    rng = np.random.default_rng(11)
    gamma, alpha, alpha_hat, omega = 0.9, 1.0, 1.0, 1.0
    P, r = random_mdp(20, 4, rng)
    r_R = 2.0 * rng.uniform(-1.0, 1.0, size=r.shape)
    _, _, pi = soft_value_iteration(P, r, gamma, alpha)
    _, _, pi_full = soft_value_iteration(P, omega * r + r_R, gamma, alpha_hat)
    pi_greedy = greedy_customized_policy(P, r_R, np.log(pi), gamma, alpha_hat, lam=omega * alpha)
    np.testing.assert_allclose(pi_greedy.sum(axis=1), 1.0, atol=1e-12)
    assert np.max(np.abs(pi_greedy - pi_full)) > 1e-2


def test_random_mdp_shapes():
    P, r = random_mdp(21, 4, np.random.default_rng(0))
    assert P.shape == (21, 4, 21) and r.shape == (21, 4)
    np.testing.assert_allclose(P.sum(axis=2), 1.0, atol=1e-12)


def test_bad_inputs_raise_rqerror():
    rng = np.random.default_rng(0)
    P, r = random_mdp(5, 2, rng)
    log_pi = np.log(np.full((5, 2), 0.5))
    with pytest.raises(RQError, match="gamma"):
        soft_value_iteration(P, r, 1.0, 1.0)
    with pytest.raises(RQError, match="alpha"):
        soft_value_iteration(P, r, 0.9, 0.0)
    with pytest.raises(RQError, match="shape"):
        soft_value_iteration(P[:, :, :4], r, 0.9, 1.0)
    with pytest.raises(RQError, match="shape"):
        residual_soft_value_iteration(P, r, log_pi[:, :1], 0.9, 1.0, 1.0)
    with pytest.raises(RQError, match="probability distribution"):
        soft_value_iteration(2 * P, r, 0.9, 1.0)
    with pytest.raises(RQError, match="finite"):
        soft_value_iteration(P, np.full_like(r, np.nan), 0.9, 1.0)
    with pytest.raises(RQError, match="converge"):
        soft_value_iteration(P, r, 0.99, 1.0, max_iter=3)
    with pytest.raises(RQError, match="at least one"):
        random_mdp(0, 2, rng)


def test_the_deep_residual_target_reaches_residual_soft_value_iteration():
    """Fitted Q iteration with ResidualSoftDQN's own ``td_target`` and a tabular network (one-hot
    states, a linear layer = the table) converges to rqcli.tabular's residual soft VI."""
    import gymnasium as gym
    import torch as th
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    from rqcli.algos import ResidualSoftDQN
    from rqcli.algos.soft_dqn import SoftDQN
    from rqcli.priors import PriorPolicy

    S, A, gamma, alpha, alpha_hat, omega_prime = 6, 3, 0.9, 0.7, 0.7, 0.7
    rng = np.random.default_rng(3)
    P, r = random_mdp(S, A, rng)
    r_R = rng.uniform(-1, 1, size=(S, A))
    _, _, pi = soft_value_iteration(P, r, gamma, alpha)
    log_pi = np.log(pi)

    class OneHot(gym.Env):
        observation_space = gym.spaces.Box(0.0, 1.0, (S,), np.float32)
        action_space = gym.spaces.Discrete(A)

        def reset(self, seed=None, options=None):
            return np.eye(S, dtype=np.float32)[0], {}

        def step(self, action):
            return np.eye(S, dtype=np.float32)[0], 0.0, False, False, {}

    def tabular(model, table):
        with th.no_grad():
            layer = model.q_net.q_net[-1]
            layer.weight.copy_(th.as_tensor(table.T, dtype=th.float32))
            layer.bias.zero_()

    kw = dict(policy_kwargs=dict(net_arch=[]), device="cpu", buffer_size=10)
    prior_model = SoftDQN("MlpPolicy", OneHot(), alpha=alpha, **kw)
    tabular(prior_model, alpha * log_pi)  # soft-DQN prior: log pi = log_softmax(Q / alpha)
    prior = PriorPolicy(prior_model, "soft-dqn")
    model = ResidualSoftDQN(
        "MlpPolicy", OneHot(), prior=prior, omega_prime=omega_prime, alpha_hat=alpha_hat, **kw
    )

    # every (s, a, s') once; the target of (s, a) is the P-weighted mean over s'
    s, a, s2 = (g.ravel() for g in np.meshgrid(range(S), range(A), range(S), indexing="ij"))
    eye = th.eye(S)  # SB3 feeds float32 observations to its networks
    batch = ReplayBufferSamples(
        observations=eye[s],
        actions=th.as_tensor(a).reshape(-1, 1),
        next_observations=eye[s2],
        dones=th.zeros(len(s), 1),
        rewards=th.as_tensor(r_R[s, a], dtype=th.float32).reshape(-1, 1),
    )
    weights = P[s, a, s2]
    q = np.zeros((S, A))
    for _ in range(400):
        with th.no_grad():
            model.q_net_target.q_net[-1].weight.copy_(th.as_tensor(q.T, dtype=th.float32))
            model.q_net_target.q_net[-1].bias.zero_()
            y = model.td_target(batch, gamma).double().numpy().ravel()
        q_new = np.zeros((S, A))
        np.add.at(q_new, (s, a), weights * y)
        if np.max(np.abs(q_new - q)) < 1e-12:
            break
        q = q_new
    q_exact, _ = residual_soft_value_iteration(P, r_R, log_pi, gamma, alpha_hat, omega_prime)
    assert np.max(np.abs(q - q_exact)) < 1e-6  # measured 8.8e-7: the float32 floor of SB3's nets
