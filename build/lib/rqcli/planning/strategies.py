"""How the search brings its simulator to a tree node: the planner's simulator strategy.

Residual MENTS (:mod:`rqcli.planning.mcts`) expands a node by stepping a simulator that is in
the node's state. A strategy says how that simulator is obtained; the search, its random
draws and its tree are the same with either (tests/test_planning.py checks it):

- :class:`RestoreSnapshots` (``strategy="snapshot"``, what ``rq plan`` runs): every node that
  may be expanded later keeps a :func:`rqcli.planning.simulators.snapshot`; reaching it
  restores that snapshot into the planner's simulator. A node's snapshot is used up
  (restored without copies) at its last expansion, since it is never restored again.
- :class:`ReplayPaths` (``strategy="replay"``, the naive reference): nodes keep no state;
  reaching a node deep-copies the root simulator and replays the action path from the root
  (what highway-env's own MCTS does). It costs about ``depth`` extra steps per iteration and
  exists for speed comparisons (benchmarks/plan_speed.py).

A strategy is told the search's root (:meth:`begin`), asked for a simulator in a node's
state (:meth:`reach`) and for the state a new node keeps (:meth:`keep`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from rqcli.planning.simulators import restore, snapshot
from rqcli.planning.tree import Node

__all__ = ["ReplayPaths", "RestoreSnapshots", "SimulatorStrategy", "make_strategy"]

# step(env, action, observe) -> (obs, r_R, done): the search's own counted env step
Step = Callable[[gym.Env, int, bool], Any]


class SimulatorStrategy:
    """Base class: brings the search's simulator to a node (see the module docstring)."""

    name = ""
    env: gym.Env | None = None  # the search's root simulator, while it runs

    def begin(self, env: gym.Env, state: Any) -> Any:
        """Start a search in ``env`` (put into snapshot ``state`` when given); the root's state."""
        raise NotImplementedError

    def reach(self, node: Node, path: list[tuple[Node, int]], step: Step) -> gym.Env:
        """A simulator in ``node``'s state, ``path`` the (node, action) edges from the root."""
        raise NotImplementedError

    def keep(self, env: gym.Env) -> Any:
        """What a new node stores to be reached again (``env`` is in its state)."""
        return None

    def end(self) -> None:
        """The search is over: forget its simulator."""
        self.env = None


class RestoreSnapshots(SimulatorStrategy):
    """Restore the node's snapshot into the search's simulator (used up at its last expansion)."""

    name = "snapshot"

    def begin(self, env: gym.Env, state: Any) -> Any:
        self.env = env
        return state if state is not None else snapshot(env)

    def reach(self, node: Node, path: list[tuple[Node, int]], step: Step) -> gym.Env:
        if node.depth > 0 and not node.untried:
            # the node's last expansion: its snapshot (taken by the planner) is never needed
            # again, so it is used up instead of copied
            restore(self.env, node.state, consume=True)
            node.state = None
        else:
            restore(self.env, node.state)
        return self.env

    def keep(self, env: gym.Env) -> Any:
        return snapshot(env)


class ReplayPaths(SimulatorStrategy):
    """Deep-copy the root simulator and replay the path (the naive reference planner)."""

    name = "replay"

    def begin(self, env: gym.Env, state: Any) -> Any:
        if state is not None:
            restore(env, state)
        self.env = env  # never stepped: every iteration steps a deep copy
        return None

    def reach(self, node: Node, path: list[tuple[Node, int]], step: Step) -> gym.Env:
        env = copy.deepcopy(self.env)
        for _, a in path:
            step(env, a, False)  # the nodes on the path have their observations already
        return env


STRATEGY_CLASSES: dict[str, type[SimulatorStrategy]] = {
    cls.name: cls for cls in (RestoreSnapshots, ReplayPaths)
}


def make_strategy(name: str) -> SimulatorStrategy:
    """The strategy called ``name`` (one of :data:`rqcli.planning.settings.STRATEGIES`)."""
    return STRATEGY_CLASSES[name]()
