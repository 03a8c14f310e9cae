"""Commands that train: ``rq train-prior``, ``rq demos``, ``rq customize``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rqcli.cli.app import (
    CheckpointOption,
    ConfigOption,
    DeviceOption,
    EvalEpisodesOption,
    ExtraStepsOption,
    HpOption,
    LoadBestOption,
    LoadCheckpointOption,
    LoadFinalOption,
    MetricsJsonOption,
    alpha_hat_flag,
    app,
    console,
    number_or_word,
    print_json,
    print_notice,
    resolve_model,
)
from rqcli.delivery import PRIOR_DELIVERED
from rqcli.errors import RQError


def warn_no_evaluation(eval_episodes: int) -> None:
    if eval_episodes == 0:
        import warnings

        warnings.warn(
            "--eval-episodes 0: no final evaluation, so metrics.json has no returns and whether "
            "the task was kept is not checked",
            stacklevel=2,
        )


@app.command("train-prior")
def train_prior_cmd(
    task: Annotated[
        str, typer.Option("--task", "--env", help="Task name (rq envs) or gymnasium id.")
    ] = "cartpole",
    algo: Annotated[
        str, typer.Option(help="soft-dqn, dqn, ppo, a2c, sac, td3 (RL priors).")
    ] = "soft-dqn",
    method: Annotated[str, typer.Option(help="rl, gail or bc.")] = "rl",
    expert: Annotated[Path | None, typer.Option(help="Expert zip to imitate (gail/bc).")] = None,
    demos: Annotated[
        Path | None, typer.Option(help="Demonstrations made by `rq demos` (gail/bc).")
    ] = None,
    demo_episodes: Annotated[
        int | None, typer.Option(help="Expert episodes to roll out (default: appendix Table 3).")
    ] = None,
    gen_algo: Annotated[
        str | None, typer.Option(help="GAIL generator with --demos: soft-dqn, sac or ppo.")
    ] = None,
    timesteps: Annotated[
        int | None, typer.Option(help="Env steps (default: the task's hyperparameters).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/<task>/<algo>_<seed>).")
    ] = None,
    hp: HpOption = None,
    config: ConfigOption = None,
    checkpoint_every: CheckpointOption = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue an interrupted run directory.")
    ] = None,
    extra_timesteps: ExtraStepsOption = None,
    init_from: Annotated[
        Path | None,
        typer.Option(
            help="Start from this zip's weights (same algo; e.g. a shipped prior), fresh buffer."
        ),
    ] = None,
    eval_episodes: EvalEpisodesOption = 20,
    device: DeviceOption = "cpu",
    as_json: MetricsJsonOption = False,
) -> None:
    """Train a prior on the task's basic reward (RL, or GAIL/BC from an expert)."""
    from rqcli import imitation_priors, training

    progress = not as_json
    warn_no_evaluation(eval_episodes)
    overrides = training_overrides(hp, demo_episodes)
    if init_from is not None and (resume is not None or method != "rl"):
        raise RQError("--init-from starts a new RL run: drop --resume / --method gail|bc")
    if extra_timesteps is not None and resume is None:
        raise RQError("--extra-timesteps extends a run: give it with --resume RUN")
    if resume is not None:
        result = training.resume(
            resume, progress=progress, eval_episodes=eval_episodes, extra_timesteps=extra_timesteps
        )
    elif method == "rl":
        result = training.train_prior(
            task,
            algo,
            timesteps=timesteps,
            seed=seed,
            out=out,
            hp=overrides,
            config_file=config,
            checkpoint_every=checkpoint_every,
            eval_episodes=eval_episodes,
            progress=progress,
            device=device,
            init_from=init_from,
        )
    elif method in ("gail", "bc"):
        if device != "cpu":
            raise RQError(f"--device {device}: gail and bc train on the cpu; drop --device")
        # the two imitation learners take the same demonstrations, output and evaluation options
        shared = dict(
            expert=expert,
            demos=demos,
            seed=seed,
            out=out,
            hp=overrides,
            config_file=config,
            progress=progress,
            eval_episodes=eval_episodes,
        )
        if method == "gail":
            result = imitation_priors.train_gail(
                task, timesteps=timesteps, gen_algo=gen_algo, **shared
            )
        else:
            result = imitation_priors.train_bc(task, **shared)
    else:
        raise RQError(f"unknown --method '{method}'; choose rl, gail or bc")
    _report_run(result, as_json)


def training_overrides(hp: list[str] | None, demo_episodes: int | None) -> dict:
    from rqcli.config import parse_overrides

    overrides = parse_overrides(hp)
    if demo_episodes is not None:
        if demo_episodes < 1:
            raise RQError("--demo-episodes must be at least 1")
        overrides["demo_episodes"] = demo_episodes
    return overrides


def _report_run(result, as_json: bool) -> None:
    if as_json:
        print_json(
            {"run_dir": str(result.run_dir), "model": str(result.model_path), **result.metrics}
        )
        return
    console.print(f"[green]saved[/] {result.model_path}  ({result.wall_time_s:.0f} s)")
    ev = result.metrics.get("eval")
    if ev:
        from rqcli.evaluation import summary_table

        console.print(summary_table(ev))
    kept = result.metrics.get("kept_task")
    if kept:
        console.print(kept["line"])
    if result.metrics.get("note"):
        console.print(f"note: {result.metrics['note']}", highlight=False)
    delivered = result.metrics.get("delivered")
    if delivered:
        console.print(delivered["line"], highlight=False)


