"""``status.json``: the state of every unit of a grid, rewritten atomically at every change.

Layout (``docs/scaling.md``)::

    {"backend": {...}, "outcome": "running" | "finished" | "failed" | "interrupted",
     "started": t0, "updated": t, "counts": {"queued": n, "running": n, ...},
     "units": {key: {"label", "state", "attempt", "retries", "node", "pid", "note",
                     "started", "finished", "wall_s", "error", "earlier"}}}

``state`` is one of queued / running / retrying (its worker died; it runs again) / done /
failed; ``earlier``: finished by an earlier call and skipped. Times are Unix seconds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rqcli.backends.base import DONE, FAILED, NOTE, QUEUED, RETRYING, RUNNING, Event
from rqcli.io_utils import atomic_write_json

STATES = (QUEUED, RUNNING, RETRYING, DONE, FAILED)


class GridStatus:
    """Per-unit state (fed :class:`~rqcli.backends.base.Event` s) and its JSON file."""

    def __init__(
        self,
        path: Path | None,
        backend: dict[str, Any],
        todo: Sequence[tuple[str, str]],
        earlier: Sequence[tuple[str, str]] = (),
    ):
        self.path, self.backend = path, backend
        self.started = time.time()
        self.outcome = "running"
        self.units: dict[str, dict[str, Any]] = {}
        for key, label in earlier:
            self.units[key] = self._entry(label, DONE, earlier=True)
        for key, label in todo:
            self.units[key] = self._entry(label, QUEUED)
        self.write()

    @staticmethod
    def _entry(label: str, state: str, earlier: bool = False) -> dict[str, Any]:
        return {
            "label": label,
            "state": state,
            "attempt": 0,
            "retries": 0,
            "node": None,
            "pid": None,
            "note": None,
            "started": None,
            "finished": None,
            "wall_s": None,
            "error": None,
            "earlier": earlier,
        }

    def __call__(self, ev: Event) -> None:
        unit = self.units.get(ev.key)
        if unit is None:
            return
        if ev.state == NOTE:
            unit["note"] = ev.note
        else:
            unit["state"] = ev.state
            if ev.state == RUNNING:
                unit.update(attempt=ev.attempt, node=ev.node, pid=ev.pid, started=ev.time)
                unit["finished"] = unit["wall_s"] = None
            elif ev.state == RETRYING:
                unit["retries"] += 1
                unit["error"] = ev.error
            elif ev.state in (DONE, FAILED):
                unit["finished"] = ev.time
                if unit["started"] is not None:
                    unit["wall_s"] = round(ev.time - unit["started"], 3)
                if ev.error:
                    unit["error"] = ev.error
        self.write()

    def counts(self) -> dict[str, int]:
        out = {s: 0 for s in STATES}
        out["earlier"] = 0
        for unit in self.units.values():
            out["earlier" if unit["earlier"] else unit["state"]] += 1
        return out

    def finish(self, outcome: str) -> None:
        """The grid is over: ``finished``, ``failed`` or ``interrupted`` (running -> queued)."""
        self.outcome = outcome
        if outcome != "finished":
            for unit in self.units.values():
                if unit["state"] in (RUNNING, RETRYING):
                    unit["state"] = QUEUED
        self.write()

    def as_dict(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "outcome": self.outcome,
            "started": self.started,
            "updated": time.time(),
            "counts": self.counts(),
            "units": self.units,
        }

    def write(self) -> None:
        if self.path is not None:
            atomic_write_json(self.path, self.as_dict())
