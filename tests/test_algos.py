"""Soft DQN, residual soft DQN, residual SAC and the appendix-F baselines: targets on fixed batches.

Every target is recomputed here from its formula (method.md / the module docstrings) with the
networks' raw outputs, on a hand-built ``ReplayBufferSamples`` batch.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch as th
from fixtures import (
    cartpole_obs,
    mountaincar_obs,
    perturb,
    sac_model,
    save,
    scale_layer,
    small_net,
    soft_dqn_model,
    squashed_gaussian_log_prob,
)
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from rqcli.algos import (
    ALGOS,
    GreedyDQN,
    GreedySAC,
    KLRewardDQN,
    KLRewardSAC,
    LikelihoodRewardDQN,
    LikelihoodRewardSAC,
)
from rqcli.algos.hooked_sac import HookedSAC
from rqcli.algos.prior_carrier import read_embedded_prior
from rqcli.algos.residual_dqn import ResidualSoftDQN
from rqcli.algos.residual_sac import ResidualSAC
from rqcli.errors import RQError
from rqcli.serialization import file_hash, load_model, load_prior
from rqcli.tasks import get_task

CARTPOLE = get_task("cartpole")
MOUNTAINCAR = get_task("mountaincar")
B = 6
REWARDS = th.tensor([[0.5], [-1.0], [0.2], [0.0], [1.5], [-0.3]])
DONES = th.tensor([[0.0], [1.0], [0.0], [0.0], [1.0], [0.0]])
NSTEP = th.tensor([[0.9], [0.5], [0.99**3], [0.7], [0.8], [0.2]])


def _t(x):
    return th.as_tensor(x, dtype=th.float32)


def lse(x: th.Tensor) -> th.Tensor:
    """log sum exp over actions, row by row, in float64 numpy (independent of torch's logsumexp)."""
    a = x.detach().double().numpy()
    m = a.max(axis=1, keepdims=True)
    return th.as_tensor(m + np.log(np.exp(a - m).sum(axis=1, keepdims=True)), dtype=th.float32)


def discrete_batch(discounts=None) -> ReplayBufferSamples:
    obs = _t(cartpole_obs(B, seed=11))
    nxt = _t(cartpole_obs(B, seed=12))
    acts = th.tensor([[0], [1], [1], [0], [1], [0]])
    return ReplayBufferSamples(obs, acts, nxt, DONES.clone(), REWARDS.clone(), discounts)


def continuous_batch(discounts=None) -> ReplayBufferSamples:
    obs = _t(mountaincar_obs(B, seed=11))
    nxt = _t(mountaincar_obs(B, seed=12))
    acts = th.tensor([[-0.9], [-0.3], [0.0], [0.4], [0.8], [0.99]])
    return ReplayBufferSamples(obs, acts, nxt, DONES.clone(), REWARDS.clone(), discounts)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("algos")


@pytest.fixture(scope="module")
def dqn_prior_path(folder):
    return save(soft_dqn_model(alpha=0.5, sharpen=6.0, seed=3), folder / "soft_prior.zip")


@pytest.fixture(scope="module")
def dqn_prior(dqn_prior_path):
    return load_prior(dqn_prior_path, CARTPOLE)


@pytest.fixture(scope="module")
def sac_prior_path(folder):
    return save(sac_model(seed=3), folder / "sac_prior.zip")


@pytest.fixture(scope="module")
def sac_prior(sac_prior_path):
    return load_prior(sac_prior_path, MOUNTAINCAR)


def residual_dqn(prior, omega_prime=0.6, alpha_hat=0.8, **kw):
    model = ResidualSoftDQN(
        "MlpPolicy",
        CARTPOLE.make(),
        prior=prior,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        policy_kwargs=small_net(),
        buffer_size=100,
        learning_starts=0,
        device="cpu",
        seed=0,
        **kw,
    )
    scale_layer(model.q_net.q_net[-1], 5.0)
    perturb(model.q_net_target, 0.2)  # target != online: catches the wrong net being used
    return model


def residual_sac(prior, omega_prime=0.4, alpha_hat=0.3, cls=ResidualSAC, **kw):
    model = cls(
        "MlpPolicy",
        MOUNTAINCAR.make(),
        prior=prior,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        policy_kwargs=small_net(),
        buffer_size=100,
        learning_starts=0,
        device="cpu",
        seed=0,
        **kw,
    )
    perturb(model.critic_target, 0.2)
    return model


def fixed_next_actions(model, actions, log_probs):
    """Make ``actor.action_log_prob`` deterministic: a' and log pi_hat(a'|s') are given."""
    calls = []

    def action_log_prob(obs):
        calls.append(obs)
        return actions.clone(), log_probs.clone()

    model.actor.action_log_prob = action_log_prob
    return calls


def min_q(critic, obs, actions):
    """min_i Q_i(s, a) from the critic's raw q-networks (flat observations: features = obs)."""
    x = th.cat([obs, actions], dim=1)
    return th.min(th.cat([q(x) for q in critic.q_networks], dim=1), dim=1, keepdim=True)[0]


# ---- soft DQN ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("nstep", [False, True])
def test_soft_dqn_td_target(nstep):
    model = soft_dqn_model(alpha=0.7, sharpen=5.0)
    perturb(model.q_net_target, 0.2)
    batch = discrete_batch(NSTEP if nstep else None)
    disc = NSTEP if nstep else model.gamma
    with th.no_grad():
        qt = model.q_net_target(batch.next_observations)
        got = model.td_target(batch, batch.discounts if nstep else model.gamma)
    # y = r + gamma (1 - d) alpha logsumexp(Q_target(s') / alpha)
    expected = REWARDS + disc * (1 - DONES) * 0.7 * lse(qt / 0.7)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert got[1, 0] == REWARDS[1, 0] and got[4, 0] == REWARDS[4, 0]  # done: reward only


def test_soft_dqn_action_logits_and_predict():
    model = soft_dqn_model(alpha=0.25, sharpen=5.0)
    obs = cartpole_obs(50)
    with th.no_grad():
        q = model.q_net(_t(obs))
    th.testing.assert_close(model.action_logits(_t(obs)), q / 0.25)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], q.argmax(dim=1).numpy()
    )
    single, _ = model.predict(obs[0], deterministic=True)
    assert np.ndim(single) == 0 and int(single) == int(q[0].argmax())


