"""The rich progress bar every long rq command shows: what runs, done / total, elapsed, ETA."""

from __future__ import annotations


def progress_bar(unit: str, *extra_fields: str, console=None):
    """A ``rich.progress.Progress``: description, bar, ``done/total unit``, ``extra_fields``
    (column templates such as ``"{task.fields[ret]}"``), elapsed time and ETA."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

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
