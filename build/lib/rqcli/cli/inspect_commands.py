"""Commands that inspect: ``rq envs`` and ``rq addon check``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from rqcli.cli.app import (
    addon_app,
    app,
    console,
    err_console,
    print_json,
)
from rqcli.errors import RQError


@app.command()
def envs(as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """List the tasks: env id, action space, basic reward, default add-on, metrics."""
    from rqcli.tasks import TASKS

    rows = [t.summary() for t in TASKS.values()]
    if as_json:
        print_json(rows)
        return
    # Task names, ids and spaces are what users type: never wrapped or cut; the long texts
    # (basic reward, success) follow the table as one line per task, so 80 columns suffice.
    table = Table(title="rq tasks (any gymnasium id also works as --task / --env)")
    for col in ("task", "env id", "actions"):
        table.add_column(col, no_wrap=True)
    table.add_column("default add-on r_R", overflow="fold")
    details = []
    for r in rows:
        env_id, _, note = r["env_id"].partition(" (")
        cells = (r["task"], env_id, r["action_space"], r["default_addon"])
        table.add_row(*(escape(c) for c in cells))
        extra = f" ({note}" if note else ""
        details.append(
            f"[bold]{escape(r['task'])}[/]{escape(extra)}: r = {escape(r['basic_reward'])}; "
            f"success = {escape(r['success'])}; metrics: {escape(', '.join(r['metrics']))}; "
            f"add-on features: {escape(', '.join(r['addon_features']))}"
        )
    console.print(table)
    console.print(
        "basic reward r, success, metrics and the features a YAML add-on may name (besides "
        "obs, action, next_obs, info) per task:"
    )
    for line in details:
        console.print(line, highlight=False)


@addon_app.command("check")
def addon_check(
    file: Annotated[Path, typer.Argument(help="Add-on reward file (.yaml or .py).")],
    task: Annotated[
        str | None, typer.Option("--task", "--env", help="Task name or gymnasium id.")
    ] = None,
    steps: Annotated[int, typer.Option(help="Random-rollout steps.")] = 200,
    seed: Annotated[int, typer.Option(help="Seed of the rollout.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Load an add-on and run it on a short random rollout: per-step min/mean/max."""
    from rqcli.addon_check import check_addon

    result = check_addon(file, task, steps=steps, seed=seed)
    if as_json:
        print_json(result)
        if result["errors"]:
            raise typer.Exit(2)
        return
    if result["errors"]:  # the add-on failed: that one line is the answer, no table
        more = len(result["errors"]) - 1
        raise RQError(result["errors"][0] + (f" (and {more} more errors)" if more else ""))
    console.print(
        f"[bold]{result['addon']}[/] ({result['kind']}: {result['definition']}) on task "
        f"[bold]{result['task']}[/], {steps} random steps, {result['episodes_finished']} episodes finished"
    )
    table = Table()
    for col in ("channel", "min", "mean", "max"):
        table.add_column(col, justify="right" if col != "channel" else "left")
    for ch, s in result["per_step"].items():
        table.add_row(ch, f"{s['min']:.4g}", f"{s['mean']:.4g}", f"{s['max']:.4g}")
    console.print(table)
    for line in result["warnings"]:
        err_console.print(f"[yellow]warning:[/] {escape(line)}")
    if result["errors"]:
        for line in result["errors"]:
            err_console.print(f"[red]error:[/] {escape(line)}", soft_wrap=True)
        raise typer.Exit(2)
    console.print(f"[green]no errors in {result['steps']} steps[/]")