def _spy_train(model, batch):
    """Run ``model.train(1)`` on ``batch`` and return the discounts its td_target hook received."""
    model.set_logger(configure(None, [""]))
    model.replay_buffer.sample = lambda *a, **k: batch
    seen = []
    original = model.td_target

    def spy(replay_data, discounts, *rest):
        seen.append(discounts)
        return original(replay_data, discounts, *rest)

    model.td_target = spy
    model.train(gradient_steps=1, batch_size=B)
    return seen


@pytest.mark.parametrize("nstep", [False, True])
def test_train_loops_pass_per_sample_discounts(nstep, sac_prior):
    batch = discrete_batch(NSTEP if nstep else None)
    seen = _spy_train(soft_dqn_model(), batch)
    assert len(seen) == 1
    if nstep:
        assert seen[0] is NSTEP
    else:
        assert seen[0] == pytest.approx(0.99)
    cbatch = continuous_batch(NSTEP if nstep else None)
    seen = _spy_train(residual_sac(sac_prior), cbatch)
    if nstep:
        assert seen[0] is NSTEP
    else:
        assert seen[0] == pytest.approx(0.99)


def test_soft_dqn_train_step_moves_q_towards_target():
    model = soft_dqn_model(alpha=0.5, learning_rate=1e-2)
    batch = discrete_batch()
    model.target_update_interval = 10**9
    model.set_logger(configure(None, [""]))
    model.replay_buffer.sample = lambda *a, **k: batch
    with th.no_grad():
        target = model.td_target(batch, model.gamma)

    def err():
        with th.no_grad():
            q = th.gather(model.q_net(batch.observations), 1, batch.actions)
        return (q - target).abs().mean().item()

    before = err()
    model.train(gradient_steps=20, batch_size=B)
    assert err() < before


