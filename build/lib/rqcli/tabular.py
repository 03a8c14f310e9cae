"""Exact (tabular) soft value iteration and residual soft value iteration on finite MDPs.

numpy only. A finite MDP is a transition tensor ``P`` of shape (S, A, S) with
``P[s, a, s'] = p(s' | s, a)`` and rewards of shape (S, A). This module is the exactness check
of the whole framework (docs/method.md, "Sanity facts"): iterating the residual backup to
convergence gives exactly the policy that soft value iteration gives on ``omega * r + r_R``
when the prior is the soft-optimal policy of r at temperature alpha and omega' = omega * alpha.
"""

from __future__ import annotations

import numpy as np

from rqcli.errors import RQError

__all__ = [
    "logsumexp",
    "soft_value_iteration",
    "residual_soft_value_iteration",
    "greedy_customized_policy",
    "random_mdp",
]

DEFAULT_MAX_ITER = 100_000


def logsumexp(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """``log sum exp(x)`` along ``axis``, shifted by the max (stable; rows of all -inf give -inf)."""
    x = np.asarray(x, dtype=np.float64)
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(x - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis)


def _check_mdp(P: np.ndarray, gamma: float) -> tuple[np.ndarray, int, int]:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 3 or P.shape[0] != P.shape[2]:
        raise RQError(f"P must have shape (S, A, S); got {P.shape}")
    if np.any(P < 0) or not np.allclose(P.sum(axis=2), 1.0, atol=1e-9):
        raise RQError("every P[s, a, :] must be a probability distribution over next states")
    if not 0.0 <= float(gamma) < 1.0:
        raise RQError(f"gamma must be in [0, 1) for value iteration to converge; got {gamma}")
    return P, P.shape[0], P.shape[1]


def _check_array(
    name: str, x: np.ndarray, shape: tuple[int, int], allow_neg_inf: bool = False
) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.shape != shape:
        raise RQError(f"{name} must have shape {shape} (S, A); got {x.shape}")
    bad = np.isnan(x) | (np.isposinf(x)) | (np.isneginf(x) & (not allow_neg_inf))
    if np.any(bad):
        raise RQError(f"{name} must be finite")
    return x


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not value > 0.0:
        raise RQError(f"{name} must be > 0; got {value}")
    return value


def _iterate(backup, q0: np.ndarray, tol: float, max_iter: int, what: str) -> np.ndarray:
    if max_iter < 1:
        raise RQError(f"max_iter must be at least 1; got {max_iter}")
    q = q0
    for _ in range(int(max_iter)):
        q_new = backup(q)
        if np.max(np.abs(q_new - q)) <= tol:
            return q_new
        q = q_new
    raise RQError(f"{what} did not converge to tol={tol} within max_iter={max_iter} iterations")


def soft_value_iteration(
    P: np.ndarray,
    r: np.ndarray,
    gamma: float,
    alpha: float,
    tol: float = 1e-12,
    max_iter: int = DEFAULT_MAX_ITER,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Max-entropy optimal ``(Q, V, pi)`` of reward ``r`` (S, A) at temperature ``alpha``.

    Stops when successive Q differ by at most ``tol`` in max norm.
    """
    P, S, A = _check_mdp(P, gamma)
    r = _check_array("r", r, (S, A))
    alpha = _check_positive("alpha", alpha)

    def backup(q: np.ndarray) -> np.ndarray:
        # Q(s,a) <- r(s,a) + gamma * E_{s'}[ V(s') ],  V(s) = alpha * logsumexp(Q(s,.) / alpha)
        v = alpha * logsumexp(q / alpha, axis=1)
        return r + gamma * (P @ v)

    q = _iterate(backup, np.zeros((S, A)), tol, max_iter, "soft value iteration")
    v = alpha * logsumexp(q / alpha, axis=1)
    # pi(a|s) = exp((Q(s,a) - V(s)) / alpha)
    pi = np.exp((q - v[:, None]) / alpha)
    return q, v, pi


def residual_soft_value_iteration(
    P: np.ndarray,
    r_R: np.ndarray,
    log_pi_prior: np.ndarray,
    gamma: float,
    alpha_hat: float,
    omega_prime: float,
    tol: float = 1e-12,
    max_iter: int = DEFAULT_MAX_ITER,
) -> tuple[np.ndarray, np.ndarray]:
    """Residual Q ``Q_R`` and customized policy ``pi_hat`` from the add-on reward and log pi only.

    ``log_pi_prior`` (S, A) may hold -inf for actions the prior never takes (needs omega' > 0
    then, so they get zero customized probability).
    """
    P, S, A = _check_mdp(P, gamma)
    r_R = _check_array("r_R", r_R, (S, A))
    log_pi = _check_array("log_pi_prior", log_pi_prior, (S, A), allow_neg_inf=True)
    if np.any(np.all(np.isneginf(log_pi), axis=1)):
        raise RQError("log_pi_prior has a state where every action has probability 0")
    alpha_hat = _check_positive("alpha_hat", alpha_hat)
    omega_prime = float(omega_prime)
    if np.any(np.isneginf(log_pi)) and not omega_prime > 0:
        raise RQError("log_pi_prior with -inf entries needs omega_prime > 0")
    with np.errstate(invalid="ignore"):
        prior_term = np.where(np.isneginf(log_pi), -np.inf, omega_prime * log_pi)

    def soft_v(q_r: np.ndarray) -> np.ndarray:
        # V_R(s) = alpha_hat * logsumexp((Q_R(s,.) + omega' log pi(.|s)) / alpha_hat)
        return alpha_hat * logsumexp((q_r + prior_term) / alpha_hat, axis=1)

    def backup(q_r: np.ndarray) -> np.ndarray:
        # Q_R(s,a) <- r_R(s,a) + gamma * E_{s'}[ V_R(s') ]
        return r_R + gamma * (P @ soft_v(q_r))

    q_r = _iterate(backup, np.zeros((S, A)), tol, max_iter, "residual soft value iteration")
    # pi_hat(a|s) ∝ exp((Q_R(s,a) + omega' log pi(a|s)) / alpha_hat)
    pi_hat = np.exp((q_r + prior_term - soft_v(q_r)[:, None]) / alpha_hat)
    return q_r, pi_hat


def greedy_customized_policy(
    P: np.ndarray,
    r_R: np.ndarray,
    log_pi_prior: np.ndarray,
    gamma: float,
    alpha_hat: float,
    lam: float,
    tol: float = 1e-12,
    max_iter: int = DEFAULT_MAX_ITER,
) -> np.ndarray:
    """The greedy baseline of appendix F.1: not the optimum of omega r + r_R.

    docs/method.md, "Greedy (F.1)". Soft Q of r_R alone at ``alpha_hat``, combined with the
    prior as ``pi_greedy ∝ exp((Q_tilde_R + lam * log pi) / (alpha_hat + lam))``.
    """
    q_tilde, _, _ = soft_value_iteration(P, r_R, gamma, alpha_hat, tol=tol, max_iter=max_iter)
    S, A = q_tilde.shape
    log_pi = _check_array("log_pi_prior", log_pi_prior, (S, A))
    lam = float(lam)
    if lam < 0:
        raise RQError(f"lam must be >= 0; got {lam}")
    z = (q_tilde + lam * log_pi) / (alpha_hat + lam)
    return np.exp(z - logsumexp(z, axis=1)[:, None])


def random_mdp(
    n_states: int, n_actions: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A random finite MDP: ``(P, r)``, P (S, A, S) with Dirichlet(1) rows, r (S, A) ~ U[-1, 1]."""
    if int(n_states) < 1 or int(n_actions) < 1:
        raise RQError(
            f"need at least one state and one action; got {n_states} states, {n_actions} actions"
        )
    P = rng.dirichlet(np.ones(int(n_states)), size=(int(n_states), int(n_actions)))
    r = rng.uniform(-1.0, 1.0, size=(int(n_states), int(n_actions)))
    return P, r
