"""The baselines of appendix F, as hooks on the same DQN / SAC loops as residual Q-learning.

All learn from the add-on reward r_R and the prior's log pi (except ``full``):

- ``greedy`` (F.1, AWAC-style KL regularization): learn the soft Q of r_R alone under the
  acting policy, ``Q~ <- r_R + gamma E_{a'~pi~}[Q~(s',a') - alpha_hat log pi~(a'|s')]``, and act with
  ``pi~ ∝ exp((Q~ + lambda log pi) / (alpha_hat + lambda))``.
- ``kl-reward`` (F.2): RL on ``r_R - beta log(pi_current(a|s) / pi(a|s))``.
- ``likelihood-reward`` (F.3): RL on ``r_R + omega' log pi(a|s)`` (equivalent in theory).
- ``full``: RL from scratch on ``omega r + r_R`` (needs the basic reward; the reference).

lambda and beta default to omega' (one knob for every method); they are recorded in config.yaml.
"""

from __future__ import annotations

import torch as th

from rqcli.algos.prior_carrier import PriorCarrier
from rqcli.algos.residual_sac import HookedSAC
from rqcli.algos.soft_dqn import SoftDQN


class _PriorDQN(PriorCarrier, SoftDQN):
    """Soft DQN at temperature alpha_hat that also carries a frozen prior."""

    def __init__(
        self, policy, env, prior=None, omega_prime: float = 1.0, alpha_hat: float = 1.0, **kwargs
    ):
        self.prior = prior
        self.omega_prime, self.alpha_hat = float(omega_prime), float(alpha_hat)
        super().__init__(policy, env, alpha=alpha_hat, **kwargs)
        if prior is not None:
            self.set_prior(prior)


class GreedyDQN(_PriorDQN):
    rq_algo = "greedy-dqn"

    def _logits_from(self, q: th.Tensor, obs: th.Tensor) -> th.Tensor:
        lam = self.omega_prime
        # pi~ ∝ exp((Q~ + lambda log pi) / (alpha_hat + lambda))
        return (q + lam * self.prior.log_prob_all(obs)) / (self.alpha_hat + lam)

    def action_logits(self, obs: th.Tensor) -> th.Tensor:
        return self._logits_from(self.q_net(obs), obs)

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # Q~ <- r_R + gamma E_{a'~pi~}[Q~(s',a') - alpha_hat log pi~(a'|s')]
        s2 = replay_data.next_observations
        q2 = self.q_net_target(s2)
        log_p = th.log_softmax(self._logits_from(q2, s2), dim=1)
        v2 = (log_p.exp() * (q2 - self.alpha_hat * log_p)).sum(dim=1, keepdim=True)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * v2


class LikelihoodRewardDQN(_PriorDQN):
    rq_algo = "likelihood-dqn"

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # RL on r_R + omega' log pi(a|s), soft DQN at temperature alpha_hat
        log_pi = self.prior.log_prob(replay_data.observations, replay_data.actions).reshape(-1, 1)
        return super().td_target(replay_data, discounts) + self.omega_prime * log_pi


class KLRewardDQN(_PriorDQN):
    rq_algo = "kl-dqn"

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # RL on r_R - beta log(pi_current(a|s) / pi(a|s)), beta = omega'
        obs, act = replay_data.observations, replay_data.actions.long().reshape(-1, 1)
        log_cur = th.log_softmax(self.q_net(obs) / self.alpha_hat, dim=1).gather(1, act)
        log_pi = self.prior.log_prob(obs, replay_data.actions).reshape(-1, 1)
        return super().td_target(replay_data, discounts) - self.omega_prime * (log_cur - log_pi)


class _PriorSAC(PriorCarrier, HookedSAC):
    def __init__(
        self, policy, env, prior=None, omega_prime: float = 1.0, alpha_hat="auto", **kwargs
    ):
        self.prior = prior
        self.omega_prime = float(omega_prime)
        self.rq_algo = type(self).rq_algo
        kwargs.setdefault("ent_coef", alpha_hat)
        super().__init__(policy, env, **kwargs)
        if prior is not None:
            self.set_prior(prior)

    def _log_pi(self, obs, actions, differentiable=False) -> th.Tensor:
        return self.prior.log_prob(obs, actions, differentiable=differentiable).reshape(-1, 1)


class GreedySAC(_PriorSAC):
    rq_algo = "greedy-sac"

    def actor_objective(self, observations, actions_pi, log_prob, ent_coef) -> th.Tensor:
        # max E[Q~ - alpha_hat log pi~] - lambda KL(pi~ || pi) = E[Q~ + lambda log pi - (alpha_hat + lambda) log pi~]
        q_pi = th.cat(self.critic(observations, actions_pi), dim=1).min(dim=1, keepdim=True)[0]
        log_pi = self._log_pi(observations, actions_pi, differentiable=True)
        lam = self.omega_prime
        return ((ent_coef + lam) * log_prob - q_pi - lam * log_pi).mean()


class LikelihoodRewardSAC(_PriorSAC):
    rq_algo = "likelihood-sac"

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        log_pi = self._log_pi(replay_data.observations, replay_data.actions)
        return super().td_target(replay_data, discounts, ent_coef) + self.omega_prime * log_pi


class KLRewardSAC(_PriorSAC):
    rq_algo = "kl-sac"

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        obs, act = replay_data.observations, replay_data.actions
        mean, log_std, kw = self.actor.get_action_dist_params(obs)
        dist = self.actor.action_dist.proba_distribution(mean, log_std, **kw)
        log_cur = dist.log_prob(th.clamp(act, -1 + 1e-6, 1 - 1e-6)).reshape(-1, 1)
        return super().td_target(replay_data, discounts, ent_coef) - self.omega_prime * (
            log_cur - self._log_pi(obs, act)
        )


BASELINE_CLASSES = {
    "greedy-dqn": GreedyDQN,
    "greedy-sac": GreedySAC,
    "likelihood-dqn": LikelihoodRewardDQN,
    "likelihood-sac": LikelihoodRewardSAC,
    "kl-dqn": KLRewardDQN,
    "kl-sac": KLRewardSAC,
}
METHOD_ALGOS = {  # method -> (discrete algo, continuous algo)
    "residual": ("residual-dqn", "residual-sac"),
    "greedy": ("greedy-dqn", "greedy-sac"),
    "likelihood-reward": ("likelihood-dqn", "likelihood-sac"),
    "kl-reward": ("kl-dqn", "kl-sac"),
    "full": ("soft-dqn", "sac"),
}
