"""Soft (maximum-entropy) DQN: the paper's discrete prior, and the base of every DQN variant.

SB3's ``DQN.train`` writes its TD target inline; here the loop is written once and the
target and the acting distribution are two small hooks that subclasses override:

- ``td_target(replay_data, discounts)``: soft DQN's target
  ``y = r + gamma (1 - done) alpha logsumexp(Q_target(s') / alpha)``;
- ``action_logits(obs)``: ``Q(s, .) / alpha``; training samples ``softmax(logits)`` (with
  SB3's epsilon schedule on top), deterministic acting takes the argmax.

``alpha`` is saved in the zip, so ``log pi = log_softmax(Q / alpha)`` is exact later.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3 import DQN
from torch.nn import functional as F


class SoftDQN(DQN):
    """Soft (maximum-entropy) DQN: SB3's DQN with a soft target and a Boltzmann acting policy.

    Learns ``y = r + gamma (1 - done) alpha logsumexp(Q_target(s') / alpha)`` and acts with
    ``pi(a|s) = softmax(Q(s, .) / alpha)`` (docs/method.md, "Residual soft Q-learning").

    :param policy: the policy model to use (``"MlpPolicy"``, ...), as for
        :class:`~stable_baselines3.DQN`
    :param env: the environment to learn from (its reward is what ``Q`` estimates)
    :param alpha: the entropy temperature; saved in the zip so that a prior's
        ``log pi = log_softmax(Q / alpha)`` can be recomputed exactly
    :param kwargs: every other argument of :class:`~stable_baselines3.DQN` (learning rate,
        buffer, exploration schedule, ``max_grad_norm``, ...), passed through unchanged
    """

    rq_algo = "soft-dqn"

    def __init__(self, policy, env, alpha: float = 1.0, **kwargs):
        self.alpha = float(alpha)
        self.rq_algo = type(self).rq_algo  # an instance attribute, so SB3 saves it in the zip
        super().__init__(policy, env, **kwargs)

    # ---- hooks --------------------------------------------------------------------------
    def action_logits(self, obs: th.Tensor) -> th.Tensor:
        """Logits of the acting policy: pi(a|s) = softmax(Q(s, .) / alpha)."""
        return self.q_net(obs) / self.alpha

    def td_target(self, replay_data, discounts) -> th.Tensor:
        # y = r + gamma (1 - done) * alpha * logsumexp(Q_target(s') / alpha)
        next_q = self.q_net_target(replay_data.next_observations)
        next_v = self.alpha * th.logsumexp(next_q / self.alpha, dim=1, keepdim=True)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_v

    # ---- SB3 DQN loop with the target factored out ---------------------------------------
    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            # n-step replay passes per-sample discounts (gamma ** n); 1-step uses gamma
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with th.no_grad():
                target = self.td_target(replay_data, discounts)
            current = th.gather(
                self.q_net(replay_data.observations), dim=1, index=replay_data.actions.long()
            )
            loss = F.smooth_l1_loss(current, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        obs_t, vectorized = self.policy.obs_to_tensor(observation)
        n = obs_t.shape[0]
        explore = np.zeros(n, dtype=bool)
        if not deterministic and self.exploration_rate > 0:
            explore = np.random.rand(n) < self.exploration_rate
        if explore.all():  # epsilon step for every env: no network pass needed (as SB3's DQN)
            actions = np.random.randint(self.action_space.n, size=n)
        else:
            with th.no_grad():
                logits = self.action_logits(obs_t)
                if not deterministic:  # a sample of softmax(logits), by the Gumbel-max trick
                    logits = logits - th.log(-th.log(th.rand_like(logits).clamp_min(1e-20)))
                actions = logits.argmax(dim=1).cpu().numpy()
            if explore.any():
                actions[explore] = np.random.randint(self.action_space.n, size=int(explore.sum()))
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, state