# ---- residual soft DQN ------------------------------------------------------------------------------
@pytest.mark.parametrize("nstep", [False, True])
def test_residual_dqn_td_target(dqn_prior, nstep):
    model = residual_dqn(dqn_prior, omega_prime=0.6, alpha_hat=0.8)
    batch = discrete_batch(NSTEP if nstep else None)
    disc = NSTEP if nstep else model.gamma
    with th.no_grad():
        qt = model.q_net_target(batch.next_observations)
        log_pi = dqn_prior.log_prob_all(batch.next_observations)
        got = model.td_target(batch, batch.discounts if nstep else model.gamma)
    # y = r_R + gamma (1-d) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)
    expected = REWARDS + disc * (1 - DONES) * 0.8 * lse((qt + 0.6 * log_pi) / 0.8)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    # the prior term really is in there: without it the target is different
    without = REWARDS + disc * (1 - DONES) * 0.8 * lse(qt / 0.8)
    assert (got - without).abs().max() > 1e-2


def test_residual_dqn_deterministic_action_is_argmax_of_q_plus_prior_term(dqn_prior):
    model = residual_dqn(dqn_prior, omega_prime=1.0, alpha_hat=0.5)
    obs = cartpole_obs(300, seed=5)
    with th.no_grad():
        q = model.q_net(_t(obs))
        lp = dqn_prior.log_prob_all(obs)
    # pick omega' so both terms matter
    model.omega_prime = float(
        (q[:, 0] - q[:, 1]).abs().median() / (lp[:, 0] - lp[:, 1]).abs().median()
    )
    actions, _ = model.predict(obs, deterministic=True)
    expected = (q + model.omega_prime * lp).argmax(dim=1).numpy()
    np.testing.assert_array_equal(actions, expected)
    assert (expected != q.argmax(dim=1).numpy()).any()
    assert (expected != lp.argmax(dim=1).numpy()).any()


def test_residual_dqn_samples_pi_hat(dqn_prior):
    model = residual_dqn(dqn_prior, omega_prime=0.6, alpha_hat=0.8)
    assert model.exploration_rate == 0.0
    obs = np.repeat(cartpole_obs(1, seed=9), 4000, axis=0)
    with th.no_grad():
        p = th.softmax(
            (model.q_net(_t(obs[:1])) + 0.6 * dqn_prior.log_prob_all(obs[:1])) / 0.8, dim=1
        )[0, 1].item()
    np.random.seed(0)
    th.manual_seed(0)
    actions, _ = model.predict(obs, deterministic=False)
    freq = float(np.mean(actions == 1))
    assert abs(freq - p) < 4 * np.sqrt(p * (1 - p) / 4000) + 1e-3, (freq, p)


def test_residual_dqn_with_zero_q_and_omega_equal_alpha_hat_is_the_prior(dqn_prior):
    model = residual_dqn(dqn_prior, omega_prime=0.7, alpha_hat=0.7)
    with th.no_grad():
        model.q_net.q_net[-1].weight.zero_()
        model.q_net.q_net[-1].bias.zero_()
    obs = cartpole_obs(100)
    with th.no_grad():
        probs = th.softmax(model.action_logits(_t(obs)), dim=1)
    th.testing.assert_close(probs, dqn_prior.log_prob_all(obs).exp(), atol=1e-6, rtol=1e-5)
    np.testing.assert_array_equal(
        model.predict(obs, deterministic=True)[0], dqn_prior.log_prob_all(obs).argmax(dim=1).numpy()
    )


def test_residual_dqn_without_prior_is_a_clear_error():
    model = ResidualSoftDQN(
        "MlpPolicy",
        CARTPOLE.make(),
        prior=None,
        policy_kwargs=small_net(),
        buffer_size=10,
        device="cpu",
    )
    with pytest.raises(RQError, match="no prior"):
        model.predict(cartpole_obs(2), deterministic=True)


# ---- residual SAC -----------------------------------------------------------------------------------
NEXT_A = th.tensor([[-0.8], [0.1], [0.5], [-0.2], [0.95], [0.3]])
NEXT_LP = th.tensor([[-0.4], [0.3], [-1.2], [0.0], [0.8], [-0.1]])


