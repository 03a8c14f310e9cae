"""Residual soft Q-learning (docs/method.md, "Residual soft Q-learning"): a subclass of soft DQN.

Learns the residual Q_R = Q_hat - omega Q* from the add-on reward r_R alone:

    y = r_R + gamma (1 - done) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)

and acts with pi_hat(a|s) ∝ exp((Q_R(s, a) + omega' log pi(a|s)) / alpha_hat) (sampled while
training, argmax when deterministic). The prior is frozen; it is carried inside the zip.

The prior is frozen, so ``log pi(.|s')`` of a stored transition never changes: the replay
buffer computes it once per transition, in one batch per ``train()`` call, instead of one prior
forward pass per gradient step (:class:`PriorLogProbReplayBuffer`).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from rqcli.algos.prior_carrier import PriorCarrier
from rqcli.algos.soft_dqn import SoftDQN


class PriorLogProbReplayBuffer(ReplayBuffer):
    """SB3's ReplayBuffer plus ``log pi(.|s')`` of every stored transition, filled lazily.

    ``refresh(fn)`` computes the rows added since the last call in one batch; ``_get_samples``
    then keeps the rows of the sampled batch in ``last_sample`` (it draws the env indices itself).
    With ``optimize_memory_usage`` it caches nothing and the algorithm computes log pi itself.

    :param args: positional arguments of :class:`~stable_baselines3.common.buffers.ReplayBuffer`
        (``buffer_size``, ``observation_space``, ``action_space``, ...), passed through
    :param kwargs: keyword arguments of :class:`~stable_baselines3.common.buffers.ReplayBuffer`
        (``device``, ``n_envs``, ``optimize_memory_usage``, ...), passed through
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.next_log_pi: np.ndarray | None = None
        self._pending: list[int] = []
        self.last_sample = None  # (ReplayBufferSamples, tensor of log pi(.|s'))

    def add(self, *args, **kwargs) -> None:
        self._pending.append(self.pos)
        super().add(*args, **kwargs)

    def refresh(self, log_pi_all) -> None:
        if not self._pending or self.optimize_memory_usage:
            return
        rows = np.unique(np.asarray(self._pending))
        self._pending = []
        obs = self.next_observations[rows]  # (k, n_envs, *obs_shape)
        flat = obs.reshape(len(rows) * self.n_envs, *self.obs_shape)
        values = log_pi_all(flat).cpu().numpy().astype(np.float32)
        if self.next_log_pi is None:
            self.next_log_pi = np.zeros(
                (self.buffer_size, self.n_envs, values.shape[-1]), dtype=np.float32
            )
        self.next_log_pi[rows] = values.reshape(len(rows), self.n_envs, -1)

    def _get_samples(self, batch_inds, env=None):
        if self.next_log_pi is None or self.optimize_memory_usage:
            self.last_sample = None
            return super()._get_samples(batch_inds, env)
        # Our own env indices (not a replay of SB3's RNG order): the same rows then give the
        # transitions and their cached log pi(.|s'). The tuple is SB3's ReplayBuffer's.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(self.next_observations[batch_inds, env_indices, :], env),
            # dones that are not time-outs (SB3's convention)
            (
                self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
            ).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        samples = ReplayBufferSamples(*tuple(map(self.to_torch, data)))
        self.last_sample = (samples, self.to_torch(self.next_log_pi[batch_inds, env_indices]))
        return samples


class ResidualSoftDQN(PriorCarrier, SoftDQN):
    """Residual soft Q-learning for discrete actions: learns Q_R from the add-on reward only.

    Learns ``y = r_R + gamma (1 - done) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)``
    and acts with ``pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat)`` (docs/method.md,
    "Residual soft Q-learning"). The env's reward must be the add-on channel r_R.

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`; its Q-network holds Q_R
    :param env: the environment to learn from; its reward is the add-on r_R
        (:func:`rqcli.channels.make_vec_env` with ``channel="addon"``)
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving
        ``log pi(.|s)``; None only while loading (the prior is then restored from the zip)
    :param omega_prime: omega' = omega * alpha, the weight of the prior's log pi
    :param alpha_hat: temperature of the customized policy pi_hat (also stored as soft DQN's
        ``alpha``)
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN`, passed through
        :class:`~rqcli.algos.soft_dqn.SoftDQN`; without ``replay_buffer_class`` (and without
        ``optimize_memory_usage``) the buffer is :class:`PriorLogProbReplayBuffer`
    """

    rq_algo = "residual-dqn"

    def __init__(
        self, policy, env, prior=None, omega_prime: float = 1.0, alpha_hat: float = 1.0, **kwargs
    ):
        self.prior = prior
        self.omega_prime = float(omega_prime)
        self.alpha_hat = float(alpha_hat)
        if kwargs.get("replay_buffer_class") is None and not kwargs.get("optimize_memory_usage"):
            kwargs["replay_buffer_class"] = PriorLogProbReplayBuffer
        super().__init__(policy, env, alpha=alpha_hat, **kwargs)
        if prior is not None:
            self.set_prior(prior)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        if isinstance(self.replay_buffer, PriorLogProbReplayBuffer) and self.prior is not None:
            self.replay_buffer.refresh(self.prior.log_prob_all)
        super().train(gradient_steps, batch_size)

    def _next_prior_term(self, replay_data) -> th.Tensor:
        cached = getattr(self.replay_buffer, "last_sample", None)
        if cached is not None and cached[0] is replay_data:
            return self.omega_prime * cached[1]
        return self._prior_term(replay_data.next_observations)

    def _prior_term(self, obs: th.Tensor) -> th.Tensor:
        return self.omega_prime * self.require_prior().log_prob_all(obs)

    def action_logits(self, obs: th.Tensor) -> th.Tensor:
        # pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat)
        return (self.q_net(obs) + self._prior_term(obs)) / self.alpha_hat

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # y = r_R + gamma (1-done) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)
        s_next = replay_data.next_observations
        z = (self.q_net_target(s_next) + self._next_prior_term(replay_data)) / self.alpha_hat
        next_v = self.alpha_hat * th.logsumexp(z, dim=1, keepdim=True)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_v
