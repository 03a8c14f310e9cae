"""KL-reward baseline (appendix F.2): RL on ``r_R - beta log(pi_current(a|s) / pi(a|s))``, beta = omega'."""

from __future__ import annotations

import torch as th

from rqcli.algos.prior_baselines import PriorDQN, PriorSAC


class KLRewardDQN(PriorDQN):
    """KL-augmented reward (F.2), discrete: soft DQN on ``r_R - beta log(pi_cur(a|s) / pi(a|s))``.

    Learns ``y = r_R - beta (log pi_cur(a|s) - log pi(a|s)) + gamma (1 - done) alpha_hat logsumexp(Q_target(s') / alpha_hat)``,
    ``pi_cur = softmax(Q(s, .) / alpha_hat)`` of the online network, beta = omega'; acts with
    ``pi_cur`` (docs/method.md, "KL-augmented reward (F.2)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``;
        None only while loading (restored from the zip)
    :param omega_prime: beta, the weight of the KL penalty in the reward
    :param alpha_hat: temperature of the learned policy pi_cur
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorDQN`
    """

    rq_algo = "kl-dqn"

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # RL on r_R - beta log(pi_current(a|s) / pi(a|s)), beta = omega'
        obs, act = replay_data.observations, replay_data.actions.long().reshape(-1, 1)
        log_cur = th.log_softmax(self.q_net(obs) / self.alpha_hat, dim=1).gather(1, act)
        log_pi = self.require_prior().log_prob(obs, replay_data.actions).reshape(-1, 1)
        return super().td_target(replay_data, discounts) - self.omega_prime * (log_cur - log_pi)


class KLRewardSAC(PriorSAC):
    """KL-augmented reward (F.2), continuous: SAC on ``r_R - beta log(pi_cur(a|s) / pi(a|s))``.

    Learns SAC's target minus ``beta (log pi_cur(a|s) - log pi(a|s))`` at the stored action,
    ``pi_cur`` the current actor's squashed density, beta = omega' (docs/method.md,
    "KL-augmented reward (F.2)").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``
        in normalized action units; None only while loading (restored from the zip)
    :param omega_prime: beta, the weight of the KL penalty in the reward
    :param alpha_hat: SAC's entropy coefficient of the learned policy (a number or ``"auto"``)
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC`, passed through
        :class:`~rqcli.algos.prior_baselines.PriorSAC`
    """

    rq_algo = "kl-sac"

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        obs, act = replay_data.observations, replay_data.actions
        mean, log_std, kw = self.actor.get_action_dist_params(obs)
        dist = self.actor.action_dist.proba_distribution(mean, log_std, **kw)
        log_cur = dist.log_prob(th.clamp(act, -1 + 1e-6, 1 - 1e-6)).reshape(-1, 1)
        return super().td_target(replay_data, discounts, ent_coef) - self.omega_prime * (
            log_cur - self._log_pi(obs, act)
        )
