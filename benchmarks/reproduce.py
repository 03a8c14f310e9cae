"""Reproduce the paper's protocol for one task and put our numbers next to the appendix's.

    .venv/bin/python benchmarks/reproduce.py --task mountaincar [--budget paper|short] [--seeds 0,1,2]

Protocol (appendix E-F): an RL prior on the basic reward, a GAIL prior imitating it, then for
each prior: residual Q-learning, the greedy baseline (F.1) and, once, RL full on the total
reward; 200 evaluation episodes, identical for every policy. ``--budget paper`` uses the
appendix's step counts (Table 2/3); ``short`` divides them by 10 (and demonstrations by 10) to
fit a CPU session. Every stage is resumable (run directories under benchmarks/runs/reproduce/).
Writes benchmarks/results/reproduce-<task>.md with the budget actually used and wall times.

``--tag NAME`` runs a variant (say, other ``--hp``) in its own run root and writes
reproduce-<task>-NAME.md; variants share the priors. ``--prior-rl ZIP`` / ``--prior-il ZIP``
reuse priors trained elsewhere (by default the ones ``benchmarks/priors.py`` trained at the
paper budget, when they exist); the report says which.
"""

from __future__ import annotations

import argparse
import sys
import time

from common import RESULTS, ROOT, RUNS, load_json

from rqcli.comparison import compare
from rqcli.imitation_priors import train_gail
from rqcli.io_utils import atomic_write_text
from rqcli.tasks import get_task
from rqcli.training import train_prior