@app.command()
def demos(
    expert: Annotated[Path, typer.Argument(help="Expert zip.")],
    task: Annotated[str, typer.Option("--task", "--env", help="Task name or gymnasium id.")],
    episodes: Annotated[int, typer.Option(help="Episodes to record.")] = 100,
    out: Annotated[
        Path, typer.Option(help="Output (imitation's dataset format, a directory).")
    ] = Path("demos"),
    seed: Annotated[int, typer.Option(help="Seed of the rollouts.")] = 0,
    stochastic: Annotated[
        bool, typer.Option(help="Sample the expert's actions instead of its mode.")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Roll out an expert and save demonstrations in imitation's format."""
    from rqcli.imitation_priors import collect_demos, demo_stats

    trajs = collect_demos(expert, task, episodes, seed=seed, deterministic=not stochastic, out=out)
    stats = {"out": str(out), **demo_stats(trajs)}
    if as_json:
        print_json(stats)
    else:
        console.print(
            f"[green]saved[/] {stats['episodes']} episodes, {stats['transitions']} transitions "
            f"(mean basic return {stats['mean_return']:.2f}) to {out}"
        )


@app.command()
def customize(
    prior: Annotated[
        Path,
        typer.Argument(
            help="Prior zip (any SB3 / sb3-contrib algorithm) or an rq / rl_zoo3 run directory."
        ),
    ],
    addon: Annotated[Path, typer.Option(help="Add-on reward file (.yaml or .py).")],
    task: Annotated[
        str | None,
        typer.Option("--task", "--env", help="Task or gymnasium id (default: the prior's)."),
    ] = None,
    omega_prime: Annotated[
        str | None,
        typer.Option(
            help="Weight of log pi (omega * alpha): a number, 'auto', or 'prior' (the prior's alpha)."
        ),
    ] = None,
    alpha_hat: Annotated[
        str | None,
        typer.Option(
            help="Temperature of the customized policy: a number, 'omega' (= omega'; a zero "
            "add-on then gives back the prior) or 'auto' (SAC)."
        ),
    ] = None,
    timesteps: Annotated[
        int | None, typer.Option(help="Env steps (default: the prior's budget).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default runs/<task>/residual-*_<seed>).")
    ] = None,
    prior_temperature: Annotated[
        float | None, typer.Option(help="Boltzmann temperature for a plain DQN prior.")
    ] = None,
    prior_std: Annotated[
        float | None, typer.Option(help="Gaussian std for a TD3/DDPG prior (in [-1, 1] units).")
    ] = None,
    warmstart_steps: Annotated[
        int | None, typer.Option(help="Steps with omega' scaled up (appendix E.2).")
    ] = None,
    warmstart_scale: Annotated[
        float | None, typer.Option(help="The warm-start factor on omega'.")
    ] = None,
    hp: HpOption = None,
    config: ConfigOption = None,
    checkpoint_every: CheckpointOption = None,
    resume: Annotated[
        Path | None, typer.Option(help="Continue an interrupted customization run.")
    ] = None,
    extra_timesteps: ExtraStepsOption = None,
    select_points: Annotated[
        int,
        typer.Option(
            min=0,
            help="Evaluations over the run; the best that kept the task is delivered, else the "
            "prior (exit 3). 0: deliver the last weights.",
        ),
    ] = 10,
    eval_episodes: EvalEpisodesOption = 20,
    device: DeviceOption = "cpu",
    as_json: MetricsJsonOption = False,
    load_final: LoadFinalOption = False,
    load_best: LoadBestOption = False,
    load_checkpoint: LoadCheckpointOption = None,
) -> None:
    """Customize a prior to an add-on reward with residual Q-learning (DQN or SAC)."""
    from rqcli import customization as lib
    from rqcli import training

    if extra_timesteps is not None and resume is None:
        raise RQError("--extra-timesteps extends a run: give it with --resume RUN")
    warn_no_evaluation(eval_episodes)
    prior, notice = resolve_model(prior, load_final, load_best, load_checkpoint)
    if resume is not None:
        result = training.resume(
            resume,
            progress=not as_json,
            eval_episodes=eval_episodes,
            extra_timesteps=extra_timesteps,
            prior=prior,  # refused if it is not the run's prior (sha256)
            addon=addon,
        )
        print_notice(notice)
        _report_run(result, as_json)
        return

    from rqcli.omega import scale_summary

    def show_scale(scale) -> None:
        if not as_json:
            console.print(scale_summary(scale))

    result = lib.customize(
        prior,
        addon,
        task=task,
        omega_prime=number_or_word(omega_prime, "--omega-prime", ("auto", "prior")),
        alpha_hat=alpha_hat_flag(alpha_hat),
        timesteps=timesteps,
        seed=seed,
        out=out,
        hp=hp,
        config_file=config,
        prior_temperature=prior_temperature,
        prior_std=prior_std,
        warmstart_steps=warmstart_steps,
        warmstart_scale=warmstart_scale,
        checkpoint_every=checkpoint_every,
        eval_episodes=eval_episodes,
        select_points=select_points,
        device=device,
        progress=not as_json,
        on_scale=show_scale,
    )
    print_notice(notice)
    _report_run(result, as_json)
    if (result.metrics.get("delivered") or {}).get("kind") == "prior":
        raise typer.Exit(PRIOR_DELIVERED)  # scripts: no checkpoint kept the task