@pytest.mark.parametrize("nstep", [False, True])
def test_residual_sac_td_target(sac_prior, nstep):
    model = residual_sac(sac_prior, omega_prime=0.4)
    calls = fixed_next_actions(model, NEXT_A, NEXT_LP)
    batch = continuous_batch(NSTEP if nstep else None)
    model.prepare_batch(batch)  # the train loop's once-per-batch prior pass
    disc = NSTEP if nstep else model.gamma
    ent = th.tensor(0.3)
    with th.no_grad():
        got = model.td_target(batch, batch.discounts if nstep else model.gamma, ent)
        q = min_q(model.critic_target, batch.next_observations, NEXT_A)
        log_pi = sac_prior.log_prob(batch.next_observations, NEXT_A).reshape(-1, 1)
    assert calls and th.equal(calls[0], batch.next_observations)  # a' ~ pi_hat(.|s')
    # y = r_R + gamma (1-d) (min_i Q_target_i(s',a') + omega' log pi(a'|s') - alpha_hat log pi_hat(a'|s'))
    expected = REWARDS + disc * (1 - DONES) * (q + 0.4 * log_pi - 0.3 * NEXT_LP)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    with th.no_grad():
        online = min_q(model.critic, batch.next_observations, NEXT_A)
    assert (online - q).abs().max() > 1e-3  # the target critic, not the online one, was used


def test_residual_sac_td_target_with_sampled_actions_is_reproducible(sac_prior):
    model = residual_sac(sac_prior)
    batch = continuous_batch()
    model.prepare_batch(batch)
    ent = th.tensor(0.3)
    with th.no_grad():
        th.manual_seed(123)
        got = model.td_target(batch, model.gamma, ent)
        th.manual_seed(123)
        a2, lp2 = model.actor.action_log_prob(batch.next_observations)
        q = min_q(model.critic_target, batch.next_observations, a2)
        log_pi = sac_prior.log_prob(batch.next_observations, a2).reshape(-1, 1)
    expected = REWARDS + model.gamma * (1 - DONES) * (q + 0.4 * log_pi - 0.3 * lp2.reshape(-1, 1))
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_residual_sac_actor_objective_and_its_gradient(sac_prior):
    model = residual_sac(sac_prior, omega_prime=0.4)
    obs = _t(mountaincar_obs(B, seed=7))
    actions = th.tensor([[-0.7], [-0.2], [0.0], [0.3], [0.6], [0.9]], requires_grad=True)
    log_prob = th.tensor([[0.1], [-0.5], [0.2], [0.9], [-1.0], [0.4]])
    ent = th.tensor(0.3)
    model.prepare_batch(
        ReplayBufferSamples(obs, actions.detach(), _t(mountaincar_obs(B, seed=8)), DONES, REWARDS)
    )
    got = model.actor_objective(obs, actions, log_prob, ent)
    got.backward()
    # alpha_hat log pi_hat - min_i Q_i(s,a) - omega' log pi(a|s), log pi written out by hand
    with th.no_grad():
        mean, log_std, _ = sac_prior.model.actor.get_action_dist_params(obs)
    a2 = actions.detach().clone().requires_grad_(True)
    hand_log_pi = squashed_gaussian_log_prob(a2, mean, log_std).reshape(-1, 1)
    expected = (0.3 * log_prob - min_q(model.critic, obs, a2) - 0.4 * hand_log_pi).mean()
    expected.backward()
    th.testing.assert_close(got, expected, atol=1e-4, rtol=1e-5)
    # d/da includes -omega' d log pi / d a: the prior term is differentiable w.r.t. the action
    th.testing.assert_close(actions.grad, a2.grad, atol=1e-4, rtol=1e-3)
    assert all(p.grad is None for p in sac_prior.model.policy.parameters())