PRIOR_ALGO = {
    "cartpole": "soft-dqn",
    "mountaincar": "sac",
    "highway": "soft-dqn",
    "highway-fast": "soft-dqn",
    "parking": "sac",
    "hopper": "sac",
    "ant": "sac",
    "humanoid": "sac",
}
# the paper's budgets (Table 2, docs/tasks.md); the appendix states none for MuJoCo: those
# three are rl_zoo3's SAC budgets, marked "rl_zoo3" in the report
PAPER_STEPS = {
    "cartpole": 100_000,
    "mountaincar": 100_000,
    "highway": 500_000,
    "highway-fast": 500_000,
    "parking": 800_000,
    "hopper": 1_000_000,
    "ant": 1_000_000,
    "humanoid": 2_000_000,
}
PAPER_DEMOS = {
    "cartpole": 1000,
    "mountaincar": 10000,
    "highway": 1000,
    "highway-fast": 1000,
    "parking": 10000,
    "hopper": 1000,
    "ant": 1000,
    "humanoid": 1000,
}
# appendix Table 6 (Mountain Car, Parking) and Table 7 (MuJoCo): method -> {column: "mean ± std"}
PAPER = {
    "mountaincar": {
        "RL greedy": {
            "success": "100%",
            "basic": "95.59 ± 0.51",
            "metric": "39.47 ± 0.77",
            "addon": "-3.95 ± 0.08",
        },
        "RL residual": {
            "success": "100%",
            "basic": "95.61 ± 0.43",
            "metric": "37.90 ± 0.75",
            "addon": "-3.79 ± 0.07",
        },
        "IL greedy": {
            "success": "100%",
            "basic": "93.96 ± 0.08",
            "metric": "46.10 ± 1.53",
            "addon": "-4.61 ± 0.15",
        },
        "IL residual": {
            "success": "100%",
            "basic": "94.41 ± 0.06",
            "metric": "41.08 ± 1.01",
            "addon": "-4.11 ± 0.10",
        },
    },
    "parking": {
        "RL greedy": {
            "success": "84.07%",
            "basic": "-7.38 ± 2.90",
            "metric": "70.39%",
            "addon": "-0.26 ± 0.64",
        },
        "RL residual": {
            "success": "98.73%",
            "basic": "-7.60 ± 3.07",
            "metric": "96.09%",
            "addon": "-0.03 ± 0.20",
        },
        "IL greedy": {
            "success": "69.06%",
            "basic": "-7.63 ± 4.96",
            "metric": "48.79%",
            "addon": "-0.49 ± 0.87",
        },
        "IL residual": {
            "success": "83.59%",
            "basic": "-7.93 ± 4.84",
            "metric": "66.07%",
            "addon": "-0.32 ± 0.73",
        },
    },
    "hopper": {
        "RL prior": {
            "total": "4439.13 ± 805.73",
            "basic": "3217.66 ± 568.79",
            "metric": "1.33 ± 0.01",
            "addon": "1221.47 ± 237.53",
        },
        "RL greedy": {
            "total": "4661.77 ± 14.30",
            "basic": "3266.62 ± 14.39",
            "metric": "1.40 ± 0.00",
            "addon": "1395.15 ± 4.35",
        },
        "RL residual": {
            "total": "4798.23 ± 21.92",
            "basic": "3428.70 ± 18.62",
            "metric": "1.37 ± 0.00",
            "addon": "1369.52 ± 4.49",
        },
        "RL full": {
            "total": "4698.78 ± 7.23",
            "basic": "3242.15 ± 5.71",
            "metric": "1.46 ± 0.00",
            "addon": "1456.63 ± 4.83",
        },
    },
    "ant": {
        "RL prior": {
            "total": "5586.71 ± 1098.17",
            "basic": "5527.94 ± 1075.61",
            "metric": "0.06 ± 0.14",
            "addon": "58.77 ± 135.27",
        },
        "RL greedy": {
            "total": "6373.46 ± 689.80",
            "basic": "2528.59 ± 350.13",
            "metric": "3.86 ± 0.32",
            "addon": "3844.87 ± 355.00",
        },
        "RL residual": {
            "total": "6913.15 ± 587.86",
            "basic": "3080.87 ± 284.93",
            "metric": "3.86 ± 0.11",
            "addon": "3832.28 ± 324.68",
        },
        "RL full": {
            "total": "6642.35 ± 1607.73",
            "basic": "3546.07 ± 858.64",
            "metric": "3.27 ± 0.49",
            "addon": "3096.29 ± 761.58",
        },
    },
    "humanoid": {
        "RL prior": {
            "total": "5514.65 ± 59.25",
            "basic": "5472.68 ± 32.19",
            "metric": "0.04 ± 0.08",
            "addon": "41.97 ± 79.92",
        },
        "RL greedy": {
            "total": "6209.65 ± 1660.55",
            "basic": "4513.35 ± 1186.40",
            "metric": "1.74 ± 0.33",
            "addon": "1696.30 ± 474.79",
        },
        "RL residual": {
            "total": "6126.81 ± 18.73",
            "basic": "5363.79 ± 17.21",
            "metric": "0.76 ± 0.01",
            "addon": "763.02 ± 9.79",
        },
        "RL full": {
            "total": "5771.79 ± 273.83",
            "basic": "5403.25 ± 257.07",
            "metric": "0.37 ± 0.01",
            "addon": "368.55 ± 19.85",
        },
    },
}
METRIC = {
    "cartpole": "abs_x",
    "mountaincar": "n_neg",
    "highway": "lane",
    "highway-fast": "lane",
    "parking": "no_violation",
    "hopper": "z",
    "ant": "v_y",
    "humanoid": "v_y",
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", required=True, choices=sorted(PRIOR_ALGO))
    ap.add_argument("--budget", choices=("paper", "short"), default="paper")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--no-gail", action="store_true", help="only the RL prior")
    ap.add_argument("--prior-rl", default=None, help="reuse this RL prior zip")
    ap.add_argument("--prior-il", default=None, help="reuse this GAIL prior zip")
    ap.add_argument("--no-reuse", action="store_true", help="train the priors here")
    ap.add_argument(
        "--methods",
        default=None,
        help="comma-separated subset of prior,residual,greedy,full (default: all of the protocol)",
    )
    ap.add_argument(
        "--hp", action="append", default=[], help="key=value for every trained method (repeat)"
    )
    ap.add_argument(
        "--tag",
        default="",
        help="name a variant (e.g. other --hp): its own run root and reproduce-<task>-<tag>.md",
    )
    args = ap.parse_args()
    task = get_task(args.task)
    suffix = f"-{args.tag}" if args.tag else ""
    div = 1 if args.budget == "paper" else 10
    steps = PAPER_STEPS[task.name] // div
    seeds = [int(s) for s in args.seeds.split(",")]
    root = RUNS / "reproduce" / f"{task.name}-{args.budget}{suffix}"
    times: dict[str, float] = {}
    reused = _reusable_priors(task.name, args)
    own = RUNS / "reproduce" / f"{task.name}-{args.budget}"  # priors are shared by variants
    rl_prior = reused.get("RL") or own / "prior-rl" / "model.zip"
    if not rl_prior.exists():
        t0 = time.time()
        train_prior(
            task,
            PRIOR_ALGO[task.name],
            timesteps=steps,
            seed=0,
            out=rl_prior.parent,
            eval_episodes=0,
        )
        times["RL prior"] = time.time() - t0
    priors = {"RL": rl_prior}
    if not args.no_gail:
        il_prior = reused.get("IL") or own / "prior-gail" / "model.zip"
        if not il_prior.exists():
            t0 = time.time()
            train_gail(
                task,
                expert=rl_prior,
                timesteps=steps,
                seed=0,
                out=il_prior.parent,
                hp={"demo_episodes": max(PAPER_DEMOS[task.name] // div, 10)},
                eval_episodes=0,
            )
            times["GAIL prior"] = time.time() - t0
        priors["IL"] = il_prior
    tables = {}
    for kind, prior in priors.items():
        methods = (
            ("prior", "residual", "greedy", "full")
            if kind == "RL"
            else ("prior", "residual", "greedy")
        )
        if args.methods:
            methods = tuple(m for m in methods if m in args.methods.split(","))
        t0 = time.time()
        compare(
            task,
            prior,
            task.default_addon_path,
            methods=methods,
            timesteps=steps,
            seeds=seeds,
            episodes=args.episodes,
            out=root / f"compare-{kind}",
            hp=args.hp or None,
            progress=True,
            checkpoint_every=10_000,  # a killed run continues from its last checkpoint
        )
        times[f"{kind} compare"] = time.time() - t0
        tables[kind] = (root / f"compare-{kind}" / "results.md").read_text()
    lines = [
        f"# Reproduction: {task.name} ({args.budget} budget{', ' + args.tag if args.tag else ''})",
        "",
        f"Budget used: {steps} env steps for every trained method ("
        f"{'rl_zoo3' if task.family == 'mujoco' else 'paper'}: {PAPER_STEPS[task.name]}), seeds {seeds}, {args.episodes} evaluation episodes, "
        f"methods {args.methods or 'prior, residual, greedy, full (RL prior only)'}. "
        "This 2-core CPU machine.",
        "",
        "Command: `.venv/bin/python benchmarks/reproduce.py " + " ".join(sys.argv[1:]) + "`",
        "",
    ]
    if args.hp:
        lines += [f"Hyperparameter overrides for every trained method: `{' '.join(args.hp)}`.", ""]
    for kind, prior in priors.items():
        origin = "reused" if kind in reused else "trained by this script"
        lines.append(f"- {kind} prior: `{prior}` ({origin})")
    lines.append("")
    for kind, table in tables.items():
        lines += [f"## Ours, {kind} prior", "", table, ""]
    if task.name in PAPER:
        lines += [
            "## The paper's numbers (appendix Table 6/7)",
            "",
            f"metric column: `{METRIC[task.name]}`",
            "",
            "| policy | " + " | ".join(next(iter(PAPER[task.name].values()))) + " |",
            "|---|" + "---|" * len(next(iter(PAPER[task.name].values()))),
        ]
        for name, row in PAPER[task.name].items():
            lines.append(f"| {name} | " + " | ".join(row.values()) + " |")
    lines += ["", "## Wall time (this invocation; stages already done are only re-read)", ""] + [
        f"- {k}: {v:.0f} s" for k, v in times.items()
    ]
    lines += [
        "",
        "Training wall time per run (as recorded when it ran; resumed stages cost ~0 above):",
        "",
    ]
    for kind in priors:
        res = load_json(root / f"compare-{kind}" / "results.json", {})
        for method, entry in res.get("results", {}).items():
            walls = [
                ps["train"]["train_wall_time_s"]
                for ps in entry.get("per_seed", [])
                if ps.get("train") and ps["train"].get("train_wall_time_s") is not None
            ]
            if walls:
                lines.append(
                    f"- {kind} {method}: {', '.join(f'{w:.0f}' for w in walls)} s "
                    f"({len(walls)} run{'s' if len(walls) > 1 else ''})"
                )
    lines.append("")
    out = RESULTS / f"reproduce-{task.name}{suffix}.md"
    text = "\n".join(lines) + "\n"
    atomic_write_text(out, text.replace(str(ROOT.parent.resolve()) + "/", ""))  # repo-relative
    print(out.read_text())


def _reusable_priors(task_name: str, args) -> dict:
    """Priors given on the command line, else the paper-budget ones of benchmarks/priors.py."""
    from pathlib import Path

    found = {}
    for kind, given, stage in (
        ("RL", args.prior_rl, f"{task_name}-{PRIOR_ALGO[task_name]}"),
        ("IL", args.prior_il, f"{task_name}-gail"),
    ):
        if given:
            found[kind] = Path(given)
        elif not args.no_reuse and args.budget == "paper":
            path = RUNS / "priors" / stage / "model.zip"
            if path.exists():
                found[kind] = path
    return found


if __name__ == "__main__":
    main()
