"""The ``rq`` command line: parse, call one library function, print. No logic lives here.

``app`` (typer) and ``main`` live in :mod:`rqcli.cli.app`; the commands register on it from
the ``*_commands`` modules, grouped by what they do, in the order ``rq --help`` lists them.
"""

# isort: skip_file
from rqcli.cli.app import app, main
from rqcli.cli import (
    inspect_commands,
    train_commands,
    eval_commands,
    compare_commands,
    sweep_commands,
)

__all__ = [
    "app",
    "main",
    "inspect_commands",
    "train_commands",
    "eval_commands",
    "compare_commands",
    "sweep_commands",
]
