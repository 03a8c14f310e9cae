"""Greedy customization (appendix F.1, AWAC-style KL regularization toward the prior).

Learn the soft Q of r_R alone under the acting policy and act with the prior as a KL regularizer:

    Q~ <- r_R + gamma E_{a'~pi~}[Q~(s',a') - alpha_hat log pi~(a'|s')]
    pi~ ∝ exp((Q~ + lambda log pi) / (alpha_hat + lambda)),   lambda = omega'
"""

from __future__ import annotations

import torch as th

from rqcli.algos.prior_baselines import PriorDQN, PriorSAC


class GreedyDQN(PriorDQN):
    """Greedy customization (F.1), discrete: soft Q of r_R under pi~, the prior as a KL regularizer.

    Learns ``y = r_R + gamma (1 - done) sum_a' pi~(a'|s') [Q~_target(s',a') - alpha_hat log pi~(a'|s')]``
    and acts with ``pi~ ∝ exp((Q~ + lambda log pi) / (alpha_hat + lambda))``, lambda = omega'
    (docs/method.md, "Greedy (F.1)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``;
        None only while loading (restored from the zip)
    :param omega_prime: lambda, the weight of the KL term toward the prior
    :param alpha_hat: entropy temperature of pi~ (lambda is added to it in pi~)
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorDQN`
    """

    rq_algo = "greedy-dqn"

    def _logits_from(self, q: th.Tensor, obs: th.Tensor) -> th.Tensor:
        lam = self.omega_prime
        # pi~ ∝ exp((Q~ + lambda log pi) / (alpha_hat + lambda))
        return (q + lam * self.require_prior().log_prob_all(obs)) / (self.alpha_hat + lam)

    def action_logits(self, obs: th.Tensor) -> th.Tensor:
        return self._logits_from(self.q_net(obs), obs)

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # Q~ <- r_R + gamma E_{a'~pi~}[Q~(s',a') - alpha_hat log pi~(a'|s')]
        s2 = replay_data.next_observations
        q2 = self.q_net_target(s2)
        log_p = th.log_softmax(self._logits_from(q2, s2), dim=1)
        v2 = (log_p.exp() * (q2 - self.alpha_hat * log_p)).sum(dim=1, keepdim=True)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * v2


class GreedySAC(PriorSAC):
    """Greedy customization (F.1), continuous: SAC on r_R with a KL term toward the prior in the actor.

    Critic: SAC's ``y = r_R + gamma (1-done) (min_i Q~_target_i(s',a') - alpha_hat log pi~(a'|s'))``;
    actor: ``min E[(alpha_hat + lambda) log pi~ - min_i Q~_i - lambda log pi]``, lambda = omega'
    (docs/method.md, "Greedy (F.1)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``
        in normalized action units; None only while loading (restored from the zip)
    :param omega_prime: lambda, the weight of the KL term toward the prior
    :param alpha_hat: SAC's entropy coefficient of pi~ (a number or ``"auto"``)
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorSAC`
    """

    rq_algo = "greedy-sac"

    def actor_objective(self, observations, actions_pi, log_prob, ent_coef) -> th.Tensor:
        # max E[Q~ - alpha_hat log pi~] - lambda KL(pi~ || pi) = E[Q~ + lambda log pi - (alpha_hat + lambda) log pi~]
        q_pi = th.cat(self.critic(observations, actions_pi), dim=1).min(dim=1, keepdim=True)[0]
        log_pi = self._log_pi(observations, actions_pi, differentiable=True)
        lam = self.omega_prime
        return ((ent_coef + lam) * log_prob - q_pi - lam * log_pi).mean()
