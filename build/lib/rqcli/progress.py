"""The rich progress bar every long rq command shows: what runs, done / total, elapsed, ETA."""

from __future__ import annotations

import re


def progress_bar(unit: str, *extra_fields: str, console=None):
    """A ``rich.progress.Progress``: description, bar, ``done/total unit``, ``extra_fields``
    (column templates such as ``"{task.fields[ret]}"``), elapsed time and ETA."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if not (console or Console(stderr=True)).is_terminal:
        return PlainProgress(unit, extra_fields)  # a log or a pipe: plain lines, no redrawn bar
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(unit),
        *(TextColumn(f) for f in extra_fields),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


class PlainProgress:
    """What :func:`progress_bar` gives when the output is not a terminal (a log file, CI, a
    pipe): one plain line per task at most every ``every_s`` seconds and at each tenth of the
    work, on stderr; no cursor tricks, no line cut at 80 columns. It offers the part of
    ``rich.progress.Progress``'s interface rq uses."""

    def __init__(self, unit: str, templates=(), every_s: float = 30.0, stream=None):
        import sys

        self.unit, self.templates, self.every_s = unit, tuple(templates), every_s
        self.stream = stream if stream is not None else sys.stderr
        self.live = self  # Reporter asks ``progress.live.is_started``
        self.is_started = False
        self._tasks: dict[int, dict] = {}
        self._next = 0

    def start(self) -> None:
        self.is_started = True

    def stop(self) -> None:
        for task in self._tasks.values():
            self._print(task)
        self.is_started = False

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def add_task(
        self, description: str, total: float | None = None, completed: float = 0, **fields
    ):
        import time

        self._next += 1
        self._tasks[self._next] = {
            "description": description,
            "total": total,
            "completed": completed,
            "fields": fields,
            "start": time.monotonic(),
            "printed": -1.0,
            "tenth": -1,
        }
        return self._next

    def remove_task(self, task_id: int) -> None:
        self._tasks.pop(task_id, None)

    def update(self, task_id, completed=None, advance=None, description=None, total=None, **fields):
        import time

        task = self._tasks.get(task_id)
        if task is None:
            return
        if completed is not None:
            task["completed"] = completed
        if advance is not None:
            task["completed"] += advance
        if description is not None:
            task["description"] = description
        if total is not None:
            task["total"] = total
        task["fields"].update(fields)
        tenth = int(10 * task["completed"] / task["total"]) if task["total"] else -1
        now = time.monotonic()
        if tenth > task["tenth"] or now - task["printed"] >= self.every_s:
            task["tenth"] = tenth
            self._print(task)

    def advance(self, task_id, amount: float = 1) -> None:
        self.update(task_id, advance=amount)

    def _print(self, task: dict) -> None:
        import time

        now = time.monotonic()
        task["printed"] = now
        done, total = task["completed"], task["total"]
        elapsed = now - task["start"]
        parts = [f"{task['description']}: {int(done)}/{int(total) if total else '?'} {self.unit}"]
        if total:
            parts.append(f"({100 * done / total:.0f} %)")
        parts.append(f"{elapsed:.0f} s elapsed")
        if total and done:
            parts.append(f"ETA {max(elapsed * (total - done) / done, 0):.0f} s")
        fields = task["fields"]
        shown = [
            re.sub(r"\{task\.fields\[(\w+)\]\}", lambda m: str(fields.get(m.group(1), "")), t)
            for t in self.templates
        ]
        extra = ", ".join(s.strip() for s in shown if s.strip())
        line = " ".join(parts) + (f", {extra}" if extra else "")
        print(line, file=self.stream, flush=True)
