"""``rq demo``: the main job end to end, on CartPole by default.

1. train a soft-DQN prior on the basic reward (SAC on continuous tasks);
2. customize it with the task's default add-on (``rewards/cartpole_center.yaml``: stay centred),
   and train the greedy baseline (appendix F.1) with the same budget;
3. evaluate prior, residual and greedy on the same 200 episodes (``rq compare``);
4. write ``<out>/report.md``: the results table, learning curves, a trajectory plot (prior vs
   customized) and a GIF of the customized policy.

Every stage is skipped when its output exists, so an interrupted demo resumes.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import gymnasium as gym

from rqcli.checks import check_count, check_optional_count, check_seed
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_text
from rqcli.run_dirs import check_new_output, mark_output
from rqcli.tasks import get_task

# (prior steps, steps of each customization) per task, sized so that the CartPole demo finishes
# in < 10 minutes on a 2-core CPU machine. The paper uses 1e5 for both on CartPole; measured
# here: a 5e4-step customization already reaches about 0.5x the prior's mean |x| (0.118 vs 0.24
# over 3 seeds, benchmarks/results/compare-cartpole.md), while a soft-DQN trained 5e4 steps from
# scratch succeeds in only ~half the episodes, so the prior keeps the paper's 1e5.
DEMO_BUDGETS = {
    "cartpole": (100_000, 50_000),
    "mountaincar": (100_000, 50_000),
    "highway-fast": (20_000, 20_000),
    "highway": (20_000, 20_000),
    "parking": (100_000, 100_000),
    "hopper": (100_000, 100_000),
    "ant": (100_000, 100_000),
    "humanoid": (100_000, 100_000),
}


def run_demo(
    task: str = "cartpole",
    out: str | Path = "runs/demo",
    timesteps: int | None = None,
    seed: int = 0,
    episodes: int = 200,
    progress: bool = True,
    console=None,
    gif_steps: int = 300,
) -> dict[str, Any]:
    from rqcli.comparison import compare, make_progress
    from rqcli.plots import trajectory_plot
    from rqcli.render import render_episodes
    from rqcli.training import train_prior

    t_start = time.time()
    task_obj = get_task(task)
    if task_obj.default_addon is None:
        raise RQError(
            f"task '{task_obj.name}' has no default add-on; the demo runs on the paper's tasks (rq envs)"
        )
    episodes = check_count(episodes, "--episodes")
    seed = check_seed(seed)
    timesteps = check_optional_count(timesteps, "--timesteps")
    # a file, under a file, unwritable, or holding what no demo wrote: refused; a demo's own
    # earlier output is continued (its trained prior is reused)
    out = check_new_output(out, "rq demo", kind="demo")
    mark_output(out, "demo")
    prior_budget, budget = DEMO_BUDGETS.get(task_obj.name, (100_000, 50_000))
    if timesteps is not None:
        prior_budget = budget = int(timesteps)
    discrete = isinstance(task_obj.spaces()[1], gym.spaces.Discrete)
    algo = "soft-dqn" if discrete else "sac"
    addon = task_obj.default_addon_path
    timings: dict[str, float] = {}

    prior_dir = out / "prior"
    if not (prior_dir / "model.zip").exists():
        if prior_dir.exists():
            import shutil

            shutil.rmtree(prior_dir)
        t0 = time.time()
        if console is not None:
            console.print(
                f"[bold]1/4[/] training a {algo} prior on {task_obj.name}'s basic reward ({prior_budget} steps)"
            )
        train_prior(
            task_obj,
            algo,
            timesteps=prior_budget,
            seed=seed,
            out=prior_dir,
            eval_episodes=0,
            progress=progress,
        )
        timings["prior"] = time.time() - t0
    # rl_zoo3's convention: the best of the periodic evaluations (basic reward), since soft-DQN's
    # final CartPole snapshot can land in one of its oscillations (measured: 47.5% success at the
    # last step, 97% for the best evaluation, same run)
    prior = (
        prior_dir / "best_model.zip"
        if (prior_dir / "best_model.zip").exists()
        else prior_dir / "model.zip"
    )

    if console is not None:
        console.print(
            f"[bold]2-3/4[/] customizing (residual) and the greedy baseline, {budget} steps each; "
            f"evaluating over {episodes} episodes"
        )
    t0 = time.time()
    kwargs = dict(
        methods=("prior", "residual", "greedy"),
        timesteps=budget,
        seeds=(seed,),
        episodes=episodes,
        out=out / "compare",
    )
    if progress:
        with make_progress(console=console) as bar:
            results = compare(task_obj, prior, addon, progress=bar, **kwargs)
    else:
        results = compare(task_obj, prior, addon, progress=None, **kwargs)
    timings["customize+greedy+eval"] = time.time() - t0

    if console is not None:
        console.print("[bold]4/4[/] pictures and report")
    residual = out / "compare" / "runs" / f"residual_{seed}" / "model.zip"
    t0 = time.time()
    traj = trajectory_plot(
        {"prior": prior, "customized (residual)": residual},
        task_obj,
        episodes=min(episodes, 10),
        seed=seed,
        out=out / "trajectories.png",
    )
    gif = render_episodes(
        residual,
        task_obj,
        episodes=1,
        seed=seed,
        out=out / "customized.gif",
        max_steps=gif_steps,
        every=2,
    )
    timings["pictures"] = time.time() - t0
    timings["total"] = time.time() - t_start
    report = _report(task_obj, results, out, prior_budget, budget, episodes, traj, gif, timings)
    atomic_write_text(out / "report.md", report)
    return {"report": str(out / "report.md"), "results": results, "timings": timings}


def _report(
    task, results, out: Path, prior_budget: int, budget: int, episodes: int, traj, gif, timings
) -> str:
    table = (out / "compare" / "results.md").read_text()
    files = results.get("files", {})

    def rel(p) -> str:
        return str(Path(p).resolve().relative_to(out.resolve())) if p else ""

    lines = [
        f"# rq demo: {task.name}",
        "",
        f"A prior trained on the basic reward ({task.basic_text}) for {prior_budget} steps, customized by residual Q-learning with the add-on "
        f"`{task.addon_text}` ({budget} steps), against the greedy baseline (appendix F.1) with the same "
        f"budget; all evaluated on the same {episodes} episodes.",
        "",
        "## Results",
        "",
        table.split("\n", 1)[1] if table.startswith("#") else table,
        "",
    ]
    if files.get("curves"):
        lines += ["## Learning curves", "", f"![learning curves]({rel(files['curves'])})", ""]
    if files.get("bars"):
        lines += [f"![metrics]({rel(files['bars'])})", ""]
    lines += [
        "## Behaviour",
        "",
        f"![trajectories]({rel(traj['path'])})",
        "",
        f"![customized policy]({rel(gif.path)})",
        "",
        "## Wall time",
        "",
    ]
    lines += [f"- {k}: {v:.0f} s" for k, v in timings.items()]
    return "\n".join(lines) + "\n"
