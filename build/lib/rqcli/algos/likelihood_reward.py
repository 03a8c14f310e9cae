"""Likelihood-reward baseline (appendix F.3): RL on ``r_R + omega' log pi(a|s)``.

In theory equivalent to residual Q-learning (docs/method.md, "Likelihood-augmented reward
(F.3)"); in practice the prior's
log-likelihood enters only through the sampled actions' rewards.
"""

from __future__ import annotations

import torch as th

from rqcli.algos.prior_baselines import PriorDQN, PriorSAC


class LikelihoodRewardDQN(PriorDQN):
    """Likelihood-augmented reward (F.3), discrete: soft DQN on ``r_R + omega' log pi(a|s)``.

    Learns ``y = r_R + omega' log pi(a|s) + gamma (1 - done) alpha_hat logsumexp(Q_target(s') / alpha_hat)``
    and acts with ``softmax(Q / alpha_hat)`` (docs/method.md, "Likelihood-augmented reward (F.3)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``;
        None only while loading (restored from the zip)
    :param omega_prime: weight of the prior's log-likelihood in the reward
    :param alpha_hat: temperature of the learned policy
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorDQN`
    """

    rq_algo = "likelihood-dqn"

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # RL on r_R + omega' log pi(a|s), soft DQN at temperature alpha_hat
        log_pi = (
            self.require_prior()
            .log_prob(replay_data.observations, replay_data.actions)
            .reshape(-1, 1)
        )
        return super().td_target(replay_data, discounts) + self.omega_prime * log_pi


class LikelihoodRewardSAC(PriorSAC):
    """Likelihood-augmented reward (F.3), continuous: SAC on ``r_R + omega' log pi(a|s)``.

    Learns SAC's target plus ``omega' log pi(a|s)`` at the stored action (docs/method.md,
    "Likelihood-augmented reward (F.3)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``
        in normalized action units; None only while loading (restored from the zip)
    :param omega_prime: weight of the prior's log-likelihood in the reward
    :param alpha_hat: SAC's entropy coefficient of the learned policy (a number or ``"auto"``)
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorSAC`
    """

    rq_algo = "likelihood-sac"

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        log_pi = self._log_pi(replay_data.observations, replay_data.actions)
        return super().td_target(replay_data, discounts, ent_coef) + self.omega_prime * log_pi
