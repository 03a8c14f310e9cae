"""Prior log-probabilities: a frozen, batched, no-grad ``log pi(a|s)`` of a loaded zip.

One interface for every kind of prior (docs/method.md, "Where log pi comes from"):

- ``soft-dqn``: ``log pi = log_softmax(Q / alpha)``, alpha stored in the zip;
- plain ``dqn``: the same Boltzmann form at a user-chosen ``temperature`` (required);
- ``ppo`` / ``a2c`` (and BC / GAIL priors saved as those): the policy's own distribution;
- ``sac``: the tanh-squashed Gaussian; arbitrary actions go through the inverse tanh,
  clipped just inside the bounds, so +-1 gives finite values;
- ``qrdqn`` (sb3-contrib): the Boltzmann form on the mean of its quantiles, at ``temperature``;
- ``tqc`` (sb3-contrib): a tanh-squashed Gaussian actor, as SAC;
- ``td3`` / ``ddpg``: only with an explicit ``std``: N(mu(s), std^2) in normalized units.

Observations are tensors or arrays shaped like the observation space with a batch axis.
Continuous actions are in SB3's normalized units ([-1, 1], what off-policy algorithms store
in their replay buffer); priors that act in env units (PPO/A2C Gaussians) are converted.
VecNormalize statistics (an :class:`~rqcli.normalization.ObsNormalizer`) are applied first.
Loading a prior from a zip is :func:`rqcli.serialization.load_prior`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th

from rqcli.errors import RQError
from rqcli.normalization import ObsNormalizer

LOG_PROB_EPS = 1e-6
BOLTZMANN = ("soft-dqn", "dqn", "qrdqn")  # log pi = log_softmax(Q / temperature)
SQUASHED = ("sac", "residual-sac", "tqc")  # tanh-squashed Gaussian actors


@dataclass
class GaussianParams:
    """Mean and std of a prior's (possibly tanh-squashed) Gaussian at a batch of states."""

    loc: th.Tensor
    scale: th.Tensor
    squashed: bool
    env_units: bool

    def split(self, n: int) -> tuple[GaussianParams, GaussianParams]:
        """Rows [:n] and [n:] (one network pass for two batches)."""
        return (
            GaussianParams(self.loc[:n], self.scale[:n], self.squashed, self.env_units),
            GaussianParams(self.loc[n:], self.scale[n:], self.squashed, self.env_units),
        )


def _positive_finite(value) -> bool:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return False
    return math.isfinite(v) and v > 0


def _normal_log_density(x: th.Tensor, loc: th.Tensor, scale: th.Tensor) -> th.Tensor:
    return -0.5 * ((x - loc) / scale).pow(2) - th.log(scale) - 0.5 * math.log(2 * math.pi)


