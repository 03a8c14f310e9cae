"""Customizing a strong prior on a big task: residual vs greedy vs RL full, with learning curves.

    .venv/bin/python benchmarks/big_tasks.py --task hopper --prior priors/hopper/sac.zip \
        --timesteps 100000 --eval-every 5000 --curve-episodes 10 [--methods residual,greedy,full]
        [--parallel 2] [--episodes 200] [--tag NAME] [--hp key=value] [--hp METHOD:key=value]

Every method trains with ``rq customize`` (the same hyperparameters and budget; omega' and
alpha_hat from ``residual.yml``), records ``eval_curve.csv`` (deterministic evaluations on
fixed episodes every ``--eval-every`` steps, ``rqcli.eval_curve``) and is evaluated on 200
episodes at the end, next to the prior on the same episodes. Then: the table beside the
appendix's numbers, and how many env steps each method needed to first reach 90 % of the best
add-on improvement any method reached while keeping the basic task's success within 2 points of
the prior's. Units run ``--parallel`` at a time (one process and one core each); a finished
unit is not redone. Writes ``benchmarks/results/big-<task>[-<tag>].md`` and ``.png``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, ROOT, RUNS, fmt, pct, repo_relative

from rqcli.io_utils import atomic_write_json, atomic_write_text

METRIC = {
    "hopper": ("z", True),
    "ant": ("v_y", True),
    "humanoid": ("v_y", True),
    "parking": ("no_violation", True),
    "highway": ("right_lane_share", True),
    "highway-fast": ("right_lane_share", True),
    "cartpole": ("abs_x", False),
    "mountaincar": ("n_neg", False),
}
PAPER = {  # appendix Table 7 (RL prior rows): total, basic, metric
    "hopper": {
        "prior": (4439.13, 3217.66, 1.33),
        "greedy": (4661.77, 3266.62, 1.40),
        "residual": (4798.23, 3428.70, 1.37),
        "full": (4698.78, 3242.15, 1.46),
    },
    "ant": {  # metric: mean v_y; RL full is listed in the IL block of the table
        "prior": (5586.71, 5527.94, 0.06),
        "greedy": (6373.46, 2528.59, 3.86),
        "residual": (6913.15, 3080.87, 3.86),
        "full": (6642.35, 3546.07, 3.27),
    },
    "humanoid": {
        "prior": (5514.65, 5472.68, 0.04),
        "greedy": (6209.65, 4513.35, 1.74),
        "residual": (6126.81, 5363.79, 0.76),
        "full": (5771.79, 5403.25, 0.37),
    },
}


def _hp_for(hps: list[str], method: str) -> list[str]:
    """The --hp entries that apply to ``method``: plain ``key=value`` ones and ``method:key=value``."""
    out = []
    for h in hps:
        key = h.split("=", 1)[0]
        if ":" in key:
            only, h = h.split(":", 1)
            if only != method:
                continue
        out.append(h)
    return out


def unit(args) -> None:
    """One method: customize with an eval curve, then the 200-episode evaluation."""
    from rqcli.customization import customize
    from rqcli.evaluation import evaluate

    run = Path(args.out)
    if not (run / "model.zip").exists():
        t0 = time.time()
        customize(
            args.prior,
            args.addon,
            task=args.task,
            method=args.method,
            timesteps=args.timesteps,
            seed=args.seed,
            out=run,
            eval_episodes=0,
            progress=False,
            eval_every=args.eval_every,
            eval_curve_episodes=args.curve_episodes,
            hp=_hp_for(args.hp, args.method) or None,
        )
        atomic_write_json(run / "bench_train.json", {"wall_s": time.time() - t0})
    result = evaluate(run / "model.zip", args.task, addon=args.addon, episodes=args.episodes)
    atomic_write_json(run / "bench_eval.json", result["summary"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", required=True)
    ap.add_argument("--prior", required=True)
    ap.add_argument("--addon", default=None)
    ap.add_argument("--methods", default="residual,greedy,full")
    ap.add_argument("--timesteps", type=int, default=100_000)
    ap.add_argument("--eval-every", type=int, default=5000)
    ap.add_argument("--curve-episodes", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--tag", default="")
    ap.add_argument(
        "--hp",
        action="append",
        default=[],
        help="key=value for customize (repeatable); METHOD:key=value for one method only",
    )
    ap.add_argument("--unit", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--method", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    from rqcli.tasks import get_task

    args.addon = args.addon or str(get_task(args.task).default_addon_path)
    if args.unit:
        return unit(args)
    name = f"big-{args.task}" + (f"-{args.tag}" if args.tag else "")
    root = RUNS / name
    root.mkdir(parents=True, exist_ok=True)
    methods = [m for m in args.methods.split(",") if m]
    t0 = time.time()
    # the prior on the same episodes
    prior_path = root / "prior_eval.json"
    if not prior_path.exists():
        from rqcli.evaluation import evaluate

        atomic_write_json(
            prior_path,
            evaluate(args.prior, args.task, addon=args.addon, episodes=args.episodes)["summary"],
        )
    pending = [m for m in methods if not (root / m / "bench_eval.json").exists()]
    procs: list[tuple[str, subprocess.Popen]] = []
    while pending or procs:
        while pending and len(procs) < args.parallel:
            m = pending.pop(0)
            cmd = [
                sys.executable,
                __file__,
                "--unit",
                "--task",
                args.task,
                "--prior",
                args.prior,
                "--addon",
                args.addon,
                "--method",
                m,
                "--out",
                str(root / m),
                "--timesteps",
                str(args.timesteps),
                "--eval-every",
                str(args.eval_every),
                "--curve-episodes",
                str(args.curve_episodes),
                "--episodes",
                str(args.episodes),
                "--seed",
                str(args.seed),
                *[f"--hp={h}" for h in args.hp],
            ]
            log = open(root / f"{m}.log", "w")  # noqa: SIM115 - closed with the process
            procs.append((m, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)))
            print(f"[run ] {m}")
        time.sleep(5)
        for m, p in list(procs):
            if p.poll() is not None:
                procs.remove((m, p))
                print(f"[{'done' if p.returncode == 0 else 'FAIL'}] {m} (rc {p.returncode})")
                if p.returncode != 0:
                    raise SystemExit(f"{m} failed: see {root / (m + '.log')}")
    text = report(args, root, methods, name, time.time() - t0)
    atomic_write_text(RESULTS / f"{name}.md", text)
    print(text)


def _curve(path: Path) -> list[dict]:
    from rqcli.runs import read_curve

    return read_curve(path) if path.exists() else []


def kept_task(row: dict, floor: float | None) -> bool:
    """Whether an evaluation row kept the basic task: success >= ``floor`` (None: always)."""
    return floor is None or (row.get("success") is not None and row["success"] >= floor - 1e-9)


def best_kept_improvement(curves, metric: str, p_metric: float, sign: float, floor) -> float:
    """The largest ``sign * (metric - prior's)`` over the rows that kept the task; 0 if none."""
    return max(
        (
            sign * (r[metric] - p_metric)
            for c in curves
            for r in c
            if r.get(metric) is not None and kept_task(r, floor)
        ),
        default=0.0,
    )


def report(args, root: Path, methods: list[str], name: str, wall: float) -> str:
    from rqcli.eval_curve import steps_to_target

    metric, higher = METRIC.get(args.task, ("addon_return", True))
    prior = json.loads((root / "prior_eval.json").read_text())
    evals = {m: json.loads((root / m / "bench_eval.json").read_text()) for m in methods}
    trains = {
        m: json.loads((root / m / "bench_train.json").read_text())
        for m in methods
        if (root / m / "bench_train.json").exists()
    }
    curves = {m: _curve(root / m / "eval_curve.csv") for m in methods}
    p_metric = prior[metric]["mean"]
    sign = 1.0 if higher else -1.0
    p_success = prior.get("success_rate")
    floor = None if p_success is None else p_success - 0.02
    # the best improvement among evaluations that kept the task (a policy that has not learnt
    # to reach the goal yet scores n_neg = 0: no improvement)
    best = best_kept_improvement(curves.values(), metric, p_metric, sign, floor)
    target = p_metric + sign * 0.9 * best
    lines = [
        f"# Customizing a strong prior: {args.task}",
        "",
        f"Command: `.venv/bin/python benchmarks/big_tasks.py --task {args.task} --prior "
        f"{args.prior} --timesteps {args.timesteps} --eval-every {args.eval_every} "
        f"--curve-episodes {args.curve_episodes} --methods {','.join(methods)}"
        + "".join(f" --hp {h}" for h in args.hp)
        + (f" --tag {args.tag}" if args.tag else "")
        + "`",
        "",
        f"Prior `{args.prior}`; add-on `{repo_relative(args.addon)}`; every method {args.timesteps} env "
        f"steps, seed {args.seed}; {args.episodes} deterministic evaluation episodes (seeded "
        "1000000 + i, the prior's the same). This 2-core CPU machine, "
        f"{args.parallel} unit(s) at a time, one core each.",
        "",
        f"| policy | success | basic return | {metric} | add-on return | total return | train wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, s in [("prior", prior), *evals.items()]:
        wall_s = trains.get(label, {}).get("wall_s")
        lines.append(
            f"| {label} | {pct(s.get('success_rate'))} | {fmt(s['basic_return'], 1)} | "
            f"{fmt(s[metric], 3)} | {fmt(s['addon_return'], 1)} | {fmt(s['total_return'], 1)} | "
            f"{'-' if wall_s is None else f'{wall_s:.0f} s'} |"
        )
    if args.task in PAPER:
        lines += [
            "",
            "Appendix Table 7 (RL prior rows, 200 episodes): total / basic / metric",
            "",
            "| policy | total | basic | metric |",
            "|---|---|---|---|",
        ]
        for k, (t, b, z) in PAPER[args.task].items():
            lines.append(f"| {k} | {t} | {b} | {z} |")
    lines += [
        "",
        "## Steps to target",
        "",
        f"Target: 90 % of the best {metric} improvement over the prior any method reached, "
        "with the task kept, in "
        + (
            f"its curve ({'+' if higher else '-'}{0.9 * best:.4g} -> {metric} {target:.4g}), with "
            if best > 0
            else f"its curve; none beat the prior's {metric} ({p_metric:.4g}) anywhere: no target; "
        )
        + f"success >= the prior's - 2 points ({pct(p_success)}). Curves: {args.curve_episodes} "
        f"deterministic episodes every {args.eval_every} steps.",
        "",
        "| method | env steps to target (first reached) | wall time | env steps to target, "
        "held at every later evaluation | best curve value (task kept) |",
        "|---|---|---|---|---|",
    ]
    min_success = None if p_success is None else p_success - 0.02
    hits, held = {}, {}
    for m in methods:
        hit = steps_to_target(curves[m], metric, target, higher, min_success) if best > 0 else None
        hits[m] = hit
        kept = (
            steps_to_target(curves[m], metric, target, higher, min_success, hold=True)
            if best > 0
            else None
        )
        held[m] = kept
        vals = [
            r[metric]
            for r in curves[m]
            if r.get(metric) is not None
            and (min_success is None or (r.get("success") or 0.0) >= min_success)
        ]
        bestv = (max(vals) if higher else min(vals)) if vals else None
        steps = (
            ("not reached" if best > 0 else "no target")
            if hit is None
            else str(int(hit["timesteps"]))
        )
        wall_s = "-" if hit is None else "{:.0f} s".format(hit["wall_time_s"])
        best_s = "-" if bestv is None else f"{bestv:.4g}"
        held_s = "not held" if kept is None else str(int(kept["timesteps"]))
        lines.append(f"| {m} | {steps} | {wall_s} | {held_s} | {best_s} |")
    for label, table in (("first reached", hits), ("held", held)):
        if table.get("residual") and table.get("full"):
            ratio = table["residual"]["timesteps"] / max(table["full"]["timesteps"], 1)
            lines += [
                "",
                f"Residual / RL full env steps to the target ({label}): {ratio:.2f}x "
                "(goal: <= 1/3).",
            ]
    _plot(curves, metric, prior, root, name, args)
    lines += [
        "",
        f"![curves]({name}.png)",
        "",
        f"Wall time of this invocation: {wall:.0f} s (finished units are reused).",
    ]
    return "\n".join(lines) + "\n"


def finish_axis(ax, key: str, label: str, prior: dict, prior_label: str) -> None:
    """One curve panel's prior line (dashed), limits, labels and grid."""
    base = prior.get("success_rate") if key == "success" else prior[key]["mean"]
    if base is not None:
        ax.axhline(base, color="black", ls="--", lw=1, label=prior_label)
    if key == "success":
        ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("env steps")
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def _plot(curves, metric, prior, root, name, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
    for ax, key, label in zip(
        axes,
        (metric, "basic_return", "success"),
        (metric, "basic return", "success rate"),
        strict=True,
    ):
        for m, rows in curves.items():
            xs = [r["timesteps"] for r in rows if r.get(key) is not None]
            ys = [r[key] for r in rows if r.get(key) is not None]
            ax.plot(xs, ys, marker="o", ms=3, label=m)
        finish_axis(ax, key, label, prior, f"prior, {args.episodes} episodes")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{args.task}: deterministic evaluations on {args.curve_episodes} fixed episodes (step 0: "
        f"each method's starting policy); dashed: the prior on the {args.episodes} evaluation episodes",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png")
    plt.close(fig)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