def test_residual_sac_warm_start_scales_omega_before_warmstart_steps_only(sac_prior):
    model = residual_sac(sac_prior, omega_prime=0.2, warmstart_steps=100, warmstart_scale=10.0)
    fixed_next_actions(model, NEXT_A, NEXT_LP)
    batch = continuous_batch()
    model.prepare_batch(batch)
    ent = th.tensor(0.3)
    targets, objectives = {}, {}
    obs = batch.observations
    log_prob = NEXT_LP
    for step in (0, 99, 100, 5000):
        model.num_timesteps = step
        with th.no_grad():
            targets[step] = model.td_target(batch, model.gamma, ent)
            objectives[step] = model.actor_objective(obs, NEXT_A, log_prob, ent)
    model.num_timesteps = 0
    assert model.effective_omega_prime == pytest.approx(2.0)
    model.num_timesteps = 99
    assert model.effective_omega_prime == pytest.approx(2.0)
    model.num_timesteps = 100
    assert model.effective_omega_prime == pytest.approx(0.2)
    th.testing.assert_close(targets[0], targets[99])
    th.testing.assert_close(targets[100], targets[5000])
    log_pi_next = sac_prior.log_prob(batch.next_observations, NEXT_A).reshape(-1, 1)
    th.testing.assert_close(
        targets[0] - targets[100],
        model.gamma * (1 - DONES) * (2.0 - 0.2) * log_pi_next,
        atol=1e-5,
        rtol=1e-4,
    )
    log_pi = sac_prior.log_prob(obs, NEXT_A).reshape(-1, 1)
    th.testing.assert_close(
        objectives[0] - objectives[100], -(2.0 - 0.2) * log_pi.mean(), atol=1e-5, rtol=1e-4
    )
    # no warm start: the same at every step
    plain = residual_sac(sac_prior, omega_prime=0.2)
    plain.num_timesteps = 0
    assert plain.effective_omega_prime == pytest.approx(0.2)


def test_residual_sac_without_prior_is_a_clear_error():
    model = ResidualSAC(
        "MlpPolicy",
        MOUNTAINCAR.make(),
        prior=None,
        policy_kwargs=small_net(),
        buffer_size=10,
        device="cpu",
    )
    with pytest.raises(RQError, match="no prior"):
        model.prepare_batch(continuous_batch())


def test_hooked_sac_train_step_is_sb3_sac_train_step():
    """HookedSAC rewrites SB3's SAC.train with hooks: one gradient step must be identical."""
    from stable_baselines3.common.utils import set_random_seed

    models = []
    for cls in (SAC, HookedSAC):
        set_random_seed(0)
        m = cls(
            "MlpPolicy",
            MOUNTAINCAR.make(),
            seed=0,
            device="cpu",
            policy_kwargs=small_net(),
            buffer_size=100,
            learning_starts=0,
        )
        m.set_logger(configure(None, [""]))
        models.append(m)
    models[1].policy.load_state_dict(models[0].policy.state_dict())
    rng = np.random.default_rng(0)
    for _ in range(20):
        o, o2 = (
            mountaincar_obs(1, seed=int(rng.integers(1e6))),
            mountaincar_obs(1, seed=int(rng.integers(1e6))),
        )
        a = rng.uniform(-1, 1, (1, 1)).astype(np.float32)
        r = np.array([rng.normal()])
        for m in models:
            m.replay_buffer.add(o, o2, a, r, np.array([False]), [{}])
    for m in models:
        np.random.seed(1)
        th.manual_seed(1)
        m.train(gradient_steps=3, batch_size=8)
    assert (
        models[0].policy.state_dict()["critic.qf0.0.weight"]
        != models[0].critic_target.qf0[0].weight
    ).any()
    for (k, v), (k2, v2) in zip(
        models[0].policy.state_dict().items(), models[1].policy.state_dict().items(), strict=True
    ):
        assert k == k2
        th.testing.assert_close(v, v2, msg=k)
    th.testing.assert_close(models[0].log_ent_coef, models[1].log_ent_coef)


