"""The ``rq`` application: the typer app, the options several commands share, output helpers
and ``main`` (warnings to stderr, exit codes: 2 with one line for bad input, 130 on Ctrl-C)."""

from __future__ import annotations

import errno
import json
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from rqcli.errors import RQError

app = typer.Typer(
    add_completion=True,
    no_args_is_help=True,
    help="rq: customize a trained policy to an add-on reward with residual Q-learning.",
    pretty_exceptions_enable=False,
)
addon_app = typer.Typer(no_args_is_help=True, help="Inspect add-on reward files.")
app.add_typer(addon_app, name="addon")
# In a terminal rich fits its width; into a file or a pipe (and no COLUMNS set) tables are not
# folded at rich's default 80 columns.
_WIDE = None if sys.stdout.isatty() or "COLUMNS" in os.environ else 200
console = Console(width=_WIDE)
err_console = Console(stderr=True, width=_WIDE)

# Options shared by the training commands (train-prior, customize, compare).
HpOption = Annotated[
    list[str] | None,
    typer.Option("--hp", help="Override a hyperparameter: key=value (repeatable)."),
]
ConfigOption = Annotated[Path | None, typer.Option(help="YAML file of hyperparameters.")]
ExtraStepsOption = Annotated[
    int | None, typer.Option(help="With --resume: train N more env steps than the run's budget.")
]
CheckpointOption = Annotated[
    int | None, typer.Option(help="Save model + replay buffer every N steps.")
]
EvalEpisodesOption = Annotated[
    int,
    typer.Option(
        min=0, help="Episodes of the final evaluation in metrics.json (0: none, with a warning)."
    ),
]
DeviceOption = Annotated[
    str, typer.Option(help="Torch device of the networks: cpu, cuda, cuda:N, mps or auto.")
]
MetricsJsonOption = Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")]
# Options shared by the commands that evaluate (eval, plan).
EvalOutOption = Annotated[
    Path | None, typer.Option(help="Write metrics.json and episodes.csv here.")
]
JsonOption = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
# Which model of a run directory (rl_zoo3's enjoy flags); a zip is always taken as given.
LoadFinalOption = Annotated[
    bool,
    typer.Option(
        "--load-final", help="Of a run directory: the final model (default: best, else final)."
    ),
]
LoadBestOption = Annotated[
    bool, typer.Option("--load-best", help="Of a run directory: its best_model.zip (required).")
]
LoadCheckpointOption = Annotated[
    int | None,
    typer.Option("--load-checkpoint", help="Of a run directory: the checkpoint at N steps."),
]


def resolve_model(
    path: Path, load_final: bool, load_best: bool, checkpoint: int | None
) -> tuple[Path, str | None]:
    """The zip a MODEL argument names (see :func:`rqcli.sources.resolve_source`), and a notice
    saying which file of a run directory it took and whether observation normalization is on
    (None for a plain zip). Commands print the notice once they have succeeded, so that bad
    input stays one line."""
    from rqcli.sources import resolve_source

    if load_final and load_best:
        raise RQError("give --load-final or --load-best, not both")
    pick = "final" if load_final else "best" if load_best else "auto"
    source = resolve_source(path, pick=pick, checkpoint=checkpoint)
    notice = None
    if Path(path).is_dir() or source.stats is not None:
        notice = f"model: {source.describe()}"
    return source.zip, notice


def print_notice(notice: str | None) -> None:
    if notice:
        err_console.print(escape(notice), highlight=False, soft_wrap=True)


def _version(value: bool) -> None:
    if value:
        from rqcli import __version__

        console.print(f"rq {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", help="Print rq's version and exit.", is_eager=True, callback=_version
        ),
    ] = False,
) -> None:
    """rq: customize a trained policy to an add-on reward with residual Q-learning."""


def print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=float) + "\n")


