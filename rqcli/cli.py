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

# Options shared by the training commands (train-prior, customize, compare).
HpOption = Annotated[
    list[str] | None,
    typer.Option("--hp", help="Override a hyperparameter: key=value (repeatable)."),
]
ConfigOption = Annotated[Path | None, typer.Option(help="YAML file of hyperparameters.")]
CheckpointOption = Annotated[
    int | None, typer.Option(help="Save model + replay buffer every N steps.")
]
EvalEpisodesOption = Annotated[
    int, typer.Option(help="Episodes of the final evaluation in metrics.json.")
]
MetricsJsonOption = Annotated[bool, typer.Option("--json", help="Print the metrics as JSON.")]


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
    for col in (
        "task",
        "env id",
        "actions",
        "basic reward r",
        "default add-on r_R",
        "metrics",
        "success",
    ):
        table.add_column(col)
    for r in rows:
        cells = (
            r["task"],
            r["env_id"],
            r["action_space"],
            r["basic_reward"],
            r["default_addon"],
            ", ".join(r["metrics"]),
            r["success"],
        )
        table.add_row(*(escape(c) for c in cells))
    console.print(table)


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
    from rqcli.addons import check_addon

    result = check_addon(file, task, steps=steps, seed=seed)
    if as_json:
        _print_json(result)
        return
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
    console.print("[green]no errors found[/]")


def _list_opt(values: list[str] | None) -> list[str]:
    return list(values or [])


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
    eval_episodes: EvalEpisodesOption = 20,
    as_json: MetricsJsonOption = False,
) -> None:
    """Train a prior on the task's basic reward (RL, or GAIL/BC from an expert)."""
    from rqcli import imitation_priors, training

    progress = not as_json
    overrides = training_overrides(hp, demo_episodes)
    if resume is not None:
        result = training.resume(resume, progress=progress, eval_episodes=eval_episodes)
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
        )
    elif method in ("gail", "bc"):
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
        _print_json(
            {"run_dir": str(result.run_dir), "model": str(result.model_path), **result.metrics}
        )
        return
    console.print(f"[green]saved[/] {result.model_path}  ({result.wall_time_s:.0f} s)")
    ev = result.metrics.get("eval")
    if ev:
        from rqcli.evaluation import summary_table

        console.print(summary_table(ev))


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
        _print_json(stats)
    else:
        console.print(
            f"[green]saved[/] {stats['episodes']} episodes, {stats['transitions']} transitions "
            f"(mean basic return {stats['mean_return']:.2f}) to {out}"
        )


def _number_or_auto(value: str | None, flag: str, words: tuple[str, ...] = ("auto",)):
    if value is None or value in words:
        return value
    try:
        return float(value)
    except ValueError:
        choices = " or ".join(f"'{w}'" for w in words)
        raise RQError(f"{flag} must be a number or {choices}, got '{value}'") from None


