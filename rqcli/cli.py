"""The ``rq`` command line: parse, call the library, print. No logic lives here."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from rqcli.errors import RQError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="rq: customize a trained policy to an add-on reward with residual Q-learning.",
    pretty_exceptions_enable=False,
)
addon_app = typer.Typer(no_args_is_help=True, help="Inspect add-on reward files.")
app.add_typer(addon_app, name="addon")
console = Console()
err_console = Console(stderr=True)
_STATE = {"debug": False}


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    _STATE["debug"] = debug


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=float) + "\n")


@app.command()
def envs(as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """List the tasks: env id, action space, basic reward, default add-on, metrics."""
    from rqcli.tasks import TASKS

    rows = [t.summary() for t in TASKS.values()]
    if as_json:
        _print_json(rows)
        return
    table = Table(title="rq tasks (any gymnasium id also works as --task / --env)")
    for col in ("task", "env id", "actions", "basic reward r", "default add-on r_R", "metrics", "success"):
        table.add_column(col)
    for r in rows:
        cells = (r["task"], r["env_id"], r["action_space"], r["basic_reward"], r["default_addon"],
                 ", ".join(r["metrics"]), r["success"])
        table.add_row(*(escape(c) for c in cells))
    console.print(table)


@addon_app.command("check")
def addon_check(
    file: Annotated[Path, typer.Argument(help="Add-on reward file (.yaml or .py).")],
    task: Annotated[str | None, typer.Option("--task", "--env", help="Task name or gymnasium id.")] = None,
    steps: Annotated[int, typer.Option(help="Random-rollout steps.")] = 200,
    seed: Annotated[int, typer.Option(help="Seed of the rollout.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Load an add-on and run it on a short random rollout: per-step min/mean/max."""
    from rqcli.addons import check_addon

    result = check_addon(file, task, steps=steps, seed=seed)
    if as_json:
        _print_json(result)
        return
    console.print(f"[bold]{result['addon']}[/] ({result['kind']}: {result['definition']}) on task "
                  f"[bold]{result['task']}[/], {steps} random steps, {result['episodes_finished']} episodes finished")
    table = Table()
    for col in ("channel", "min", "mean", "max"):
        table.add_column(col, justify="right" if col != "channel" else "left")
    for ch, s in result["per_step"].items():
        table.add_row(ch, f"{s['min']:.4g}", f"{s['mean']:.4g}", f"{s['max']:.4g}")
    console.print(table)
    console.print("[green]no errors found[/]")


def main() -> None:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    debug = "--debug" in sys.argv
    try:
        app(standalone_mode=False)
    except RQError as exc:
        if debug:
            raise
        err_console.print(f"[red]error:[/] {exc}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (typer.Exit, SystemExit) as exc:
        sys.exit(getattr(exc, "exit_code", getattr(exc, "code", 0)))
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            sys.exit(2)
        if isinstance(exc, click.exceptions.Abort):
            sys.exit(1)
        raise


if __name__ == "__main__":
    main()
