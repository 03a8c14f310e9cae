"""The frozen-prior bases of the appendix-F baselines: soft DQN / SAC that carry a prior.

``PriorDQN`` is soft DQN at temperature ``alpha_hat``; ``PriorSAC`` is SAC whose entropy
coefficient is ``alpha_hat``. Both hold the prior (:class:`~rqcli.priors.PriorPolicy`) and
omega' (called lambda in F.1, beta in F.2: one knob for every method, recorded in
config.yaml). The algorithms themselves live in ``greedy.py``, ``kl_reward.py`` and
``likelihood_reward.py``; see docs/method.md, "Baselines".
"""

from __future__ import annotations

import torch as th

from rqcli.algos.hooked_sac import HookedSAC
from rqcli.algos.prior_carrier import PriorCarrier
from rqcli.algos.soft_dqn import SoftDQN


class PriorDQN(PriorCarrier, SoftDQN):
    """Soft DQN at temperature ``alpha_hat`` that also carries a frozen prior.

    As it stands it learns soft DQN's ``y = r_R + gamma (1 - done) alpha_hat logsumexp(Q_target(s') / alpha_hat)``;
    the subclasses change the target or the policy (docs/method.md, "Baselines").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``;
        None only while loading (restored from the zip)
    :param omega_prime: weight of the prior's log pi (lambda in F.1, beta in F.2)
    :param alpha_hat: temperature of the learned policy (stored as soft DQN's ``alpha``)
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN`, passed through
        :class:`~rqcli.algos.soft_dqn.SoftDQN`
    """

    def __init__(
        self, policy, env, prior=None, omega_prime: float = 1.0, alpha_hat: float = 1.0, **kwargs
    ):
        self.prior = prior
        self.omega_prime, self.alpha_hat = float(omega_prime), float(alpha_hat)
        super().__init__(policy, env, alpha=alpha_hat, **kwargs)
        if prior is not None:
            self.set_prior(prior)


class PriorSAC(PriorCarrier, HookedSAC):
    """SAC with entropy coefficient ``alpha_hat`` that also carries a frozen prior.

    As it stands it learns SAC's ``y = r_R + gamma (1-done) (min_i Q_target_i(s',a') - alpha_hat log pi~(a'|s'))``;
    the subclasses change the target or the actor loss (docs/method.md, "Baselines").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`
    :param env: the environment to learn from; its reward is the add-on channel r_R
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving ``log pi(a|s)``
        in normalized action units; None only while loading (restored from the zip)
    :param omega_prime: weight of the prior's log pi (lambda in F.1, beta in F.2)
    :param alpha_hat: SAC's entropy coefficient of the learned policy (a number or ``"auto"``);
        ignored when ``kwargs`` has ``ent_coef``
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC`, passed through
    """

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
        return (
            self.require_prior()
            .log_prob(obs, actions, differentiable=differentiable)
            .reshape(-1, 1)
        )