def number_or_word(value: str | None, flag: str, words: tuple[str, ...] = ("auto",)):
    """Parse a flag that is a number or one of ``words`` (e.g. ``auto``); None stays None."""
    if value is None or value in words:
        return value
    try:
        return float(value)
    except ValueError:
        choices = " or ".join(f"'{w}'" for w in words)
        raise RQError(f"{flag} must be a number or {choices}, got '{value}'") from None


def alpha_hat_flag(value: str | None):
    """--alpha-hat: a number, 'auto', 'omega' or SB3's 'auto_<init>' (checked by the library)."""
    if isinstance(value, str) and value.startswith("auto_"):
        return value
    try:
        return number_or_word(value, "--alpha-hat", ("auto", "omega"))
    except RQError as err:
        raise RQError(f"{err} (or SB3's 'auto_<number>')") from None


def _usage_exceptions() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """(usage errors, aborts) of the click that typer runs: its bundled copy, or click itself."""
    usage: list[type] = []
    aborts: list[type] = []
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            mod = __import__(name, fromlist=["ClickException"])
        except ImportError:
            continue
        usage.append(mod.ClickException)
        if hasattr(mod, "Abort"):
            aborts.append(mod.Abort)
    if hasattr(typer, "Abort"):
        aborts.append(typer.Abort)
    return tuple(usage), tuple(aborts)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    err_console.print(
        f"[yellow]warning:[/] {escape(str(message))}", highlight=False, soft_wrap=True
    )


_WRITE_ERRNOS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EPERM, errno.EACCES}


def main() -> None:
    import warnings

    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering (before mujoco loads)
    from rqcli.runtime import configure_torch

    configure_torch()
    warnings.showwarning = _show_warning  # one line on stderr: --json keeps stdout pure JSON
    debug = "--debug" in sys.argv
    usage_errors, aborts = _usage_exceptions()
    try:
        code = app(standalone_mode=False)  # typer.Exit(n) comes back as n here
    except RQError as exc:
        if debug:
            raise
        message = " ".join(str(exc).split())  # one line, whatever the message embeds (YAML's)
        err_console.print(f"[red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        sys.exit(exc.exit_code)
    except (typer.Exit, SystemExit) as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt) and str(exc.__cause__):
            err_console.print(f"interrupted: {escape(str(exc.__cause__))}", soft_wrap=True)
        sys.exit(getattr(exc, "exit_code", getattr(exc, "code", 0)))
    except KeyboardInterrupt as exc:
        err_console.print(f"interrupted: {escape(str(exc))}" if str(exc) else "interrupted")
        sys.exit(130)
    except usage_errors as exc:  # usage errors: click's message on one line, exit 2
        if debug:
            raise
        ctx = getattr(exc, "ctx", None)
        where = f"; see {ctx.command_path} --help" if ctx is not None else "; see rq --help"
        message = " ".join(exc.format_message().split()).rstrip(".")
        err_console.print(
            f"[red]error:[/] {escape(message)}{escape(where)}", highlight=False, soft_wrap=True
        )
        sys.exit(getattr(exc, "exit_code", 2) or 2)
    except aborts:
        sys.exit(1)
    except Exception as exc:  # a bug, not bad input: one line, the traceback behind --debug
        if debug:
            raise
        if isinstance(exc, OSError) and exc.errno in _WRITE_ERRNOS:  # the disk, not rq
            where = f" {exc.filename}" if exc.filename else ""
            err_console.print(
                f"[red]error:[/] cannot write{escape(where)}: {escape(exc.strerror or str(exc))}; "
                "free some space or choose another --out",
                highlight=False,
                soft_wrap=True,
            )
            sys.exit(2)
        err_console.print(
            f"[red]internal error:[/] {type(exc).__name__}: {escape(str(exc))} "
            "(a bug in rq: rerun with --debug for the traceback and report it)",
            highlight=False,
            soft_wrap=True,
        )
        sys.exit(1)
    if isinstance(code, int) and code:
        sys.exit(code)
