"""SB3's SAC with its update written once and two hooks: the critic target and the actor loss.

Every SAC-based algorithm of rq (residual SAC, the appendix-F baselines) overrides
``td_target`` / ``actor_objective`` / ``prepare_batch`` instead of copying ``SAC.train``.
The default hooks are SB3's SAC:

    critic:  y = r + gamma (1-done) (min_i Q_target_i(s',a') - alpha log pi(a'|s')),  a' ~ pi(.|s')
    actor:   E[ alpha log pi(a|s) - min_i Q_i(s,a) ],  a ~ pi(.|s)
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from rqcli.errors import RQError


class HookedSAC(SAC):
    """SB3's SAC loop with the critic target (`td_target`) and actor loss (`actor_objective`) as hooks.

    With the default hooks it learns what SB3's SAC learns: critic
    ``y = r + gamma (1-done) (min_i Q_target_i(s',a') - alpha log pi(a'|s'))``, actor
    ``min E[alpha log pi(a|s) - min_i Q_i(s,a)]`` (docs/method.md, "Residual SAC").
    The constructor is SAC's, unchanged:

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.SAC`
    :param env: the environment to learn from
    :param kwargs: every other argument of :class:`~stable_baselines3.SAC` (``ent_coef``,
        learning rate, buffer, ``tau``, ``use_sde``, ...), passed through unchanged

    ``critic_warmup_steps`` (an attribute, default 0; ``--hp critic_warmup_steps=N`` in
    ``rq customize``): until ``num_timesteps`` reaches it only the critics learn, so the actor
    (and a learned entropy coefficient) keep their initial values while the critics evaluate
    that policy: with ``init_actor=prior`` the first policy-improvement steps then follow a
    fitted Q_R instead of a random one. ``actor_collects_from_start`` (set by
    ``init_actor=prior``): the ``learning_starts`` steps are collected by the actor instead of
    SB3's uniform actions, so the first buffer holds the prior's behaviour.

    ``actor_lr_scale`` s in (0, 1] and ``actor_lr_ramp_steps`` N (attributes, defaults 1.0 and
    0: SB3's; ``--hp`` in ``rq train-prior`` and ``rq customize``): once the actor learns, its
    learning rate is the run's times ``s``, rising linearly to the full rate over N steps, so a
    copied actor moves slowly while critics refitted on a fresh buffer are still narrow
    (rqcli/warm_start.py). The critics and the entropy coefficient keep the full rate.
    """

    critic_warmup_steps: int = 0
    # True when the actor starts as the prior's (init_actor=prior): the steps before
    # learning_starts are then collected by that actor, not by SB3's uniform warm-up actions
    actor_collects_from_start: bool = False
    actor_lr_scale: float = 1.0
    actor_lr_ramp_steps: int = 0

    def actor_lr_factor(self) -> float:
        """The actor's learning rate over the run's at ``num_timesteps`` t:
        ``s + (1 - s) min(1, (t - critic_warmup_steps) / N)`` (``s`` when N is 0)."""
        scale = float(self.actor_lr_scale)
        if scale >= 1.0:
            return 1.0
        ramp = int(self.actor_lr_ramp_steps)
        if ramp <= 0:
            return scale
        done = max(0, self.num_timesteps - int(self.critic_warmup_steps)) / ramp
        return scale + (1.0 - scale) * min(1.0, done)

    def _sample_action(self, learning_starts, action_noise=None, n_envs=1):
        if self.actor_collects_from_start:
            learning_starts = 0  # only where the actions come from; training still waits
        return super()._sample_action(learning_starts, action_noise, n_envs)

    def td_target(self, replay_data, discounts, ent_coef) -> th.Tensor:
        next_actions, next_log_prob = self.actor.action_log_prob(replay_data.next_observations)
        next_q = th.cat(self.critic_target(replay_data.next_observations, next_actions), dim=1)
        next_q, _ = th.min(next_q, dim=1, keepdim=True)
        next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "pi_pre_tanh"]  # a batch's tensor

    def actor_objective(self, observations, actions_pi, log_prob, ent_coef) -> th.Tensor:
        q_pi = th.cat(self.critic(observations, actions_pi), dim=1)
        min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
        return (ent_coef * log_prob - min_q_pi).mean()

    def prepare_batch(self, replay_data) -> None:
        """Called once per sampled batch before the target and actor loss (a no-op here)."""

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        actor_factor = self.actor_lr_factor()
        if actor_factor != 1.0:
            for group in self.actor.optimizer.param_groups:
                group["lr"] *= actor_factor
            self.logger.record("train/actor_lr_factor", actor_factor)
        ent_coef_losses, ent_coefs, actor_losses, critic_losses = [], [], [], []
        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            self.prepare_batch(replay_data)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(replay_data.observations)
            # the pre-tanh sample behind actions_pi (squashed Gaussian actors; None with gSDE),
            # kept before td_target samples again: actor_objective may evaluate densities there
            self.pi_pre_tanh = getattr(self.actor.action_dist, "gaussian_actions", None)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef_loss = None
            actor_learns = self.num_timesteps >= self.critic_warmup_steps
            if (
                actor_learns
                and self.ent_coef_optimizer is not None
                and self.log_ent_coef is not None
            ):
                ent_coef = th.exp(self.log_ent_coef.detach())
                ent_coef_loss = -(
                    self.log_ent_coef * (log_prob + self.target_entropy).detach()
                ).mean()
                ent_coef_losses.append(ent_coef_loss.item())
            elif self.log_ent_coef is not None and self.ent_coef_optimizer is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())  # learned, held during the warm-up
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())
            if ent_coef_loss is not None and self.ent_coef_optimizer is not None:
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()

            with th.no_grad():
                target_q_values = self.td_target(replay_data, discounts, ent_coef)
            current_q_values = self.critic(replay_data.observations, replay_data.actions)
            critic_loss = 0.5 * sum(F.mse_loss(q, target_q_values) for q in current_q_values)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            if actor_learns:
                actor_loss = self.actor_objective(
                    replay_data.observations, actions_pi, log_prob, ent_coef
                )
                actor_losses.append(actor_loss.item())
                self.actor.optimizer.zero_grad()
                actor_loss.backward()
                self.actor.optimizer.step()

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))


ACTOR_SCHEDULE_KEYS = ("actor_lr_scale", "actor_lr_ramp_steps")


def set_actor_schedule(model, hp: dict, applies_to: str) -> None:
    """Copy ``actor_lr_scale`` / ``actor_lr_ramp_steps`` from ``hp`` onto a HookedSAC model;
    RQError (naming where they apply: ``applies_to``) for any other model."""
    given = [k for k in ACTOR_SCHEDULE_KEYS if hp.get(k) is not None]
    if given and not isinstance(model, HookedSAC):
        raise RQError(f"{', '.join(given)} applies to {applies_to} only; remove it from --hp")
    for key, cast in zip(ACTOR_SCHEDULE_KEYS, (float, int), strict=True):
        if key in given:
            setattr(model, key, cast(hp[key]))
