"""Residual soft actor-critic (docs/method.md, "Residual SAC"): a subclass of SB3's SAC.

SB3's ``SAC.train`` is written once in :class:`HookedSAC` with two hooks, the critic target
and the actor loss; :class:`ResidualSAC` overrides them with

    critic:  y = r_R + gamma (1-done) (min_i Q_R_target_i(s',a') + omega' log pi(a'|s') - alpha_hat log pi_hat(a'|s'))
    actor:   E[ alpha_hat log pi_hat(a|s) - min_i Q_R_i(s,a) - omega' log pi(a|s) ],  a ~ pi_hat(.|s)

``alpha_hat`` is SAC's entropy coefficient (fixed or "auto"). Warm start (appendix E.2):
omega' is multiplied by ``warmstart_scale`` for the first ``warmstart_steps`` env steps, so
pi_hat first copies pi.
"""

from __future__ import annotations

import torch as th

from rqcli.algos.hooked_sac import HookedSAC
from rqcli.algos.prior_carrier import PriorCarrier


def warm_omega_prime(
    omega_prime: float, warmstart_steps: int, warmstart_scale: float, num_timesteps: int = 0
) -> float:
    """omega'_t = omega' * warmstart_scale while num_timesteps < warmstart_steps, else omega'."""
    return float(omega_prime) * (float(warmstart_scale) if num_timesteps < warmstart_steps else 1.0)


class ResidualSAC(PriorCarrier, HookedSAC):
    """Residual SAC for continuous actions: twin critics learn Q_R, the actor is pi_hat.

    Critic: ``y = r_R + gamma (1-done) (min_i Q_R_target_i(s',a') + omega'_t log pi(a'|s') - alpha_hat log pi_hat(a'|s'))``;
    actor: ``min E[alpha_hat log pi_hat(a|s) - min_i Q_R_i(s,a) - omega'_t log pi(a|s)]``, with
    ``omega'_t = omega' * warmstart_scale`` for the first ``warmstart_steps`` env steps
    (docs/method.md, "Residual SAC"). The env's reward must be the add-on channel r_R.

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`; its actor is pi_hat, its critics Q_R
    :param env: the environment to learn from; its reward is the add-on r_R
        (:func:`rqcli.channels.make_vec_env` with ``channel="addon"``)
    :param prior: the frozen prior (:class:`~rqcli.priors.PriorPolicy`) giving
        ``log pi(a|s)`` of normalized actions; None only while loading (restored from the zip)
    :param omega_prime: omega' = omega * alpha, the weight of the prior's log pi
    :param alpha_hat: temperature of pi_hat, i.e. SAC's ``ent_coef``: a number, or ``"auto"`` to
        learn it as SB3 does, starting at the first step's omega'_t (omega' x warmstart_scale
        when there is a warm start: with a zero add-on pi_hat = pi exactly when alpha_hat =
        omega'_t; SB3's own start, 1.0, would make pi_hat a flattened prior), or
        ``"auto_<init>"``; ignored when ``kwargs`` has ``ent_coef``
    :param warmstart_steps: env steps (``num_timesteps``, all envs) during which omega' is scaled
    :param warmstart_scale: the factor on omega' during the warm start (appendix E.2: 10)
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC` (learning rate,
        buffer, ``tau``, ``use_sde``, ``target_entropy``, ...), passed through unchanged
    """

    rq_algo = "residual-sac"

    def __init__(
        self,
        policy,
        env,
        prior=None,
        omega_prime: float = 1.0,
        alpha_hat: float | str = "auto",
        warmstart_steps: int = 0,
        warmstart_scale: float = 1.0,
        **kwargs,
    ):
        self.prior = prior
        self.rq_algo = type(self).rq_algo  # saved in the zip: load_model recognises it
        self.omega_prime = float(omega_prime)
        self.warmstart_steps, self.warmstart_scale = int(warmstart_steps), float(warmstart_scale)
        if alpha_hat == "auto":
            # learned, starting at the first step's omega'_t: pi_hat = pi then (a zero add-on's
            # fixed point), the warm start included (docs/method.md, "Residual SAC")
            alpha_hat = f"auto_{self.omega_prime_at(0):.6g}"
        kwargs.setdefault("ent_coef", alpha_hat)  # alpha_hat is SAC's entropy coefficient
        super().__init__(policy, env, **kwargs)
        if prior is not None:
            self.set_prior(prior)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_prior_now", "_prior_next"]

    def omega_prime_at(self, num_timesteps: int) -> float:
        """omega'_t after ``num_timesteps`` env steps: scaled during the warm start."""
        return warm_omega_prime(
            self.omega_prime, self.warmstart_steps, self.warmstart_scale, num_timesteps
        )

    @property
    def effective_omega_prime(self) -> float:
        return self.omega_prime_at(self.num_timesteps)

    def prepare_batch(self, replay_data) -> None:
        # One prior pass for s and s' of the batch; log pi of any action is then closed-form.
        self.require_prior()
        obs = th.cat([replay_data.observations, replay_data.next_observations])
        self._prior_now, self._prior_next = self.prior.gaussian_params(obs).split(
            len(replay_data.observations)
        )

    def _prior_log_prob(self, params, actions: th.Tensor, u: th.Tensor | None) -> th.Tensor:
        """(B, 1) log pi of an action the actor sampled: at its pre-tanh value ``u`` when the
        actor is a squashed Gaussian (exact near the action bounds, where atanh of the float32
        tanh is not), else at ``actions``."""
        if u is not None and u.shape == actions.shape:
            return self.prior.gaussian_log_prob_pre_tanh(params, u).reshape(-1, 1)
        return self.prior.gaussian_log_prob(params, actions).reshape(-1, 1)

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        s_next = replay_data.next_observations
        next_actions, next_log_prob_hat = self.actor.action_log_prob(s_next)
        u_next = getattr(self.actor.action_dist, "gaussian_actions", None)  # of this sample
        log_pi = self._prior_log_prob(self._prior_next, next_actions, u_next)
        next_q = th.cat(self.critic_target(s_next, next_actions), dim=1)
        next_q, _ = th.min(next_q, dim=1, keepdim=True)
        # min Q_R_target + omega' log pi(a'|s') - alpha_hat log pi_hat(a'|s')
        next_v = (
            next_q
            + self.effective_omega_prime * log_pi
            - ent_coef * next_log_prob_hat.reshape(-1, 1)
        )
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_v

    def actor_objective(self, observations, actions_pi, log_prob, ent_coef) -> th.Tensor:
        u = getattr(self, "pi_pre_tanh", None)  # HookedSAC.train keeps it for this batch
        log_pi = self._prior_log_prob(self._prior_now, actions_pi, u)  # grad w.r.t. the action
        q_pi = th.cat(self.critic(observations, actions_pi), dim=1)
        min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
        # alpha_hat log pi_hat - min Q_R - omega' log pi
        return (ent_coef * log_prob - min_q_pi - self.effective_omega_prime * log_pi).mean()