# ---- baselines (appendix F) -------------------------------------------------------------------------
def test_greedy_dqn_target_and_policy(dqn_prior):
    model = _baseline_dqn(GreedyDQN, dqn_prior)
    batch = discrete_batch()
    lam, a_hat = 0.6, 0.8
    with th.no_grad():
        got = model.td_target(batch, model.gamma)
        q2 = model.q_net_target(batch.next_observations).double()
        lp2 = dqn_prior.log_prob_all(batch.next_observations).double()
        # pi~ = exp((Q~ + lambda log pi) / (alpha_hat + lambda)), normalized
        z = (q2 + lam * lp2) / (a_hat + lam)
        pi_t = th.exp(z - z.max(dim=1, keepdim=True)[0])
        pi_t = pi_t / pi_t.sum(dim=1, keepdim=True)
        # Q~ <- r_R + gamma E_{a'~pi~}[Q~(s',a') - alpha_hat log pi~(a'|s')]
        v2 = (pi_t * (q2 - a_hat * th.log(pi_t))).sum(dim=1, keepdim=True)
        expected = (REWARDS.double() + model.gamma * (1 - DONES.double()) * v2).float()
        obs = _t(cartpole_obs(20))
        logits = model.action_logits(obs)
        expected_logits = (model.q_net(obs) + lam * dqn_prior.log_prob_all(obs)) / (a_hat + lam)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(logits, expected_logits, atol=1e-6, rtol=1e-5)


def _baseline_dqn(cls, prior):
    model = cls(
        "MlpPolicy",
        CARTPOLE.make(),
        prior=prior,
        omega_prime=0.6,
        alpha_hat=0.8,
        policy_kwargs=small_net(),
        buffer_size=100,
        device="cpu",
        seed=0,
    )
    perturb(model.q_net_target, 0.3)
    return model


def test_likelihood_and_kl_reward_dqn_targets(dqn_prior):
    batch = discrete_batch()
    obs, acts = batch.observations, batch.actions
    with th.no_grad():
        log_pi_a = dqn_prior.log_prob_all(obs).gather(1, acts)
    lik = _baseline_dqn(LikelihoodRewardDQN, dqn_prior)
    with th.no_grad():
        soft_v = 0.8 * lse(lik.q_net_target(batch.next_observations) / 0.8)
        # RL on r_R + omega' log pi(a|s): the bonus is on this step's reward, not discounted
        expected = REWARDS + 0.6 * log_pi_a + lik.gamma * (1 - DONES) * soft_v
        got = lik.td_target(batch, lik.gamma)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)

    kl = _baseline_dqn(KLRewardDQN, dqn_prior)
    with th.no_grad():
        soft_v = 0.8 * lse(kl.q_net_target(batch.next_observations) / 0.8)
        log_cur = th.log_softmax(kl.q_net(obs) / 0.8, dim=1).gather(1, acts)
        # RL on r_R - beta log(pi_current(a|s) / pi(a|s)), beta = omega'
        expected = REWARDS - 0.6 * (log_cur - log_pi_a) + kl.gamma * (1 - DONES) * soft_v
        got = kl.td_target(batch, kl.gamma)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_likelihood_and_kl_reward_sac_targets(sac_prior):
    batch = continuous_batch()
    ent = th.tensor(0.3)
    obs, acts = batch.observations, batch.actions
    with th.no_grad():
        log_pi_a = sac_prior.log_prob(obs, acts).reshape(-1, 1)

    lik = residual_sac(sac_prior, cls=LikelihoodRewardSAC, omega_prime=0.4)
    fixed_next_actions(lik, NEXT_A, NEXT_LP)
    with th.no_grad():
        soft_v = min_q(lik.critic_target, batch.next_observations, NEXT_A) - 0.3 * NEXT_LP
        expected = REWARDS + 0.4 * log_pi_a + lik.gamma * (1 - DONES) * soft_v
        got = lik.td_target(batch, lik.gamma, ent)
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)

    kl = residual_sac(sac_prior, cls=KLRewardSAC, omega_prime=0.4)
    fixed_next_actions(kl, NEXT_A, NEXT_LP)
    with th.no_grad():
        soft_v = min_q(kl.critic_target, batch.next_observations, NEXT_A) - 0.3 * NEXT_LP
        mean, log_std, _ = kl.actor.get_action_dist_params(obs)
        log_cur = squashed_gaussian_log_prob(
            acts.clamp(-1 + 1e-6, 1 - 1e-6), mean, log_std
        ).reshape(-1, 1)
        expected = REWARDS - 0.4 * (log_cur - log_pi_a) + kl.gamma * (1 - DONES) * soft_v
        got = kl.td_target(batch, kl.gamma, ent)
    th.testing.assert_close(got, expected, atol=1e-3, rtol=1e-4)