@app.command()
def customize(
    prior: Annotated[
        Path,
        typer.Argument(help="Prior zip (any SB3 algorithm; rq priors carry their temperature)."),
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
        str | None, typer.Option(help="Temperature of the customized policy ('auto' for SAC).")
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
    eval_episodes: EvalEpisodesOption = 20,
    as_json: MetricsJsonOption = False,
) -> None:
    """Customize a prior to an add-on reward with residual Q-learning (DQN or SAC)."""
    from rqcli import customize as lib
    from rqcli import training

    if resume is not None:
        _report_run(
            training.resume(resume, progress=not as_json, eval_episodes=eval_episodes), as_json
        )
        return

    def show_scale(scale) -> None:
        if as_json:
            return
        console.print(
            f"prior term omega' * gap = {scale.omega_prime:.4g} x {scale.prior_gap:.3g} = "
            f"{scale.omega_prime * scale.prior_gap:.3g} nats vs add-on range {scale.addon_range:.3g} per step "
            f"(ratio {scale.ratio:.2g}){' [auto omega]' if scale.auto else ''}"
        )
        if scale.dominated:
            err_console.print(
                f"[yellow]warning:[/] the prior term dominates the add-on by {scale.ratio:.0f}x: customization "
                "will barely move the policy; try --omega-prime auto (or smaller)"
            )
        if scale.weak:
            err_console.print(
                f"[yellow]warning:[/] the add-on outweighs the prior term {1 / scale.ratio:.0f}x: the "
                "customized policy may give up the basic task; try --omega-prime auto (or larger)"
            )

    result = lib.customize(
        prior,
        addon,
        task=task,
        omega_prime=_number_or_auto(omega_prime, "--omega-prime", ("auto", "prior")),
        alpha_hat=_number_or_auto(alpha_hat, "--alpha-hat"),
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
        progress=not as_json,
        on_scale=show_scale,
    )
    _report_run(result, as_json)


@app.command("eval")
def eval_cmd(
    model: Annotated[Path, typer.Argument(help="Any zip rq or SB3 produced.")],
    task: Annotated[
        str | None,
        typer.Option("--task", "--env", help="Task or gymnasium id (default: the run's)."),
    ] = None,
    addon: Annotated[
        Path | None, typer.Option(help="Add-on reward to score (default: the run's or the task's).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes.")] = 200,
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    n_envs: Annotated[int | None, typer.Option(help="Parallel envs (default: auto).")] = None,
    stochastic: Annotated[
        bool, typer.Option(help="Sample actions instead of the deterministic policy.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option(help="Write metrics.json and episodes.csv here.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Evaluate a policy: basic / add-on / total returns, success and the task's metrics."""
    from rqcli.evaluation import evaluate, summary_table, write_eval_outputs

    task_obj, addon_obj = resolve_eval_target(model, task, addon)
    if episodes < 1:
        raise RQError("--episodes must be at least 1")
    result = evaluate(
        model,
        task_obj,
        addon=addon_obj,
        episodes=episodes,
        seed=seed,
        n_envs=n_envs,
        deterministic=not stochastic,
    )
    if out is not None:
        write_eval_outputs(result, out)
    if as_json:
        _print_json(result["summary"])
        return
    console.print(summary_table(result["summary"]))
    if out is not None:
        console.print(f"wrote {out}/metrics.json and {out}/episodes.csv")


def resolve_eval_target(model: Path, task: str | None, addon: Path | None):
    """The task and add-on to score a model with: flags, else the run's config, else the task default."""
    from rqcli.addons import load_addon
    from rqcli.customize import infer_task

    if not Path(model).exists():
        raise RQError(f"model file not found: {model}")
    task_obj = infer_task(Path(model), addon, task)
    if addon is None:
        cfg = Path(model).parent / "config.yaml"
        run_addon = None
        if cfg.exists():
            import yaml

            run_addon = (yaml.safe_load(cfg.read_text()) or {}).get("addon")
        candidate = run_addon or task_obj.default_addon_path
        addon_obj = load_addon(candidate, task_obj) if candidate else None
    else:
        addon_obj = load_addon(addon, task_obj)
    return task_obj, addon_obj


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
    out: Annotated[
        Path | None, typer.Option(help="Write metrics.json and episodes.csv here.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
) -> None:
    """Zero-shot customization: residual max-entropy MCTS with the simulator as the model."""
    from rqcli.addons import load_addon
    from rqcli.evaluation import summarize, summary_table, write_eval_outputs
    from rqcli.planning import plan_episodes
    from rqcli.priors import load_prior
    from rqcli.tasks import get_task

    if iterations < 1 or horizon < 1:
        raise RQError("--iterations and --horizon must be at least 1")
    if episodes < 1:
        raise RQError("--episodes must be at least 1")
    task_obj = get_task(task)
    import gymnasium as gym

    if not isinstance(task_obj.spaces()[1], gym.spaces.Discrete):
        raise RQError(
            f"rq plan needs discrete actions; task '{task_obj.name}' is continuous: use "
            f"`rq customize PRIOR.zip --addon FILE --task {task_obj.name}` (residual SAC) instead"
        )
    addon_obj = (
        load_addon(addon or task_obj.default_addon_path, task_obj)
        if (addon or task_obj.default_addon)
        else None
    )
    if addon_obj is None:
        raise RQError("rq plan needs an add-on reward: --addon FILE")
    prior_obj = load_prior(prior, task_obj, temperature=prior_temperature)
    from rich.progress import Progress

    total = episodes * (max_steps or task_obj.max_episode_steps)
    with Progress(console=err_console, disable=as_json) as bar:
        tid = bar.add_task(f"planning {task_obj.name} ({iterations} it x H{horizon})", total=total)
        records = plan_episodes(
            task_obj,
            prior_obj,
            addon_obj,
            episodes,
            seed,
            iterations=iterations,
            horizon=horizon,
            omega_prime=omega_prime,
            alpha_hat=alpha_hat,
            epsilon=epsilon,
            gamma=gamma,
            max_steps=max_steps,
            tree_policy_uses_prior=not no_prior_in_tree,
            workers=workers,
            progress=lambda i, step: bar.update(
                tid, completed=i * (max_steps or task_obj.max_episode_steps) + step
            ),
        )
    summary = summarize(records, task_obj)
    for key in ("decisions_per_second", "env_steps_per_decision", "outside_env_share"):
        vals = [r[key] for r in records if r.get(key) is not None]
        summary[key] = float(sum(vals) / len(vals)) if vals else None
    summary["planner"] = {
        "iterations": iterations,
        "horizon": horizon,
        "omega_prime": omega_prime,
        "alpha_hat": alpha_hat,
        "epsilon": epsilon,
        "tree_policy_uses_prior": not no_prior_in_tree,
        "workers": workers,
    }
    if out is not None:
        write_eval_outputs({"summary": summary, "episodes": records}, out)
    if as_json:
        _print_json(summary)
        return
    console.print(summary_table(summary))
    console.print(
        f"{summary['decisions_per_second']:.3g} decisions/s, {summary['env_steps_per_decision']:.0f} env "
        f"steps per decision, {100 * summary['outside_env_share']:.1f}% of planning time outside env steps"
    )


@app.command()
def render(
    model: Annotated[Path, typer.Argument(help="Model zip.")],
    task: Annotated[
        str | None, typer.Option("--task", "--env", help="Task (default: the run's).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to render.")] = 1,
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    out: Annotated[Path, typer.Option(help="Output .gif or .mp4.")] = Path("episode.gif"),
    max_steps: Annotated[int | None, typer.Option(help="Cut each episode after N steps.")] = None,
    fps: Annotated[int | None, typer.Option(help="Frames per second (default: the env's).")] = None,
    every: Annotated[int, typer.Option(help="Keep one frame in K.")] = 1,
    stochastic: Annotated[bool, typer.Option(help="Sample actions.")] = False,
) -> None:
    """Render episodes headless to a GIF or MP4."""
    from rqcli.customize import infer_task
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
    seed: Annotated[int, typer.Option(help="Episode i is seeded seed + i.")] = 0,
    out: Annotated[Path, typer.Option(help="Output PNG.")] = Path("trajectories.png"),
    max_steps: Annotated[int | None, typer.Option(help="Cut each episode after N steps.")] = None,
) -> None:
    """Plot trajectories (CartPole x(t), parking paths with bay lines, MuJoCo x-y, ...)."""
    from rqcli.customize import infer_task
    from rqcli.plots import trajectory_plot

    labelled = {}
    for item in models:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = Path(item).parent.name or Path(item).stem, item
        if not Path(path).exists():
            raise RQError(f"model file not found: {path}")
        labelled[label] = path
    task_obj = infer_task(Path(next(iter(labelled.values()))), None, task)
    result = trajectory_plot(
        labelled, task_obj, episodes=episodes, seed=seed, out=out, max_steps=max_steps
    )
    console.print(f"wrote {result['path']} ({result['kind']})")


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
    as_json: Annotated[bool, typer.Option("--json", help="Print results.json on stdout.")] = False,
) -> None:
    """Prior vs residual vs the baselines of appendix F, same budget, same evaluation episodes."""
    from rqcli.compare import compare, make_progress

    kw = dict(
        methods=[m.strip() for m in methods.split(",") if m.strip()],
        timesteps=timesteps,
        seeds=_seeds(seeds),
        episodes=episodes,
        out=out,
        hp=hp,
        omega_prime=_number_or_auto(omega_prime, "--omega-prime", ("auto", "prior")),
        alpha_hat=_number_or_auto(alpha_hat, "--alpha-hat"),
        prior_temperature=prior_temperature,
        mcts_kwargs={"iterations": mcts_iterations, "horizon": mcts_horizon},
        mcts_episodes=mcts_episodes,
        checkpoint_every=checkpoint_every,
    )
    if as_json:
        _print_json(compare(task, prior, addon, progress=None, **kw))
        return
    with make_progress(console=err_console) as bar:
        res = compare(task, prior, addon, progress=bar, **kw)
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


def main() -> None:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    os.environ.setdefault(
        "MUJOCO_GL", "egl"
    )  # headless MuJoCo rendering (before mujoco is imported)
    import torch

    # rq trains small MLPs on the CPU: one thread is fastest and doesn't oversubscribe the cores
    # when several runs share a machine. RQ_TORCH_THREADS=N overrides.
    torch.set_num_threads(int(os.environ.get("RQ_TORCH_THREADS", "1")))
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
