"""Residual soft Q-learning (method.md, algorithm 1): a subclass of our soft DQN.

Learns the residual Q_R = Q_hat - omega Q* from the add-on reward r_R alone:

    y = r_R + gamma (1 - done) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)

and acts with pi_hat(a|s) ∝ exp((Q_R(s, a) + omega' log pi(a|s)) / alpha_hat) (sampled while
training, argmax when deterministic). The prior is frozen; it is carried inside the zip.
"""

from __future__ import annotations

import torch as th

from rqcli.algos.prior_carrier import PriorCarrier
from rqcli.algos.soft_dqn import SoftDQN
from rqcli.errors import RQError


class ResidualSoftDQN(PriorCarrier, SoftDQN):
    rq_algo = "residual-dqn"

    def __init__(self, policy, env, prior=None, omega_prime: float = 1.0, alpha_hat: float = 1.0, **kwargs):
        self.prior = prior
        self.omega_prime = float(omega_prime)
        self.alpha_hat = float(alpha_hat)
        super().__init__(policy, env, alpha=alpha_hat, **kwargs)
        if prior is not None:
            self.set_prior(prior)

    def _prior_term(self, obs: th.Tensor) -> th.Tensor:
        if self.prior is None:
            raise RQError("this residual model has no prior attached")
        return self.omega_prime * self.prior.log_prob_all(obs)

    def action_logits(self, obs: th.Tensor) -> th.Tensor:
        # pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat)
        return (self.q_net(obs) + self._prior_term(obs)) / self.alpha_hat

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # y = r_R + gamma (1-done) alpha_hat logsumexp((Q_R_target(s') + omega' log pi(.|s')) / alpha_hat)
        s_next = replay_data.next_observations
        z = (self.q_net_target(s_next) + self._prior_term(s_next)) / self.alpha_hat
        next_v = self.alpha_hat * th.logsumexp(z, dim=1, keepdim=True)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_v