def test_greedy_sac_actor_objective(sac_prior):
    model = residual_sac(sac_prior, cls=GreedySAC, omega_prime=0.4)
    obs = _t(mountaincar_obs(B, seed=7))
    actions = th.tensor([[-0.7], [-0.2], [0.0], [0.3], [0.6], [0.9]])
    log_prob = th.tensor([[0.1], [-0.5], [0.2], [0.9], [-1.0], [0.4]])
    with th.no_grad():
        got = model.actor_objective(obs, actions, log_prob, th.tensor(0.3))
        log_pi = sac_prior.log_prob(obs, actions).reshape(-1, 1)
        # E[(alpha_hat + lambda) log pi~ - Q~ - lambda log pi]
        expected = (
            (0.3 + 0.4) * log_prob - min_q(model.critic, obs, actions) - 0.4 * log_pi
        ).mean()
    th.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


# ---- save / load: predictions and the embedded prior ------------------------------------------------
SAVE_CASES = [n for n in ALGOS if n.startswith(("residual-", "greedy-", "kl-", "likelihood-"))]


@pytest.mark.parametrize("name", SAVE_CASES)
def test_save_load_keeps_predictions_and_embedded_prior(
    tmp_path, name, dqn_prior, dqn_prior_path, sac_prior, sac_prior_path
):
    discrete = name.endswith("-dqn")
    prior, prior_path = (dqn_prior, dqn_prior_path) if discrete else (sac_prior, sac_prior_path)
    task = CARTPOLE if discrete else MOUNTAINCAR
    cls = ALGOS[name]
    model = cls(
        "MlpPolicy",
        task.make(),
        prior=prior,
        omega_prime=0.35,
        alpha_hat=0.45,
        policy_kwargs=small_net(),
        buffer_size=100,
        device="cpu",
        seed=0,
    )
    obs = cartpole_obs(64) if discrete else mountaincar_obs(64)
    before, _ = model.predict(obs, deterministic=True)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = load_model(path, task)
    assert type(loaded) is cls and loaded.rq_loaded_algo == name
    assert loaded.omega_prime == pytest.approx(0.35)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], before, atol=1e-6)
    # the embedded prior is the prior file, byte for byte
    assert loaded.prior is not None and loaded.prior.algo == prior.algo
    assert loaded.prior_hash == file_hash(prior_path)
    assert read_embedded_prior(path)[1]["sha256"] == file_hash(prior_path)
    assert read_embedded_prior(path)[0] == prior_path.read_bytes()
    if discrete:
        assert loaded.alpha_hat == pytest.approx(0.45)
        assert loaded.prior.temperature == pytest.approx(prior.temperature)
        th.testing.assert_close(loaded.prior.log_prob_all(obs), prior.log_prob_all(obs))
    else:
        assert float(loaded.ent_coef_tensor) == pytest.approx(0.45)
        acts = np.linspace(-1, 1, 64, dtype=np.float32).reshape(64, 1)
        th.testing.assert_close(loaded.prior.log_prob(obs, acts), prior.log_prob(obs, acts))
    # ... and a second save of the loaded model keeps it
    loaded.save(tmp_path / "again.zip")
    assert load_model(tmp_path / "again.zip", task).prior_hash == file_hash(prior_path)
    # saving to a binary file object embeds the prior too (it used to be skipped silently)
    buffer = io.BytesIO()
    loaded.save(buffer)
    (tmp_path / "from_buffer.zip").write_bytes(buffer.getvalue())
    assert load_model(tmp_path / "from_buffer.zip", task).prior_hash == file_hash(prior_path)
    # plain SB3 loading refuses the zip, naming rq; a model without its prior says the same
    with pytest.raises(ImportError, match="rqcli.load_model"):
        cls.load(path)
    bare = cls("MlpPolicy", task.make(), prior=None, policy_kwargs=small_net(), buffer_size=100)
    with pytest.raises(RQError, match="rqcli.load_model"):
        bare.require_prior()


