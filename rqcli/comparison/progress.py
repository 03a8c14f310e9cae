"""Progress of a comparison: a rich bar of units done / total, or a plain callback."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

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

    def __init__(self, progress, total: int, skipped: int):
        self.total, self.done, self.skipped = total, 0, skipped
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
        return f"compare {self.done}/{self.total}{skip}: {what}"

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
        """Stop the rich bar if this reporter started it."""
        if self.rich is not None and self._owns:
            self.rich.stop()
