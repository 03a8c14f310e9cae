"""Plot the ``rq train-prior --init-from`` A/B on Ant (training return and periodic evaluations
of each run, read from its TensorBoard events) into ``results/init-from-ant.png``.

    .venv/bin/python benchmarks/init_from_curves.py RUN_DIR:LABEL:HOLD_STEPS ... [--prior-mean X]
"""

from __future__ import annotations

import argparse
import glob
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from common import RESULTS  # noqa: E402
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

COLORS = ["tab:red", "tab:blue", "tab:orange", "tab:green", "tab:purple"]


def scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    files = sorted(glob.glob(str(run / "tb" / "**" / "events*"), recursive=True))
    if not files:
        raise SystemExit(f"{run}: no TensorBoard events")
    ea = EventAccumulator(files[-1])
    ea.Reload()
    tags = ea.Tags()["scalars"]
    return {
        t: [(e.step, e.value) for e in ea.Scalars(t)]
        for t in ("rollout/ep_rew_mean", "eval/mean_reward")
        if t in tags
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", help="RUN_DIR:LABEL:STEP_THE_ACTOR_STARTS_LEARNING")
    ap.add_argument("--prior-mean", type=float, default=None)
    ap.add_argument("--title", default="Ant SAC continued from priors/ant/sac.zip")
    ap.add_argument("--name", default="init-from-ant")
    args = ap.parse_args()
    fig, (left, right) = plt.subplots(1, 2, figsize=(13, 4.6))
    for color, spec in zip(COLORS, args.runs, strict=False):
        path, label, hold = spec.split(":")
        data = scalars(Path(path))
        train = data.get("rollout/ep_rew_mean", [])
        left.plot([s / 1e3 for s, _ in train], [v for _, v in train], color=color, label=label)
        left.axvline(int(hold) / 1e3, color=color, ls=":", lw=1)
        ev = data.get("eval/mean_reward", [])
        right.plot([s / 1e3 for s, _ in ev], [v for _, v in ev], "o-", color=color, label=label)
        for s, v in ev:
            print(f"{label}\t{s}\t{v:.1f}")
    for ax in (left, right):
        if args.prior_mean is not None:
            ax.axhline(args.prior_mean, color="k", ls="--", lw=1, label="source, 200 episodes")
        ax.set_xlabel("env steps of the --init-from run (k)")
        ax.grid(alpha=0.3)
    left.set_xlabel("env steps of the --init-from run (k); dotted: the actor starts learning")
    left.set_ylabel("training return (stochastic, mean of the last 100 episodes)")
    right.set_ylabel("deterministic evaluation (mean)")
    left.set_title(f"{args.title}: training return")
    right.set_title("periodic evaluations (5 episodes each unless the label says)")
    right.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    out = RESULTS / f"{args.name}.png"
    fig.savefig(out, dpi=110)
    print(out)


if __name__ == "__main__":
    main()