def test_embedded_td3_prior_keeps_its_std(tmp_path):
    from fixtures import td3_model

    prior_path = save(td3_model(), tmp_path / "td3.zip")
    prior = load_prior(prior_path, MOUNTAINCAR, std=0.25)
    model = residual_sac(prior)
    model.save(tmp_path / "model.zip")
    loaded = load_model(tmp_path / "model.zip", MOUNTAINCAR)
    assert loaded.prior.algo == "td3" and loaded.prior.std == pytest.approx(0.25)
    obs, acts = mountaincar_obs(16), np.linspace(-1, 1, 16, dtype=np.float32).reshape(16, 1)
    th.testing.assert_close(loaded.prior.log_prob(obs, acts), prior.log_prob(obs, acts))


def test_embedded_prior_keeps_vecnormalize_statistics(tmp_path):
    from fixtures import onpolicy_model
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([CARTPOLE.make]), norm_reward=False)
    venv.obs_rms.mean = np.array([0.5, -1.0, 0.1, 2.0])
    venv.obs_rms.var = np.array([4.0, 0.25, 0.01, 9.0])
    prior_model = onpolicy_model("ppo", env=venv, sharpen=300.0)
    (tmp_path / "prior").mkdir()
    prior_path = save(prior_model, tmp_path / "prior" / "model.zip")
    venv.save(str(tmp_path / "prior" / "vecnormalize.pkl"))
    prior = load_prior(prior_path, CARTPOLE)
    assert prior.obs_norm is not None
    model = residual_dqn(prior)
    model.save(tmp_path / "model.zip")
    loaded = load_model(tmp_path / "model.zip", CARTPOLE)
    obs = cartpole_obs(64)
    th.testing.assert_close(loaded.prior.log_prob_all(obs), prior.log_prob_all(obs))


def test_weights_only_fallback_keeps_the_embedded_prior(tmp_path, dqn_prior, dqn_prior_path):
    import zipfile

    model = residual_dqn(dqn_prior, omega_prime=0.5, alpha_hat=0.5)
    model.save(tmp_path / "model.zip")
    broken = (
        tmp_path / "broken.zip"
    )  # an optimizer state this torch can't read: weights-only fallback
    with zipfile.ZipFile(tmp_path / "model.zip") as zi, zipfile.ZipFile(broken, "w") as zo:
        for name in zi.namelist():
            zo.writestr(name, b"not a torch file" if "optimizer" in name else zi.read(name))
    loaded = load_model(broken, CARTPOLE)
    assert getattr(loaded, "rq_weights_only", None)  # the fallback was taken
    assert loaded.prior is not None and loaded.prior_hash == file_hash(dqn_prior_path)
    obs = cartpole_obs(32)
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_the_log_pi_cache_matches_direct_log_pi_with_wraparound_and_several_envs():
    """Cached log pi(.|s') of sampled rows == log pi computed on the sampled s' directly,
    after the buffer wrapped around, with 3 envs, and while new rows arrive between samples."""
    import gymnasium as gym

    from rqcli.algos.residual_dqn import PriorLogProbReplayBuffer

    obs_space = gym.spaces.Box(-10, 10, (4,), np.float32)
    buf = PriorLogProbReplayBuffer(30, obs_space, gym.spaces.Discrete(2), device="cpu", n_envs=3)
    w = th.tensor([[1.0, -2.0], [0.5, 0.3], [-1.0, 0.2], [0.1, 0.7]])

    def log_pi_all(obs):  # any fixed function of s' will do
        return th.log_softmax(th.as_tensor(obs, dtype=th.float32) @ w, dim=1)

    rng = np.random.default_rng(0)
    np.random.seed(0)
    for step in range(27):  # 2.7 times around a 10-row buffer (30 transitions / 3 envs)
        o, o2 = rng.normal(size=(3, 4)), rng.normal(size=(3, 4))
        buf.add(o, o2, rng.integers(0, 2, size=(3, 1)), rng.normal(size=3), np.zeros(3), [{}] * 3)
        if step % 4 == 3:
            buf.refresh(log_pi_all)
            samples = buf.sample(64)
            cached_samples, cached = buf.last_sample
            assert cached_samples is samples
            th.testing.assert_close(cached, log_pi_all(samples.next_observations))
    assert buf.full and buf.pos == 7
