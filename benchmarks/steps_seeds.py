"""Steps to target over several seeds: the curves of ``big_tasks.py`` runs, pooled.

    python benchmarks/steps_seeds.py --task cartpole --tags steps50-seed0,steps50-seed1,steps50-seed2

Each tag names a finished ``big_tasks.py`` invocation (``benchmarks/runs/big-<task>-<tag>``, the
same methods, budget and evaluation schedule, one seed each). One seed's "first reached" can be
a single lucky evaluation; here the curves are averaged over the seeds (row i of every seed's
curve: the same evaluation step), and the target is set once, from the mean curves: 90 % of the
best improvement over the prior that any method's mean curve reached with the mean success
within 2 points of the prior's. Reported for that one target: the steps at which each method's
mean curve first reaches it (and from which it holds), and each seed's own steps (first
reached, held). Writes ``benchmarks/results/big-<task>-<name>.md`` and ``.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics

from big_tasks import METRIC, RUNS, _curve, best_kept_improvement, finish_axis, kept_task
from common import RESULTS

from rqcli.eval_curve import steps_to_target
from rqcli.io_utils import atomic_write_text


def mean_curve(curves: list[list[dict]], keys: tuple[str, ...]) -> list[dict]:
    """Row i = the mean over seeds of row i (timesteps: seed 0's); as long as the shortest.
    Every row but the last (the end-of-training evaluation, which can overshoot the budget by
    a few vec-env steps) must be at the same step in every seed: one schedule."""
    n = min(len(c) for c in curves)
    for i in range(n - 1):
        steps = {c[i]["timesteps"] for c in curves}
        if len(steps) > 1:
            raise ValueError(f"the curves' evaluation {i} is at different steps {sorted(steps)}")
    rows = []
    for i in range(n):
        row = {"timesteps": curves[0][i]["timesteps"], "wall_time_s": None}
        for k in keys:
            vals = [c[i].get(k) for c in curves]
            row[k] = None if any(v is None for v in vals) else statistics.fmean(vals)
        walls = [c[i].get("wall_time_s") for c in curves]
        if all(w is not None for w in walls):
            row["wall_time_s"] = statistics.fmean(walls)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", required=True)
    ap.add_argument("--tags", required=True, help="comma-separated big_tasks.py tags, one per seed")
    ap.add_argument("--methods", default="residual,greedy,full")
    ap.add_argument("--name", default="steps-seeds")
    ap.add_argument(
        "--target",
        type=float,
        default=None,
        help="a fixed target value of the metric (e.g. another invocation's) instead of 90 %% "
        "of the best mean-curve improvement here",
    )
    args = ap.parse_args()
    tags = [t for t in args.tags.split(",") if t]
    methods = [m for m in args.methods.split(",") if m]
    metric, higher = METRIC.get(args.task, ("addon_return", True))
    sign = 1.0 if higher else -1.0
    roots = [RUNS / f"big-{args.task}-{t}" for t in tags]
    absent = [str(r) for r in roots if not (r / "prior_eval.json").exists()]
    if absent:
        ap.error(f"no finished big_tasks.py run at {', '.join(absent)} (check --task and --tags)")
    prior = json.loads((roots[0] / "prior_eval.json").read_text())
    p_metric, p_success = prior[metric]["mean"], prior.get("success_rate")
    floor = None if p_success is None else p_success - 0.02
    per_seed = {m: [_curve(r / m / "eval_curve.csv") for r in roots] for m in methods}
    for m, cs in per_seed.items():
        missing = [str(r) for r, c in zip(roots, cs, strict=True) if not c]
        if missing:
            ap.error(f"no eval curve for {m} in {', '.join(missing)} (check --methods)")
    try:
        means = {
            m: mean_curve(cs, (metric, "success", "basic_return")) for m, cs in per_seed.items()
        }
    except ValueError as e:
        ap.error(f"{e}: the tags must share one --eval-every schedule")

    def kept(r) -> bool:
        return kept_task(r, floor)

    best = best_kept_improvement(means.values(), metric, p_metric, sign, floor)
    if args.target is not None:
        if not math.isfinite(args.target):
            ap.error(f"--target must be a finite number, got {args.target}")
        target = args.target
    elif best <= 0:
        ap.error("no mean curve beats the prior with the task kept: give --target")
    else:
        target = p_metric + sign * 0.9 * best

    def steps(rows, hold):
        hit = steps_to_target(rows, metric, target, higher, floor, hold=hold)
        return None if hit is None else int(hit["timesteps"])

    def show(x):
        return "never" if x is None else f"{x:,}".replace(",", " ")

    cmd = f"python benchmarks/steps_seeds.py --task {args.task} --tags {args.tags}"
    if args.methods != "residual,greedy,full":
        cmd += f" --methods {args.methods}"
    if args.name != "steps-seeds":
        cmd += f" --name {args.name}"
    if args.target is not None:
        cmd += f" --target {args.target}"
    lines = [
        f"# Steps to target over {len(tags)} seeds: {args.task}",
        "",
        f"Command: `{cmd}` (runs: " + ", ".join(f"`big-{args.task}-{t}`" for t in tags) + ").",
        "",
        (
            f"Target: {metric} **{target:.4g}**, given (`--target`; the prior's {p_metric:.4g}), "
            f"with mean success >= the prior's - 2 points."
            if args.target is not None
            else f"Target, from the curves averaged over the seeds: 90 % of the best {metric} "
            f"improvement any method's mean curve reached with mean success >= the prior's - 2 "
            f"points: {p_metric:.4g} {'+' if higher else '-'} {0.9 * best:.4g} = **{target:.4g}**."
        )
        + " Every row below uses this one target.",
        "",
        "| method | mean curve: first reached | mean curve: held | per seed: first reached | "
        "median | per seed: held | median (never = budget+) | best mean-curve value |",
        "|---|---|---|---|---|---|---|---|",
    ]
    budget = max(r["timesteps"] for c in means.values() for r in c)

    def med(xs):  # the median over seeds, a seed that never reached it counting as budget + 1
        v = statistics.median([budget + 1 if x is None else x for x in xs])
        return "never" if v > budget else show(int(v))

    first_mean = {}
    for m in methods:
        first_mean[m] = steps(means[m], False)
        seeds_first = [steps(c, False) for c in per_seed[m]]
        seeds_held = [steps(c, True) for c in per_seed[m]]
        vals = [r[metric] for r in means[m] if kept(r) and r.get(metric) is not None]
        bestv = (max(vals) if higher else min(vals)) if vals else None
        lines.append(
            f"| {m} | {show(first_mean[m])} | {show(steps(means[m], True))} | "
            + " / ".join(show(x) for x in seeds_first)
            + f" | {med(seeds_first)} | "
            + " / ".join(show(x) for x in seeds_held)
            + f" | {med(seeds_held)} | {'-' if bestv is None else f'{bestv:.4g}'} |"
        )
    if first_mean.get("residual") and first_mean.get("full"):
        ratio = first_mean["residual"] / first_mean["full"]
        lines += [
            "",
            f"Residual / RL full, mean curves, first reached: {ratio:.2f}x (goal: <= 1/3).",
        ]
    lines += ["", f"![curves](big-{args.task}-{args.name}.png)", ""]
    _plot(per_seed, means, metric, prior, args, tags, kept)
    atomic_write_text(RESULTS / f"big-{args.task}-{args.name}.md", "\n".join(lines))
    print("\n".join(lines))


def _plot(per_seed, means, metric, prior, args, tags, kept) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), dpi=110)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, key, label in zip(
        axes,
        (metric, "basic_return", "success"),
        (metric, "basic return", "success rate"),
        strict=True,
    ):
        for j, m in enumerate(means):
            for c in per_seed[m]:
                xs = [r["timesteps"] for r in c if r.get(key) is not None]
                ax.plot(
                    xs,
                    [r[key] for r in c if r.get(key) is not None],
                    color=colors[j],
                    alpha=0.25,
                    lw=1,
                )
            xs = [r["timesteps"] for r in means[m] if r.get(key) is not None]
            ys = [r[key] for r in means[m] if r.get(key) is not None]
            ax.plot(xs, ys, color=colors[j], marker="o", ms=3, lw=2, label=f"{m} (mean)")
        finish_axis(ax, key, label, prior, "prior")
    # the metric's panel spans the evaluations that kept the task (a failed Mountain Car episode
    # counts n_neg 999, which would flatten the region the target lies in)
    kept_vals = [
        r[metric] for c in means.values() for r in c if kept(r) and r.get(metric) is not None
    ]
    kept_vals.append(prior[metric]["mean"])
    lo, hi = min(kept_vals), max(kept_vals)
    if axes[0].get_ylim()[1] - axes[0].get_ylim()[0] > 5 * max(hi - lo, 1e-9):
        pad = 0.25 * (hi - lo) + 1e-9
        axes[0].set_ylim(lo - pad, hi + pad)
        axes[0].set_ylabel(f"{metric} (axis: evaluations that kept the task)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{args.task}: deterministic evaluations on fixed episodes, {len(tags)} seeds "
        "(thin: each seed; thick: their mean)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(RESULTS / f"big-{args.task}-{args.name}.png")
    plt.close(fig)


if __name__ == "__main__":
    main()
