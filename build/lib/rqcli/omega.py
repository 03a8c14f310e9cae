"""omega', the weight of the prior's log pi: one resolver for customize, compare and plan.

The customized policy is pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat) (docs/method.md,
"The prior-term scale").
``resolve_omega_prime`` turns what a user gives (a number, ``auto`` or ``prior``) into a
number and measures the prior-term scale that goes with it.

Prior-term scale. The customized policy is pi_hat ∝ exp((Q_R + omega' log pi) / alpha_hat);
equivalently it maximizes the return of ``r_R + omega' log pi`` (appendix F.3). Before
training we measure on states visited by the prior:

- ``prior_gap``: median over states of ``log pi(best|s) - mean_{a != best} log pi(a|s)``
  (continuous: the prior's mode against uniform actions in [-1, 1]);
- ``addon_range``: the 5-95 % range of the per-step add-on reward on those rollouts
  (prior actions mixed with 30 % uniform actions, so alternatives are seen).

``ratio = omega' * prior_gap / addon_range``. Above 10 the prior term dominates any add-on
signal and customization will barely move the policy: we warn. Below 0.3 the add-on outweighs
what the prior knows of the basic task and the policy may give it up: we warn too (measured on
parking at a tenth of the paper's budget: ratio 0.16 lost the basic task, 21.5 % success vs the
prior's 100 %; ratio 1 kept it; benchmarks/results/reproduce-parking*.md). ``--omega-prime auto`` picks
``omega' = AUTO_RATIO * addon_range / prior_gap`` (capped at alpha_hat), i.e. the prior's
preference between actions is worth ``AUTO_RATIO`` (= 1) step of the add-on's range. Measured
(benchmarks/results/customize.md, plain SB3 PPO CartPole prior, "hold x = +1"): at ratio 134
and 13.4 the policy did not move (mean x 0.03); at ratio 1.34 it did (mean x 0.71), at a cost
in basic return (83 vs the prior's 407).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th

from rqcli.addons import AddOn
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.priors import PriorPolicy
from rqcli.tasks import Task

AUTO_RATIO = 1.0
WARN_RATIO = 10.0
WEAK_RATIO = 0.3
# With alpha_hat = omega' (tied, the default for discrete priors without an entropy
# temperature) the same ratio keeps the task less well: at alpha_hat = 1 the soft backup pays
# up to alpha_hat ln|A| per step for staying alive and pi_hat explores widely; tied, only the
# termination offset pays for it. Measured on a PPO CartPole prior (benchmarks/results/knob-*.md,
# docs/method.md "The trade-off knob"): omega' 0.004-0.08 lost the task in some seed, 0.12-0.15
# kept it in every seed (+18-30 % add-on per step), 0.4-0.5 did not move the policy. Measured
# over SCALE_STEPS steps that band is ratio ~8-11: auto targets 10, the warnings move with it.
# (The first calibration, 30, rested on a 1000-step measurement whose add-on range varies 4x
# with the sampling stream.)
TIED_AUTO_RATIO = 10.0
MIN_RANGE = 1e-6  # per-step add-on ranges below this count as a constant add-on
TIED_WARN_RATIO = 20.0
TIED_WEAK_RATIO = 7.0
# prior-scale steps: at 1000 (two CartPole episodes) the add-on's 5-95 % range varied 0.11-0.46
# over five seeds on one prior and add-on, at 5000 0.22-0.40
SCALE_STEPS = 5000


@dataclass
class PriorScale:
    prior_gap: float
    addon_range: float
    omega_prime: float
    ratio: float
    states: int
    auto: bool
    prior_entropy: float | None = None  # E_s[H(pi(.|s))] on the same states (continuous priors)
    addon_min: float | None = None  # the add-on's extremes on the same (perturbed) steps
    addon_max: float | None = None
    tied: bool = False  # alpha_hat = omega': the TIED_* ratios apply

    def as_dict(self) -> dict[str, Any]:
        return {
            "prior_gap": self.prior_gap,
            "addon_range": self.addon_range,
            "omega_prime": self.omega_prime,
            "prior_term": self.omega_prime * self.prior_gap,
            "ratio": self.ratio,
            "states": self.states,
            "auto": self.auto,
            "prior_entropy": self.prior_entropy,
            "addon_min": self.addon_min,
            "addon_max": self.addon_max,
            "tied": self.tied,
            "auto_ratio": TIED_AUTO_RATIO if self.tied else AUTO_RATIO,
            "warn_ratio": self.warn_ratio,
            "weak_ratio": self.weak_ratio,
        }

    @property
    def warn_ratio(self) -> float:
        return TIED_WARN_RATIO if self.tied else WARN_RATIO

    @property
    def weak_ratio(self) -> float:
        return TIED_WEAK_RATIO if self.tied else WEAK_RATIO

    @property
    def dominated(self) -> bool:
        """The prior term swamps the add-on: customization will barely move the policy."""
        return self.ratio > self.warn_ratio

    @property
    def weak(self) -> bool:
        """The add-on swamps the prior term: the basic task may be given up."""
        return self.ratio < self.weak_ratio


def measure_prior_scale(
    prior: PriorPolicy,
    task: Task,
    addon: AddOn,
    omega_prime: float | str,
    alpha_hat: float | str,
    steps: int = SCALE_STEPS,
    seed: int = 0,
) -> PriorScale:
    """Sample states with the prior (30 % uniform actions) and compare omega' log pi to r_R.
    The prior's sampled actions draw from a torch generator seeded with ``seed`` (the global
    one forked, so the caller's stream is untouched): same seed, same omega'."""
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        return _measure_prior_scale(prior, task, addon, omega_prime, alpha_hat, steps, seed)


def _measure_prior_scale(prior, task, addon, omega_prime, alpha_hat, steps, seed) -> PriorScale:
    env = make_env(task, addon, channel="addon", monitor=False)
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    states, addons = [], []
    steps = min(steps, 200) if task.family == "highway" else steps
    for _ in range(steps):
        states.append(np.asarray(obs))
        if rng.random() < 0.3:
            action = env.action_space.sample()
        else:
            action, _ = prior.predict(np.asarray(obs)[None], deterministic=False)
            action = action[0]
        obs, r, term, trunc, _ = env.step(action)
        addons.append(float(r))
        if term or trunc:
            obs, _ = env.reset()
    env.close()
    batch = np.stack(states).astype(np.float32)
    gap = _prior_gap(prior, batch, rng)
    lo, hi = np.percentile(addons, [5, 95])
    # a (nearly) constant add-on gives auto no scale to match: it would drive omega' toward 0
    # and let Q_R's initial noise replace the prior; such an add-on counts as range 1
    addon_range = float(hi - lo) if hi - lo > MIN_RANGE else float(np.max(np.abs(addons)))
    addon_range = addon_range if addon_range > MIN_RANGE else 1.0
    auto = omega_prime == "auto"
    tied = alpha_hat == "omega"
    if auto and tied:
        # alpha_hat follows omega': no cap from it
        w = float(np.clip(TIED_AUTO_RATIO * addon_range / max(gap, 1e-8), 1e-4, 1e3))
    elif auto:
        cap = float(alpha_hat) if not isinstance(alpha_hat, str) else 1.0
        w = float(np.clip(AUTO_RATIO * addon_range / max(gap, 1e-8), 1e-4, cap))
    else:
        w = float(omega_prime)
    return PriorScale(
        prior_gap=gap,
        addon_range=addon_range,
        omega_prime=w,
        ratio=w * gap / max(addon_range, 1e-12),
        states=len(states),
        auto=auto,
        prior_entropy=None if prior.discrete else prior_entropy(prior, batch, rng),
        addon_min=float(np.min(addons)),
        addon_max=float(np.max(addons)),
        tied=tied,
    )


def default_knob(method: str, prior: PriorPolicy, given: dict) -> dict:
    """The trade-off knob where the user set neither omega' nor alpha_hat (docs/method.md, "The
    trade-off knob"): a discrete prior without an entropy temperature (PPO, A2C, DQN, BC/GAIL
    generators other than soft DQN) gets ``omega' = auto`` at the tied ratio and
    ``alpha_hat = omega'``; soft priors keep residual.yml (appendix Table 4: omega' = alpha)."""
    if method != "residual" or not prior.discrete or prior.entropy_temperature() is not None:
        return {}
    if "omega_prime" in given or "alpha_hat" in given:
        return {}
    return {"omega_prime": "auto", "alpha_hat": "omega"}


def learned_alpha_hat_start(
    method: str, hp: dict, omega_prime: float, prior: PriorPolicy, omega: float = 1.0
) -> float | None:
    """Where a learned alpha_hat (``auto``, SAC-based methods) starts, or None for SB3's 1.0
    (docs/method.md, "Residual SAC"):

    - residual: the first step's omega'_t, so that pi_hat = pi there;
    - greedy and RL full whose actor starts as the prior's (``init_actor=prior``): the prior's
      own temperature alpha (full: omega * alpha, its reward being omega r + r_R). SB3's 1.0 is
      40x Humanoid's alpha and made greedy drop the prior's gait within 8k steps
      (benchmarks/results/reproduce-humanoid.md);
    - a fresh actor (greedy, full): SB3's 1.0, as any new SAC run.
    """
    if method == "residual":
        from rqcli.algos.residual_sac import warm_omega_prime

        return warm_omega_prime(
            omega_prime, hp.get("warmstart_steps", 0), hp.get("warmstart_scale", 1)
        )
    if hp.get("init_actor") != "prior":
        return None
    alpha = prior.entropy_temperature()
    # full: omega r + r_R, the prior's alpha scaled with r; greedy: r_R, the prior's alpha
    scale = float(omega) if method == "full" else 1.0
    return scale * alpha if alpha is not None else float(omega_prime)


def termination_offset(task: Task, scale: PriorScale) -> float:
    """The constant c added to r_R for training so that ending an episode never pays where the
    prior avoids ending it, and never costs where the prior seeks it (docs/method.md, "The
    termination offset"):

    - failure-terminated tasks (CartPole, Hopper): ``c = max(0, -min r_R)``, so r_R + c >= 0 on
      the measured steps and falling forfeits reward instead of escaping a penalty;
    - goal-terminated tasks (Mountain Car, parking): ``c = min(0, -max r_R)``, so r_R + c <= 0
      and reaching the goal still ends a cost.

    min/max are taken over the prior-scale rollouts (prior actions mixed with 30 % uniform
    ones). An add-on that already has the right sign gets c = 0.
    """
    lo = scale.addon_min if scale.addon_min is not None else 0.0
    hi = scale.addon_max if scale.addon_max is not None else 0.0
    if task.terminates_at == "goal":
        return float(min(0.0, -hi))
    return float(max(0.0, -lo))


def resolve_addon_offset(value: Any, task: Task, scale: PriorScale) -> float:
    """``addon_offset`` as given (``auto`` or a finite number) -> the number added to r_R."""
    if value == "auto":
        return termination_offset(task, scale)
    return check_addon_offset(value)


def check_addon_offset(value: Any) -> float | str:
    """``auto``, None (0) or a finite number in [-1e6, 1e6]; anything else is an RQError."""
    if value in (None, "auto"):
        return 0.0 if value is None else value
    try:
        c = float(value)
    except (TypeError, ValueError):
        raise RQError(f"addon_offset must be 'auto' or a number, got {value!r}") from None
    if not math.isfinite(c) or abs(c) > MAX_WEIGHT:
        raise RQError(f"addon_offset must be 'auto' or a number in [-1e6, 1e6], got {value!r}")
    return c


def prior_entropy(
    prior: PriorPolicy, batch: np.ndarray, rng: np.random.Generator, k: int = 8
) -> float:
    """Monte-Carlo entropy of a continuous prior: H = E_s E_{a~pi(.|s)}[-log pi(a|s)] (nats),
    ``k`` samples per state, in the normalized action units the residual SAC works in."""
    with th.no_grad():
        params = prior.gaussian_params(batch)
        gen = th.Generator().manual_seed(int(rng.integers(2**31)))
        values = []
        for _ in range(k):
            u = params.loc + params.scale * th.randn(params.loc.shape, generator=gen)
            if params.squashed:
                a = th.tanh(u)
            else:  # env-unit Gaussians (PPO): into [-1, 1] units as the log-density expects them
                low, high = prior.action_space.low, prior.action_space.high
                a = th.as_tensor(2.0 * (u.numpy() - low) / (high - low) - 1.0, dtype=th.float32)
            values.append(-prior.gaussian_log_prob(params, a.clamp(-1, 1)))
        return float(th.stack(values).mean())


def _prior_gap(prior: PriorPolicy, batch: np.ndarray, rng: np.random.Generator) -> float:
    with th.no_grad():
        if prior.discrete:
            lp = prior.log_prob_all(batch).cpu().numpy()
            best = lp.max(axis=1)
            n = lp.shape[1]
            others = (lp.sum(axis=1) - best) / max(n - 1, 1)
            return float(np.median(best - others))
        mode, _ = prior.predict(batch, deterministic=True)
        low, high = prior.action_space.low, prior.action_space.high
        mode_n = np.clip(2.0 * (mode - low) / (high - low) - 1.0, -1, 1).astype(np.float32)
        lp_mode = prior.log_prob(batch, mode_n).cpu().numpy()
        k = 16
        dim = mode_n.shape[1]
        uni = rng.uniform(-1, 1, size=(k, len(batch), dim)).astype(np.float32)
        lp_uni = np.stack([prior.log_prob(batch, uni[i]).cpu().numpy() for i in range(k)])
        return float(np.median(lp_mode - lp_uni.mean(axis=0)))


# Weights and temperatures above this overflow float32 targets (log pi is ~1e1..1e2 nats).
MAX_WEIGHT = 1e6
# ... and below this they are no weight at all (1e-320 is a subnormal: 1 / w overflows)
MIN_WEIGHT = 1e-8


def parse_alpha_hat(value: Any, discrete: bool) -> float | str:
    """alpha_hat as given -> float | "auto" | "auto_<init>" | "omega": a number > 0; ``auto``
    (residual SAC: learned, starting at omega'_t) or SB3's ``auto_<init>`` (learned, starting
    at <init>), continuous actions only; or ``omega``: alpha_hat = omega', the pairing for which
    a zero add-on returns the prior."""
    if value == "omega":
        return "omega"
    learned = isinstance(value, str) and (value == "auto" or value.startswith("auto_"))
    if learned and discrete:
        raise RQError(
            f"--alpha-hat {value} is only available for continuous actions (residual SAC)"
        )
    if value == "auto":
        return "auto"
    text = value[len("auto_") :] if learned else value
    try:
        a = float(text)
    except (TypeError, ValueError):
        raise RQError(
            "--alpha-hat must be a positive number, 'auto', 'auto_<number>' or 'omega', "
            f"got {value!r}"
        ) from None
    if not math.isfinite(a) or not MIN_WEIGHT <= a <= MAX_WEIGHT:
        raise RQError(
            f"--alpha-hat must be a number in [{MIN_WEIGHT:g}, {MAX_WEIGHT:g}], 'auto', 'auto_<number>' or "
            f"'omega', got {value!r}"
        )
    return f"auto_{a:g}" if learned else a


def parse_omega_prime(value: Any) -> float | str:
    """``auto``, ``prior``, or a number in (0, MAX_WEIGHT]; anything else is an RQError."""
    if value in ("auto", "prior"):
        return value
    try:
        w = float(value)
    except (TypeError, ValueError):
        raise RQError(
            f"--omega-prime must be a positive number, 'auto' or 'prior', got {value!r}"
        ) from None
    if not math.isfinite(w) or not MIN_WEIGHT <= w <= MAX_WEIGHT:
        raise RQError(
            f"--omega-prime must be a number in [{MIN_WEIGHT:g}, {MAX_WEIGHT:g}] (it weighs the prior's "
            f"log pi), got {value!r}"
        )
    return w


def resolve_omega_prime(
    value: Any,
    prior: PriorPolicy,
    task: Task,
    addon: AddOn,
    alpha_hat: float | str,
    seed: int = 0,
) -> PriorScale:
    """omega' as given (number, ``auto`` or ``prior``) -> a number, with its measured scale.

    ``prior``: omega' = omega * alpha with omega = 1, i.e. the prior's own entropy temperature
    (soft-DQN ``alpha``, SAC ``ent_coef``); ``auto``: the ratio rule above. The returned
    :class:`PriorScale` carries the number (``.omega_prime``) and the ratio.
    """
    w: Any = value
    if w == "prior":
        w = prior.entropy_temperature()
        if w is None:
            raise RQError(
                f"--omega-prime prior needs a prior trained with an entropy temperature "
                f"(soft-DQN or SAC); this {prior.algo} prior has none: give a number or 'auto'"
            )
    if w != "auto":
        w = parse_omega_prime(w)
    return measure_prior_scale(prior, task, addon, w, alpha_hat, seed=seed)


def scale_summary(scale: PriorScale) -> str:
    """One line: the prior term against the add-on's per-step range."""
    return (
        f"prior term omega' * gap = {scale.omega_prime:.4g} x {scale.prior_gap:.3g} = "
        f"{scale.omega_prime * scale.prior_gap:.3g} nats vs add-on range {scale.addon_range:.3g} "
        f"per step (ratio {scale.ratio:.2g}){' [auto omega]' if scale.auto else ''}"
    )


def scale_warning(scale: PriorScale) -> str | None:
    """A plain-words warning when one term swamps the other, else None."""
    if scale.dominated:
        hint = "a smaller --omega-prime" if scale.auto else "--omega-prime auto (or smaller)"
        return (
            f"the prior term is {scale.ratio:.0f}x the add-on's per-step range: customization "
            f"will barely move the policy; try {hint}"
        )
    if scale.weak:
        hint = "a larger --omega-prime" if scale.auto else "--omega-prime auto (or larger)"
        return (
            f"the add-on's per-step range is {1 / max(scale.ratio, 1e-12):.0f}x the prior term: "
            f"the policy may give up the task; try {hint}"
        )
    return None


def warn_scale(scale: PriorScale) -> None:
    """Emit :func:`scale_warning` through ``warnings`` (the CLI shows it on stderr)."""
    message = scale_warning(scale)
    if message:
        warnings.warn(message, PriorScaleWarning, stacklevel=3)


class PriorScaleWarning(UserWarning):
    """The prior term and the add-on are badly balanced (see :func:`scale_warning`)."""
