"""Commands over several policies: ``rq plan``, ``rq compare``, ``rq demo``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rqcli.cli.app import (
    EvalOutOption,
    HpOption,
    JsonOption,
    app,
    console,
    err_console,
    number_or_word,
    print_json,
)
from rqcli.errors import RQError


@app.command()
def plan(
    task: Annotated[str, typer.Option("--task", "--env", help="Task (discrete actions).")],
    prior: Annotated[Path, typer.Option(help="Prior zip giving log pi.")],
    addon: Annotated[Path | None, typer.Option(help="Add-on reward (default: the task's).")] = None,
    iterations: Annotated[
        int, typer.Option(help="Search iterations per decision (paper: 150).")
    ] = 150,
    horizon: Annotated[int, typer.Option(help="Planning depth H (paper: 6).")] = 6,
    omega_prime: Annotated[float, typer.Option(help="Weight of log pi (paper: 1).")] = 1.0,
    alpha_hat: Annotated[float, typer.Option(help="Temperature of the customized policy.")] = 1.0,
    epsilon: Annotated[
        float, typer.Option(help="Exploration coefficient (paper: 0.1 RL prior, 1 IL prior).")
    ] = 1.0,
    gamma: Annotated[float | None, typer.Option(help="Discount (default: the prior's).")] = None,
    episodes: Annotated[
        int, typer.Option(help="Episodes to run with the planner in the loop.")
    ] = 10,
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    max_steps: Annotated[int | None, typer.Option(help="Cut episodes after N decisions.")] = None,
    prior_temperature: Annotated[
        float | None, typer.Option(help="Boltzmann temperature for a plain DQN prior.")
    ] = None,
    no_prior_in_tree: Annotated[
        bool, typer.Option(help="Leave log pi out of the tree policy (authors' code).")
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            help="Processes per decision (root parallelization, iterations split; pays on "
            "highway-env, not on cheap envs like CartPole)."
        ),
    ] = 1,
    out: EvalOutOption = None,
    as_json: JsonOption = False,
) -> None:
    """Zero-shot customization: residual max-entropy MCTS with the simulator as the model."""
    from rich.progress import Progress

    from rqcli.evaluation import summary_table, write_eval_outputs
    from rqcli.planning import PlanSettings, decision_line
    from rqcli.planning import plan as run_plan
    from rqcli.tasks import get_task

    settings = PlanSettings(
        iterations=iterations,
        horizon=horizon,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        epsilon=epsilon,
        gamma=gamma,
        tree_policy_uses_prior=not no_prior_in_tree,
        max_steps=max_steps,
        workers=workers,
    )
    task_obj = get_task(task)
    per_episode = max_steps or task_obj.max_episode_steps
    bar, tid = Progress(console=err_console, disable=as_json), None

    def advance(i: int, step: int) -> None:
        nonlocal tid
        if tid is None:  # started at the first step, so an input error prints alone
            bar.start()
            title = f"planning {task_obj.name} ({iterations} it x H{horizon})"
            tid = bar.add_task(title, total=episodes * per_episode)
        bar.update(tid, completed=i * per_episode + step)

    try:
        result = run_plan(
            task_obj,
            prior,
            addon,
            settings,
            episodes,
            seed,
            prior_temperature=prior_temperature,
            progress=advance,
        )
    finally:
        if tid is not None:
            bar.stop()
    if out is not None:
        write_eval_outputs(result, out)
    if as_json:
        print_json(result["summary"])
        return
    console.print(summary_table(result["summary"]))
    console.print(decision_line(result["summary"]))


def _seeds(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise RQError(
            f"--seeds expects comma-separated integers like 0,1,2, got '{text}'"
        ) from None


@app.command("compare")
def compare_cmd(
    task: Annotated[str, typer.Option("--task", "--env", help="Task name or gymnasium id.")],
    prior: Annotated[Path, typer.Option(help="Prior zip.")],
    addon: Annotated[Path | None, typer.Option(help="Add-on reward (default: the task's).")] = None,
    methods: Annotated[
        str,
        typer.Option(
            help="Comma-separated: prior,residual,greedy,kl-reward,likelihood-reward,full,mcts."
        ),
    ] = "prior,residual,greedy,kl-reward,likelihood-reward,full",
    timesteps: Annotated[
        int | None, typer.Option(help="Env steps per trained method (default: the prior's).")
    ] = None,
    seeds: Annotated[str, typer.Option(help="Training seeds, comma-separated.")] = "0,1,2",
    episodes: Annotated[
        int, typer.Option(help="Evaluation episodes (the same for every method).")
    ] = 200,
    out: Annotated[
        Path, typer.Option(help="Output directory (results.md, results.json, plots, runs/).")
    ] = Path("runs/compare"),
    omega_prime: Annotated[
        str | None, typer.Option(help="omega' for every method (number, 'auto' or 'prior').")
    ] = None,
    alpha_hat: Annotated[str | None, typer.Option(help="alpha_hat for every method.")] = None,
    prior_temperature: Annotated[
        float | None, typer.Option(help="Boltzmann temperature for a plain DQN prior.")
    ] = None,
    hp: HpOption = None,
    mcts_iterations: Annotated[int, typer.Option(help="MCTS iterations per decision.")] = 50,
    mcts_horizon: Annotated[int, typer.Option(help="MCTS horizon.")] = 6,
    mcts_episodes: Annotated[int, typer.Option(help="Episodes for mcts (costly).")] = 20,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Checkpoint trained runs every N steps; a rerun continues from them."),
    ] = None,
    backend: Annotated[
        str, typer.Option(help="Where the units run: local (this machine) or ray (a Ray cluster).")
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(help="Ray cluster HOST:PORT or 'auto' (default: start a local Ray)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(
            help="Units at once: local processes (default 1 = in this process) or the local "
            "Ray's CPUs (default: all cores)."
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print results.json on stdout.")] = False,
) -> None:
    """Prior vs residual vs the baselines of appendix F, same budget, same evaluation episodes.

    Units run in this process, in a local process pool (--workers K) or as Ray tasks
    (--backend ray [--address HOST:PORT]); <out>/status.json shows each unit's state."""
    from rqcli.comparison import compare, make_progress

    kw = dict(
        methods=[m.strip() for m in methods.split(",") if m.strip()],
        timesteps=timesteps,
        seeds=_seeds(seeds),
        episodes=episodes,
        out=out,
        hp=hp,
        omega_prime=number_or_word(omega_prime, "--omega-prime", ("auto", "prior")),
        alpha_hat=number_or_word(alpha_hat, "--alpha-hat"),
        prior_temperature=prior_temperature,
        mcts_kwargs={"iterations": mcts_iterations, "horizon": mcts_horizon},
        mcts_episodes=mcts_episodes,
        checkpoint_every=checkpoint_every,
        backend=backend,
        workers=workers,
        address=address,
    )
    if as_json:
        print_json(compare(task, prior, addon, progress=None, **kw))
        return
    # the bar starts with the first unit (an input error before it stays one line)
    res = compare(task, prior, addon, progress=make_progress(console=err_console), **kw)
    console.print((Path(out) / "results.md").read_text())
    console.print(f"wrote {', '.join(str(v) for v in res.get('files', {}).values())}")


@app.command()
def demo(
    task: Annotated[str, typer.Option("--task", help="Task to run the pipeline on.")] = "cartpole",
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("runs/demo"),
    timesteps: Annotated[
        int | None, typer.Option(help="Steps for the prior and each customization.")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes.")] = 200,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """End to end: train a prior, customize it, train the greedy baseline, evaluate, report."""
    from rqcli.demo import run_demo

    result = run_demo(
        task,
        out=out,
        timesteps=timesteps,
        seed=seed,
        episodes=episodes,
        progress=True,
        console=console,
    )
    console.print((Path(out) / "compare" / "results.md").read_text())
    console.print(f"[green]wrote[/] {result['report']} in {result['timings']['total']:.0f} s")
