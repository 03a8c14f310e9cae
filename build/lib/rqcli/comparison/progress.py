"""Progress of a comparison: a rich bar of units done / total, or a plain callback.

With a parallel backend the bar's text counts the units by state (running, queued,
retried) and each running unit gets a row of its own ("<unit>: running on <node>", then its
latest note), removed when it is done; ``status.json`` (:mod:`rqcli.backends.status`) holds
the same states for scripts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rqcli.backends.base import DONE, FAILED, NOTE, RETRYING, RUNNING, Event
from rqcli.errors import RQError
from rqcli.progress import progress_bar

ProgressFn = Callable[[int, int, str], Any]  # progress(units_done, units_total, description)


def make_progress(console=None):
    """The rich Progress ``rq compare`` shows: what runs now, units done / total, elapsed, ETA."""
    return progress_bar("runs", console=console)


class Reporter:
    """Adapts ``progress`` (None, True, a rich Progress or a callback) to update/advance/close.

    ``total``: the units this call runs; ``skipped``: those finished by an earlier call (shown
    as "(N done earlier)"). A rich Progress gets one task, started and stopped here when it is
    not running yet; a callback gets ``(done, total, description)`` at every update.
    """

    def __init__(self, progress, total: int, skipped: int, per_unit: bool = False):
        self.total, self.done, self.skipped = total, 0, skipped
        self.per_unit = per_unit  # one row per running unit (parallel backends)
        self.states: dict[str, str] = {}  # unit key -> its latest state
        self.nodes: dict[str, str] = {}
        self.retried = 0
        self.rows: dict[str, Any] = {}  # unit key -> rich task id of its row
        self.callback: ProgressFn | None = None
        self.rich = None
        self._owns = False
        if progress is True:
            progress = make_progress()
        if progress is None or progress is False:
            return
        if hasattr(progress, "add_task") and hasattr(progress, "update"):
            self.rich = progress
            live = getattr(progress, "live", None)
            if live is not None and not live.is_started:
                progress.start()
                self._owns = True
            self.task_id = progress.add_task(
                self._text("starting"), total=max(total, 1), completed=0
            )
        elif callable(progress):
            self.callback = progress
        else:
            raise RQError(
                "progress must be a rich.progress.Progress, a callable(done, total, description) or None"
            )

    def _text(self, what: str) -> str:
        skip = f" ({self.skipped} done earlier)" if self.skipped else ""
        return f"compare {self.done}/{self.total}{skip}{self._counts()}: {what}"

    def _counts(self) -> str:
        if not self.per_unit:
            return ""
        running = sum(s == RUNNING for s in self.states.values())
        queued = self.total - self.done - running
        retried = f", {self.retried} retried" if self.retried else ""
        return f" [{running} running, {max(queued, 0)} queued{retried}]"

    def event(self, ev: Event, label: str) -> None:
        """A unit's state changed (or it said what it does): update the text and its row."""
        if ev.state == NOTE:
            text = ev.note or ""
        else:
            self.states[ev.key] = ev.state
            if ev.node:
                self.nodes[ev.key] = ev.node
            if ev.state == RETRYING:
                self.retried += 1
            where = self.nodes.get(ev.key)
            text = {
                RUNNING: f"{label}: running" + (f" on {where}" if where else ""),
                RETRYING: f"{label}: its worker died, queued again",
                FAILED: f"{label}: failed ({ev.error})",
                DONE: f"{label}: done",
            }.get(ev.state, f"{label}: {ev.state}")
            if ev.state == RUNNING and ev.attempt > 1:
                text += f" (attempt {ev.attempt})"
        if ev.state == DONE:
            self._row(ev.key, None)
            return  # advance() reports it
        if self.per_unit:
            self._row(ev.key, text)
        self.update(text)

    def _row(self, key: str, text: str | None) -> None:
        """Show ``text`` in the unit's own row (None: remove the row)."""
        if self.rich is None or not self.per_unit:
            return
        if text is None:
            if key in self.rows:
                self.rich.remove_task(self.rows.pop(key))
            return
        if key not in self.rows:
            self.rows[key] = self.rich.add_task(f"  {text}", total=None)
        else:
            self.rich.update(self.rows[key], description=f"  {text}")

    def update(self, what: str) -> None:
        """Say what runs now (the count does not move)."""
        if self.rich is not None:
            self.rich.update(self.task_id, description=self._text(what), completed=self.done)
        elif self.callback is not None:
            self.callback(self.done, self.total, what)

    def advance(self, what: str) -> None:
        """One more unit done."""
        self.done += 1
        self.update(what)

    def close(self) -> None:
        """Remove the unit rows; stop the rich bar if this reporter started it."""
        for key in list(self.rows):
            self._row(key, None)
        if self.rich is not None and self._owns:
            self.rich.stop()
