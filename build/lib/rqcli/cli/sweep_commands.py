"""``rq sweep``: the basic-vs-add-on front of a customization over omega'."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rqcli.cli.app import HpOption, app, console, err_console, print_json


@app.command("sweep")
def sweep_cmd(
    prior: Annotated[Path, typer.Argument(help="Prior zip, or an rq / rl_zoo3 run directory.")],
    addon: Annotated[Path | None, typer.Option(help="Add-on reward (default: the task's).")] = None,
    task: Annotated[
        str | None, typer.Option("--task", "--env", help="Task (default: the prior run's).")
    ] = None,
    omega_prime: Annotated[
        str,
        typer.Option(
            help="omega' values: multiples of auto (0.3x), numbers, or 'prior', comma-separated."
        ),
    ] = "0.1x,0.3x,1x,3x,10x",
    alpha_hat: Annotated[
        str | None,
        typer.Option(
            help="alpha_hat for every point: a number, 'auto' (SAC) or 'omega' (= omega')."
        ),
    ] = None,
    seeds: Annotated[str, typer.Option(help="Training seeds, comma-separated.")] = "0,1,2",
    timesteps: Annotated[int | None, typer.Option(help="Env steps per run.")] = None,
    episodes: Annotated[
        int, typer.Option(help="Evaluation episodes (the same for every point).")
    ] = 200,
    out: Annotated[Path, typer.Option(help="Output directory (front.md/json/png, runs/).")] = Path(
        "runs/sweep"
    ),
    hp: HpOption = None,
    prior_temperature: Annotated[
        float | None, typer.Option(help="Boltzmann temperature for a plain DQN prior.")
    ] = None,
    full: Annotated[bool, typer.Option(help="Also train RL full (r + r_R) per seed.")] = True,
    backend: Annotated[str, typer.Option(help="local or ray.")] = "local",
    workers: Annotated[
        int | None, typer.Option(help="Units run at once (local processes).")
    ] = None,
    address: Annotated[str | None, typer.Option(help="Ray cluster HOST:PORT (or auto).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print front.json on stdout.")] = False,
) -> None:
    """Residual runs over a grid of omega' x seeds: the front of basic vs add-on return."""
    from rqcli.checks import parse_int_list
    from rqcli.cli.app import alpha_hat_flag
    from rqcli.comparison import make_progress
    from rqcli.sweep import sweep

    kw = dict(
        addon=addon,
        task=task,
        omega_primes=omega_prime,
        alpha_hat=alpha_hat_flag(alpha_hat),
        seeds=parse_int_list(seeds, "--seeds"),
        timesteps=timesteps,
        episodes=episodes,
        out=out,
        hp=hp,
        prior_temperature=prior_temperature,
        full=full,
        backend=backend,
        workers=workers,
        address=address,
    )
    kw["seeds"] = _int_list(kw["seeds"])
    if as_json:
        print_json(sweep(prior, progress=None, **kw))
        return
    # the bar starts with the first unit (an input error before it stays one line)
    front = sweep(prior, progress=make_progress(console=err_console), **kw)
    console.print((Path(out) / "front.md").read_text())
    console.print(f"wrote {', '.join(front['files'].values())}")


def _int_list(items: list[str]) -> list[int]:
    from rqcli.errors import RQError

    try:
        return [int(x) for x in items]
    except ValueError:
        raise RQError(f"--seeds expects comma-separated integers like 0,1,2, got {items}") from None