class PriorPolicy:
    """``log pi`` of a frozen SB3 model. Discrete: ``log_prob_all``; both: ``log_prob``."""

    def __init__(
        self,
        model,
        algo: str,
        temperature: float | None = None,
        std: float | None = None,
        obs_norm: ObsNormalizer | None = None,
        source: str = "",
    ):
        self.model, self.algo, self.source = model, algo, source
        self.action_space = model.action_space
        self.observation_space = model.observation_space
        self.discrete = isinstance(self.action_space, gym.spaces.Discrete)
        self.obs_norm = obs_norm
        self.device = model.device
        model.policy.set_training_mode(False)
        for p in model.policy.parameters():
            p.requires_grad_(False)
        for flag, value, applies in (
            ("--prior-temperature", temperature, BOLTZMANN),
            ("--prior-std", std, ("td3", "ddpg")),
        ):
            if value is None:
                continue
            if not _positive_finite(value):
                raise RQError(f"{flag} must be a finite number > 0, got {value!r}")
            if algo not in applies:
                raise RQError(
                    f"{flag} applies to {'/'.join(a.upper() for a in applies)} priors; this prior "
                    f"is {algo.upper()}, which has its own log pi: drop {flag}"
                )
        if algo in BOLTZMANN:
            alpha = getattr(model, "alpha", None) if algo == "soft-dqn" else None
            if temperature is None and alpha is None:
                raise RQError(
                    f"a plain {algo.upper()} prior has no policy distribution; give "
                    "--prior-temperature T (log pi = log_softmax(Q / T)); the soft-DQN priors of "
                    "`rq train-prior` store theirs"
                )
            self.temperature = float(temperature if temperature is not None else alpha)
        elif algo in ("td3", "ddpg"):
            if std is None:
                raise RQError(
                    f"a {algo.upper()} prior is deterministic and has no log pi; give --prior-std S to use "
                    "a Gaussian N(mu(s), S^2) around its action (in [-1, 1] action units)"
                )
        elif algo not in ("ppo", "a2c", *SQUASHED):
            raise RQError(f"cannot get log-probabilities from a '{algo}' model")
        self.std = std
        if not self.discrete:
            low, high = self.action_space.low, self.action_space.high
            self._low = th.as_tensor(low, dtype=th.float32, device=self.device)
            self._high = th.as_tensor(high, dtype=th.float32, device=self.device)

    # ---- observations --------------------------------------------------------------------
    def _obs(self, obs) -> th.Tensor:
        if isinstance(obs, th.Tensor):
            t = obs.to(self.device)
        else:
            arr = np.asarray(obs)
            t = th.as_tensor(arr, device=self.device)
        if t.dtype != th.float32:
            t = t.float()
        return self.obs_norm.torch(t) if self.obs_norm is not None else t

    # ---- discrete ------------------------------------------------------------------------
    def _q_values(self, t: th.Tensor) -> th.Tensor:
        if self.algo == "qrdqn":  # (B, n_quantiles, n_actions) -> the mean over quantiles
            return self.model.policy.quantile_net(t).mean(dim=1)
        return self.model.q_net(t)

    @th.no_grad()
    def log_prob_all(self, obs) -> th.Tensor:
        """(B, n_actions) log pi(.|s) for a discrete action space."""
        if not self.discrete:
            raise RQError("log_prob_all needs a discrete action space")
        t = self._obs(obs)
        if self.algo in BOLTZMANN:
            q = self._q_values(t)
            # log pi = log_softmax(Q / alpha)
            return th.log_softmax(q / self.temperature, dim=1)
        dist = self.model.policy.get_distribution(t)
        return th.log_softmax(dist.distribution.logits, dim=1)

    # ---- any -----------------------------------------------------------------------------
    def log_prob(self, obs, actions, differentiable: bool = False) -> th.Tensor:
        """(B,) log pi(a|s); continuous actions in normalized [-1, 1] units.

        ``differentiable=True`` keeps the graph w.r.t. ``actions`` (the residual SAC actor loss
        needs d log pi / d a); the prior's own parameters stay frozen either way.
        """
        if differentiable:
            return self._log_prob(obs, actions)
        with th.no_grad():
            return self._log_prob(obs, actions)

    def _log_prob(self, obs, actions) -> th.Tensor:
        a = (
            actions
            if isinstance(actions, th.Tensor)
            else th.as_tensor(np.asarray(actions), device=self.device)
        )
        if self.discrete:  # log_prob_all / gaussian_params normalize the observations themselves
            return self.log_prob_all(obs).gather(1, a.long().reshape(-1, 1)).squeeze(1)
        return self.gaussian_log_prob(self.gaussian_params(obs), a)

    # ---- continuous: one network pass, then a closed-form log-density ---------------------
    def gaussian_params(self, obs) -> GaussianParams:
        """The prior's Gaussian over actions at ``obs`` (no grad): the network part of log pi."""
        t = self._obs(obs)
        with th.no_grad():
            if self.algo in SQUASHED:
                actor = self.model.policy.actor
                mean, log_std, kwargs = actor.get_action_dist_params(t)
                normal = actor.action_dist.proba_distribution(mean, log_std, **kwargs).distribution
                return GaussianParams(normal.loc, normal.scale, squashed=True, env_units=False)
            if self.algo in ("td3", "ddpg"):
                mu = self.model.policy.actor(t)
                return GaussianParams(
                    mu, th.full_like(mu, float(self.std)), squashed=False, env_units=False
                )
            dist = self.model.policy.get_distribution(t)
            squashed = getattr(dist, "bijector", None) is not None
            return GaussianParams(
                dist.distribution.loc,
                dist.distribution.scale,
                squashed=squashed,
                env_units=not squashed,
            )

    def gaussian_log_prob(self, params: GaussianParams, actions: th.Tensor) -> th.Tensor:
        """(B,) log pi(a|s) from :meth:`gaussian_params`; differentiable w.r.t. ``actions``."""
        a = actions.float().reshape(params.loc.shape)
        if params.squashed:
            # tanh-squashed Gaussian: u = atanh(a) with a clipped inside (-1, 1), so +-1 stays finite
            a = th.clamp(a, -1 + LOG_PROB_EPS, 1 - LOG_PROB_EPS)
            u = th.atanh(a)
            return (
                _normal_log_density(u, params.loc, params.scale)
                - th.log(1 - a.pow(2) + LOG_PROB_EPS)
            ).sum(dim=1)
        if params.env_units:  # PPO / A2C Gaussians live in env units: unscale from [-1, 1]
            a = self._low + 0.5 * (a + 1.0) * (self._high - self._low)
        return _normal_log_density(a, params.loc, params.scale).sum(dim=1)

    def gaussian_log_prob_pre_tanh(self, params: GaussianParams, u: th.Tensor) -> th.Tensor:
        """(B,) log pi(tanh(u)|s) of a squashed prior, from the pre-tanh action ``u``.

        log pi(a) = log N(u; mu, sigma) - sum log(1 - tanh(u)^2), with
        log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)): exact where ``atanh(tanh(u))`` is
        not (``|u|`` beyond ~7, where float32's tanh is 1 and :meth:`gaussian_log_prob` clips).
        Differentiable w.r.t. ``u``. For a prior that is not squashed: ``gaussian_log_prob``
        of ``tanh(u)``."""
        if not params.squashed:
            return self.gaussian_log_prob(params, th.tanh(u))
        u = u.float().reshape(params.loc.shape)
        log_det = 2.0 * (math.log(2.0) - u - th.nn.functional.softplus(-2.0 * u))
        return (_normal_log_density(u, params.loc, params.scale) - log_det).sum(dim=1)

    @th.no_grad()
    def predict(self, obs, deterministic: bool = True):
        """The prior's own action (on normalized observations when it has VecNormalize stats)."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_norm is not None:
            obs = self.obs_norm(obs)
        return self.model.predict(obs, deterministic=deterministic)

    def entropy_temperature(self) -> float | None:
        """The prior's own max-entropy temperature alpha (soft-DQN ``alpha``, SAC ``ent_coef``,
        learned or fixed), or None when it was not trained with one (PPO, A2C, TD3, DQN).

        Residual Q-learning's omega' = omega * alpha (docs/method.md, "The max-entropy
        assumption and omega'"), so with omega = 1 this is the omega' that weighs the prior's
        log pi as much as the prior weighed its basic reward."""
        if self.algo == "soft-dqn":
            return float(self.temperature)
        if self.algo in SQUASHED:
            log_coef = getattr(self.model, "log_ent_coef", None)
            if log_coef is not None:
                return float(th.exp(log_coef.detach()).reshape(-1)[0])
            coef = getattr(self.model, "ent_coef_tensor", None)
            if coef is not None:
                return float(coef.reshape(-1)[0])
        return None

    def describe(self) -> str:
        extra = (
            f", temperature {self.temperature}" if self.discrete and self.algo in BOLTZMANN else ""
        )
        extra += f", std {self.std}" if self.std else ""
        return f"{self.algo} prior{extra} ({self.source})"
