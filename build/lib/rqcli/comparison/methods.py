"""The methods ``rq compare`` knows, their labels, and the constants every step shares."""

from __future__ import annotations

EVAL_SEED = 1_000_000  # evaluation episode i is reset with EVAL_SEED + i, for every method
TRAINED_METHODS = ("residual", "greedy", "kl-reward", "likelihood-reward", "full")
METHODS = ("prior", *TRAINED_METHODS, "mcts")
DEFAULT_METHODS = ("prior", "residual", "greedy", "kl-reward", "likelihood-reward", "full")
METHOD_LABELS = {
    "prior": "Prior",
    "residual": "Residual-Q",
    "greedy": "Greedy (RL fine-tuning)",
    "kl-reward": "KL-augmented reward",
    "likelihood-reward": "Likelihood-augmented reward",
    "full": "RL full (r + r_R)",
    "mcts": "Residual MCTS",
}

# the planner's defaults in a comparison, and every key ``mcts_kwargs`` may set
MCTS_DEFAULTS = {"iterations": 50, "horizon": 6, "epsilon": 1.0}
MCTS_KEYS = frozenset(
    {
        "iterations",
        "horizon",
        "epsilon",
        "gamma",
        "max_steps",
        "tree_policy_uses_prior",
        "naive",
        "omega_prime",
        "alpha_hat",
        "rollout_observations",
        "workers",
    }
)


def method_kind(method: str) -> str:
    """``trained`` (one run per seed), ``prior`` (the zip as it is) or ``planner`` (MCTS)."""
    if method in TRAINED_METHODS:
        return "trained"
    return "prior" if method == "prior" else "planner"
