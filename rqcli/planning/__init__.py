"""Zero-shot policy customization by planning: residual maximum-entropy MCTS.

``plan_episodes`` runs episodes with the planner choosing every action; ``ResidualMENTS`` is
the planner (``NaivePlanner`` the deep-copy-and-replay baseline, ``RootParallelPlanner`` the
same search split over processes); ``snapshot`` / ``restore`` are the simulator state
protocol it plans with.
"""

from rqcli.planning.mcts import (
    NaivePlanner,
    Node,
    ResidualMENTS,
    SearchStats,
    plan_episodes,
    soft_value,
    tree_policy_probs,
)
from rqcli.planning.parallel import RootParallelPlanner
from rqcli.planning.simulators import env_family, restore, snapshot, supports_snapshots

__all__ = [
    "NaivePlanner",
    "Node",
    "ResidualMENTS",
    "RootParallelPlanner",
    "SearchStats",
    "env_family",
    "plan_episodes",
    "restore",
    "snapshot",
    "soft_value",
    "supports_snapshots",
    "tree_policy_probs",
]
