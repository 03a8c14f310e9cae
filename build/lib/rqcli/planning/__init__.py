"""Zero-shot policy customization by planning: residual maximum-entropy MCTS (discrete
actions) and residual MPPI (continuous actions).

:func:`plan` is ``rq plan`` as a library call (checks, prior loading, episodes, summary);
:func:`plan_episodes` runs episodes with a planner choosing every action. Every planner has
the interface of :class:`Planner` (``reset(seed)``, ``plan(obs, state) -> action``, ``stats``,
``close()``): :class:`ResidualMENTS` (one process; its simulator strategy restores node
snapshots or, the naive reference, deep-copies the root and replays the path) and
:class:`RootParallelPlanner` (the same search split over processes), both configured by one
:class:`PlanSettings`; :class:`ResidualMPPI` (sampled action sequences, batched rollouts),
configured by :class:`MPPISettings`. ``snapshot`` / ``restore`` are the simulator state protocol.

Modules, lowest first: ``settings``, ``base`` (interface, counters), ``tree`` (nodes and
formulas), ``simulators`` (snapshots), ``unobserved`` (steps without observations),
``strategies``, ``mcts`` (the search), ``parallel``, ``batch_sims`` (K x H rollouts at once),
``mppi``, ``episodes``, ``zero_shot``.
"""

from rqcli.planning.base import Planner, SearchStats
from rqcli.planning.episodes import make_planner, plan_episodes
from rqcli.planning.mcts import ResidualMENTS
from rqcli.planning.mppi import MPPISettings, ResidualMPPI, mppi_update
from rqcli.planning.parallel import RootParallelPlanner, merge_roots, split_iterations
from rqcli.planning.settings import STRATEGIES, PlanSettings
from rqcli.planning.simulators import env_family, restore, snapshot, supports_snapshots
from rqcli.planning.strategies import ReplayPaths, RestoreSnapshots, SimulatorStrategy
from rqcli.planning.tree import Node, soft_value, tree_policy_probs
from rqcli.planning.unobserved import step_unobserved, unobserved_steps_problem
from rqcli.planning.zero_shot import decision_line, plan

__all__ = [
    "STRATEGIES",
    "MPPISettings",
    "Node",
    "PlanSettings",
    "Planner",
    "ReplayPaths",
    "ResidualMENTS",
    "ResidualMPPI",
    "RestoreSnapshots",
    "RootParallelPlanner",
    "SearchStats",
    "SimulatorStrategy",
    "decision_line",
    "env_family",
    "make_planner",
    "merge_roots",
    "mppi_update",
    "plan",
    "plan_episodes",
    "restore",
    "snapshot",
    "soft_value",
    "split_iterations",
    "step_unobserved",
    "supports_snapshots",
    "tree_policy_probs",
    "unobserved_steps_problem",
]
