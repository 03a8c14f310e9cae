"""Commands over several policies: ``rq plan``, ``rq compare``, ``rq demo``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rqcli.cli.app import (
    EvalOutOption,
    HpOption,
    JsonOption,
    alpha_hat_flag,
    app,
    console,
    err_console,
    number_or_word,
    print_json,
)
from rqcli.errors import RQError


@app.command()
def plan(
    task: Annotated[str, typer.Option("--task", "--env", help="Task name or gymnasium id.")],
    prior: Annotated[Path, typer.Option(help="Prior zip giving log pi.")],
    addon: Annotated[Path | None, typer.Option(help="Add-on reward (default: the task's).")] = None,
    planner: Annotated[
        str,
        typer.Option(help="mcts (discrete actions), mppi (continuous) or auto (by the task)."),
    ] = "auto",
    iterations: Annotated[
        int | None,
        typer.Option(help="MCTS: iterations per decision (paper: 150); MPPI: passes (1)."),
    ] = None,
    horizon: Annotated[
        int | None, typer.Option(help="Planning depth H (MCTS: 6, the paper's; MPPI: 16).")
    ] = None,
    omega_prime: Annotated[
        str | None,
        typer.Option(
            help="Weight of log pi: a number, or for MPPI 'auto'/'prior' (MCTS: 1; MPPI: auto)."
        ),
    ] = None,
    alpha_hat: Annotated[float, typer.Option(help="MCTS: temperature of the policy.")] = 1.0,
    epsilon: Annotated[
        float, typer.Option(help="MCTS: exploration (paper: 0.1 RL prior, 1 IL prior).")
    ] = 1.0,
    samples: Annotated[int, typer.Option(help="MPPI: sampled sequences K.")] = 64,
    lam: Annotated[
        float, typer.Option("--lambda", help="MPPI: temperature of the sample weights.")
    ] = 1.0,
    noise_std: Annotated[
        float, typer.Option(help="MPPI: perturbation std in [-1, 1] action units.")
    ] = 0.3,
    threads: Annotated[int, typer.Option(help="MPPI: threads of mujoco.rollout.")] = 2,
    gamma: Annotated[float | None, typer.Option(help="Discount (default: the prior's).")] = None,
    episodes: Annotated[
        int, typer.Option(help="Episodes to run with the planner in the loop.")
    ] = 10,
    seed: Annotated[
        int, typer.Option(help="Episode i is seeded seed + i (default: rq eval's episodes).")
    ] = 1_000_000,
    max_steps: Annotated[int | None, typer.Option(help="Cut episodes after N decisions.")] = None,
    prior_temperature: Annotated[
        float | None, typer.Option(help="Boltzmann temperature for a plain DQN prior.")
    ] = None,
    no_prior_in_tree: Annotated[
        bool,
        typer.Option(
            "--no-prior-in-tree",
            help="MCTS: leave log pi out of the tree policy (authors' code).",
        ),
    ] = False,
    workers: Annotated[
        int,
        typer.Option(
            help="MCTS: processes per decision (root parallelization, iterations split; pays "
            "on highway-env, not on cheap envs like CartPole)."
        ),
    ] = 1,
    out: EvalOutOption = None,
    as_json: JsonOption = False,
) -> None:
    """Zero-shot customization with the simulator as the model: residual max-entropy MCTS
    (discrete actions) or residual MPPI (continuous actions)."""
    from rich.progress import Progress

    from rqcli.evaluation import summary_table, write_eval_outputs
    from rqcli.planning import MPPISettings, PlanSettings, decision_line
    from rqcli.planning import plan as run_plan
    from rqcli.tasks import get_task

    task_obj = get_task(task)
    if planner == "auto":
        import gymnasium as gym

        discrete = isinstance(task_obj.spaces()[1], gym.spaces.Discrete)
        planner = "mcts" if discrete else "mppi"
    w = number_or_word(omega_prime, "--omega-prime", ("auto", "prior"))
    if planner == "mppi":
        settings = MPPISettings(
            samples=samples,
            horizon=16 if horizon is None else horizon,
            lam=lam,
            noise_std=noise_std,
            omega_prime="auto" if w is None else w,
            iterations=1 if iterations is None else iterations,
            gamma=gamma,
            max_steps=max_steps,
            threads=threads,
        )
    elif planner == "mcts":
        settings = PlanSettings(
            iterations=150 if iterations is None else iterations,
            horizon=6 if horizon is None else horizon,
            omega_prime=1.0 if w is None else w,
            alpha_hat=alpha_hat,
            epsilon=epsilon,
            gamma=gamma,
            tree_policy_uses_prior=not no_prior_in_tree,
            max_steps=max_steps,
            workers=workers,
        )
    else:
        raise RQError(f"unknown --planner '{planner}'; choose auto, mcts or mppi")
    per_episode = max_steps or task_obj.max_episode_steps
    if out is not None:
        from rqcli.run_dirs import check_new_output

        check_new_output(out, "rq plan")  # before planning, not after
    bar, tid = Progress(console=err_console, disable=as_json), None

    def advance(i: int, step: int) -> None:
        nonlocal tid
        if tid is None:  # started at the first step, so an input error prints alone
            bar.start()
            title = f"planning {task_obj.name} ({planner}, H{settings.horizon})"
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
    from rqcli.checks import parse_int_list

    return parse_int_list(text, "--seeds")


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
        methods=methods,
        timesteps=timesteps,
        seeds=_seeds(seeds),
        episodes=episodes,
        out=out,
        hp=hp,
        omega_prime=number_or_word(omega_prime, "--omega-prime", ("auto", "prior")),
        alpha_hat=alpha_hat_flag(alpha_hat),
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
