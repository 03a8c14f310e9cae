"""Commands that run a policy: ``rq eval``, ``rq render``, ``rq trajectories``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from rqcli.cli.app import (
    EvalOutOption,
    JsonOption,
    LoadBestOption,
    LoadCheckpointOption,
    LoadFinalOption,
    app,
    console,
    print_json,
    print_notice,
    resolve_model,
)
from rqcli.errors import RQError


@app.command("eval")
def eval_cmd(
    model: Annotated[
        Path, typer.Argument(help="Any zip rq or SB3 produced, or an rq / rl_zoo3 run directory.")
    ],
    task: Annotated[
        str | None,
        typer.Option("--task", "--env", help="Task or gymnasium id (default: the run's)."),
    ] = None,
    addon: Annotated[
        Path | None, typer.Option(help="Add-on reward to score (default: the run's or the task's).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes.")] = 200,
    seed: Annotated[
        int, typer.Option(help="Episode i is seeded seed + i (the same episodes as compare's).")
    ] = 1_000_000,
    n_envs: Annotated[int | None, typer.Option(help="Parallel envs (default: auto).")] = None,
    stochastic: Annotated[
        bool, typer.Option(help="Sample actions instead of the deterministic policy.")
    ] = False,
    out: EvalOutOption = None,
    as_json: JsonOption = False,
    load_final: LoadFinalOption = False,
    load_best: LoadBestOption = False,
    load_checkpoint: LoadCheckpointOption = None,
) -> None:
    """Evaluate a policy: basic / add-on / total returns, success and the task's metrics."""
    from rqcli.evaluation import evaluate, summary_table, write_eval_outputs
    from rqcli.inputs import resolve_eval_target
    from rqcli.run_dirs import check_new_output

    model, notice = resolve_model(model, load_final, load_best, load_checkpoint)
    task_obj, addon_obj = resolve_eval_target(model, task, addon)
    if out is not None:
        check_new_output(out, "rq eval")  # before the episodes, not after
    result = evaluate(
        model,
        task_obj,
        addon=addon_obj,
        episodes=episodes,
        seed=seed,
        n_envs=n_envs,
        deterministic=not stochastic,
    )
    print_notice(notice)
    if out is not None:
        write_eval_outputs(result, out)
    if as_json:
        print_json(result["summary"])
        return
    console.print(summary_table(result["summary"]))
    if out is not None:
        console.print(f"wrote {out}/metrics.json and {out}/episodes.csv")


@app.command()
def render(
    model: Annotated[Path, typer.Argument(help="Model zip.")],
    task: Annotated[
        str | None, typer.Option("--task", "--env", help="Task (default: the run's).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to render.")] = 1,
    seed: Annotated[
        int, typer.Option(help="Episode i is seeded seed + i (default: rq eval's episodes).")
    ] = 1_000_000,
    out: Annotated[Path, typer.Option(help="Output .gif or .mp4.")] = Path("episode.gif"),
    max_steps: Annotated[
        int | None, typer.Option(min=1, help="Cut each episode after N steps.")
    ] = None,
    fps: Annotated[int | None, typer.Option(help="Frames per second (default: the env's).")] = None,
    every: Annotated[int, typer.Option(help="Keep one frame in K.")] = 1,
    stochastic: Annotated[bool, typer.Option(help="Sample actions.")] = False,
    addon: Annotated[
        Path | None,
        typer.Option(help="Add-on whose return the frames show (default: the task's)."),
    ] = None,
) -> None:
    """Render episodes headless to a GIF or MP4, step and returns drawn on every frame."""
    from rqcli.inputs import infer_task
    from rqcli.render import render_episodes

    task_obj = infer_task(Path(model), None, task)
    result = render_episodes(
        model,
        task_obj,
        episodes=episodes,
        seed=seed,
        out=out,
        max_steps=max_steps,
        fps=fps,
        every=every,
        deterministic=not stochastic,
        addon=addon if addon is not None else task_obj.default_addon_path,
    )
    console.print(f"wrote {result.path} ({result.frames} frames)")


@app.command()
def trajectories(
    models: Annotated[
        list[str], typer.Argument(help="MODEL.zip or LABEL=MODEL.zip, several to overlay.")
    ],
    task: Annotated[
        str | None, typer.Option("--task", "--env", help="Task (default: the first run's).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes per model.")] = 1,
    seed: Annotated[
        int, typer.Option(help="Episode i is seeded seed + i (default: rq eval's episodes).")
    ] = 1_000_000,
    out: Annotated[Path, typer.Option(help="Output PNG.")] = Path("trajectories.png"),
    max_steps: Annotated[
        int | None, typer.Option(min=1, help="Cut each episode after N steps.")
    ] = None,
    target: Annotated[
        list[str] | None,
        typer.Option(help="A reference line on the plotted axis: a number (e.g. 0.5), repeatable."),
    ] = None,
) -> None:
    """Plot trajectories (CartPole x(t), parking paths with bay lines, MuJoCo x-y, ...)."""
    from rqcli.inputs import infer_task, labelled_models
    from rqcli.plots import trajectory_plot

    labelled = labelled_models(models)
    targets = {}
    for text in target or []:
        try:
            value = float(text)
        except ValueError:
            raise RQError(f"--target expects a number on the plotted axis, got {text!r}") from None
        if not math.isfinite(value):
            raise RQError(f"--target must be finite, got {text!r}")
        targets[f"{value:g}"] = value
    task_obj = infer_task(Path(next(iter(labelled.values()))), None, task)
    result = trajectory_plot(
        labelled,
        task_obj,
        episodes=episodes,
        seed=seed,
        out=out,
        max_steps=max_steps,
        targets=targets,
    )
    console.print(f"wrote {result['path']} ({result['kind']})")
