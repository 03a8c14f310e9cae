"""Train the paper's priors at the paper's budgets where this machine allows; evaluate 200 episodes.

    .venv/bin/python benchmarks/priors.py [--only cartpole-soft-dqn,...] [--gail-demo-episodes N]

Stages are resumable: a run directory with a model.zip is not trained again, an evaluation
with a metrics file is not redone. Writes benchmarks/results/priors.md and priors.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from common import RESULTS, RUNS, fmt, load_json, pct

from rqcli.evaluation import evaluate
from rqcli.imitation_priors import train_gail
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.tasks import get_task
from rqcli.training import train_prior

RL = [  # name, task, algo, timesteps, hyperparameter overrides
    ("cartpole-soft-dqn", "cartpole", "soft-dqn", 100_000, None),  # Table 2
    ("mountaincar-sac", "mountaincar", "sac", 100_000, None),  # Table 2
    # Short budgets (the paper: highway 5e5, parking 8e5 steps; ~2.8 h and ~4.7 h here).
    # Highway: exploration and learning rate rescaled to 1e5 steps (highway-env's DQN example
    # uses lr 5e-4); parking: 2 envs instead of 4 so a gradient step follows every 2 env steps.
    (
        "highway-fast-soft-dqn-1e5",
        "highway-fast",
        "soft-dqn",
        100_000,
        {"learning_rate": 5e-4, "exploration_fraction": 0.3},
    ),
    ("parking-sac-1e5", "parking", "sac", 100_000, {"n_envs": 2}),
    # MuJoCo (appendix H): rl_zoo3's SAC defaults at a tenth of the 1e6 steps (~100 steps/s here).
    ("hopper-sac-1e5", "hopper", "sac", 100_000, None),
]
GAIL = [  # name, task, expert stage, timesteps
    ("cartpole-gail", "cartpole", "cartpole-soft-dqn", 100_000),
    ("mountaincar-gail", "mountaincar", "mountaincar-sac", 100_000),
]
TARGETS = {
    "cartpole-soft-dqn": "success >= 95%",
    "mountaincar-sac": "success 100%",
    "cartpole-gail": ">= 90% of expert success",
    "mountaincar-gail": ">= 90% of expert success",
    "highway-fast-soft-dqn-1e5": "a working prior (paper budget 5e5)",
    "parking-sac-1e5": "a working prior (paper budget 8e5)",
    "hopper-sac-1e5": "survives to the time limit (paper budget 1e6)",
    # kept for the record: imitation's default GAIL reward -log(1 - D) on a goal-terminated task
    "mountaincar-gail-positive-200demos": "(GAIL reward -log(1-D): the failure that log D fixes)",
}
METRICS = ("abs_x", "n_neg", "right_lane_share", "no_violation", "z")


def model_path(name: str):
    return RUNS / "priors" / name / "model.zip"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="")
    ap.add_argument(
        "--gail-demo-episodes",
        type=int,
        default=None,
        help="default: appendix Table 3 (CartPole 1000, MountainCar 10000)",
    )
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    only = set(filter(None, args.only.split(",")))
    results = load_json(RESULTS / "priors.json", {})
    for name, task, algo, steps, hp in RL:
        if only and name not in only:
            continue
        if not model_path(name).exists():
            t0 = time.time()
            run_dir = model_path(name).parent
            if (run_dir / "checkpoints" / "model.zip").exists():
                from rqcli.training import resume

                r = resume(run_dir, progress=False)
            else:
                if run_dir.exists():
                    import shutil

                    shutil.rmtree(run_dir)
                r = train_prior(
                    task,
                    algo,
                    timesteps=steps,
                    seed=args.seed,
                    out=run_dir,
                    hp=hp,
                    eval_episodes=0,
                    progress=False,
                    checkpoint_every=10_000,
                    command=["benchmarks/priors.py", name],
                )
            results.setdefault(name, {})["train_wall_time_s"] = round(time.time() - t0, 1)
            results[name]["timesteps"] = int(r.metrics["timesteps"])
            save(results, name)
        _evaluate(results, name, task, args)
    for name, task, expert, steps in GAIL:
        if only and name not in only:
            continue
        if not model_path(expert).exists():
            print(f"[skip] {name}: expert {expert} not trained yet")
            continue
        if not model_path(name).exists():
            t0 = time.time()
            hp = {"demo_episodes": args.gail_demo_episodes} if args.gail_demo_episodes else None
            r = train_gail(
                task,
                expert=model_path(expert),
                timesteps=steps,
                seed=args.seed,
                out=model_path(name).parent,
                hp=hp,
                eval_episodes=0,
                progress=False,
                command=["benchmarks/priors.py", name],
            )
            results.setdefault(name, {})["train_wall_time_s"] = round(time.time() - t0, 1)
            results[name]["timesteps"] = int(r.metrics["timesteps"])
            results[name]["demo_stats"] = r.metrics["demo_stats"]
            save(results, name)
        _evaluate(results, name, task, args)
    write_markdown(load_json(RESULTS / "priors.json", {}))


def save(results: dict, name: str) -> None:
    """Write entry ``name`` into the results file, leaving the others as they are on disk
    (several benchmark processes may write it; one must not put back another's old entries)."""
    merged = load_json(RESULTS / "priors.json", {})
    merged[name] = results[name]
    atomic_write_json(RESULTS / "priors.json", merged)


def _evaluate(results, name, task, args) -> None:
    entry = results.setdefault(name, {})
    run_metrics = load_json(model_path(name).parent / "metrics.json", {})
    for key in ("train_wall_time_s", "timesteps", "demo_stats"):  # if this process didn't train it
        if key not in entry and key in run_metrics:
            entry[key] = run_metrics[key]
    if "eval" in entry and entry["eval"]["episodes"] == args.episodes:
        return
    t = get_task(task)
    res = evaluate(model_path(name), t, addon=None, episodes=args.episodes, seed=1_000_000)
    entry["eval"] = res["summary"]
    save(results, name)


def write_markdown(results) -> None:
    lines = [
        "# Priors",
        "",
        "Trained by `benchmarks/priors.py` on this 2-core CPU machine; evaluated on the **basic** reward over "
        "200 deterministic episodes (seeds 1000000 + i).",
        "",
        "| prior | steps | success | basic return | metric | train wall time | target |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, entry in results.items():
        ev = entry.get("eval")
        if not ev:
            continue
        metric = next((m for m in METRICS if m in ev), None)
        mtxt = f"{metric} {fmt(ev.get(metric), 3)}" if metric else "-"
        lines.append(
            f"| {name} | {entry.get('timesteps', '-')} | {pct(ev['success_rate'])} | {fmt(ev['basic_return'])} | "
            f"{mtxt} | {entry.get('train_wall_time_s', '-')} s | {TARGETS.get(name, '')} |"
        )
    for name, _, _, _, hp in RL:
        if hp and name in results:
            over = ", ".join(f"{k}={v}" for k, v in hp.items())
            lines.append(
                f"\n{name}: hyperparameter overrides {over} (short budget, see the script)."
            )
    lines.append(
        "\nWall times are of one core of a machine that ran another benchmark job at the same time."
    )
    for name, entry in results.items():
        if "demo_stats" in entry:
            d = entry["demo_stats"]
            lines.append(
                f"\n{name}: demonstrations {d['episodes']} episodes / {d['transitions']} transitions "
                f"(mean basic return {d['mean_return']:.2f})."
            )
    lines += shipped_table(RESULTS.parent.parent / "priors")
    atomic_write_text(RESULTS / "priors.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def shipped_table(priors_dir: Path) -> list[str]:
    """The section of priors.md listing the shipped priors (``priors/<task>/<algo>.zip``), one
    row per card ``<algo>.json`` next to its zip: budget, wall time and the 200-episode evaluation
    the card records (cards written by ``ship_prior.py``; the metric is the task's first)."""
    lines = [
        "",
        "## Shipped priors (`priors/`)",
        "",
        "Each zip is policy-only (no optimizer state, no replay buffer) and loads through rq's safe "
        "path; its card (`.json` beside it) has the command, periodic evaluations and notes. "
        "Evaluation: 200 deterministic episodes, seeds 1000000 + i, the basic reward.",
        "",
        "| zip | env | steps of the zip / run trained / planned | train wall time | success | basic return | metric |",
        "|---|---|---|---|---|---|---|",
    ]
    for card_path in sorted(priors_dir.glob("*/*.json")):
        card = json.loads(card_path.read_text())
        ev, metric = card["evaluation"], get_task(card["task"]).metrics[0].name
        wall = card.get("train_wall_time_s")
        zip_path = card_path.with_suffix(".zip").relative_to(priors_dir.parent)
        lines.append(
            f"| `{zip_path}` | {card['env_id']} | {card.get('zip_steps') or '-'} / "
            f"{card['trained_steps_at_least']} / "
            f"{card.get('planned_steps') or '-'} | {f'{wall:.0f} s' if wall else '-'} | "
            f"{pct(ev['success_rate'])} | {ev['basic_return'][0]:.2f} ± {ev['basic_return'][1]:.2f} | "
            f"{metric} {ev[metric][0]:.3f} ± {ev[metric][1]:.3f} |"
        )
    return lines


if __name__ == "__main__":
    main()
