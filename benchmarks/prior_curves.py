"""Training curves of priors: the periodic evaluations a ``rq train-prior`` run records.

    .venv/bin/python benchmarks/prior_curves.py SOURCE [SOURCE ...] --name NAME

SOURCE is a run directory (its ``eval/evaluations.npz``: SB3's EvalCallback file, read with
``allow_pickle=False``, one row per evaluation: mean, std and how many episodes reached the time
limit) or a shipped card ``priors/<task>/<algo>.json`` (its ``periodic_evaluations``: means only).
Writes ``results/prior-curves-NAME.png`` (one panel per source) and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from common import RESULTS

from rqcli.tasks import get_task


def read_curve(source: Path) -> dict:
    """``{"label", "steps", "mean", "std", "survived"}`` of one run directory or card; std and
    survived are None for a card (it records means only)."""
    if source.is_dir():
        import yaml

        config = yaml.safe_load((source / "config.yaml").read_text())
        horizon = get_task(config["task"]).max_episode_steps
        with np.load(source / "eval" / "evaluations.npz", allow_pickle=False) as d:
            steps, results, lengths = d["timesteps"], d["results"], d["ep_lengths"]
        return {
            "label": f"{config['task']} {config['algo']} ({source.name})",
            "steps": [int(s) for s in steps],
            "mean": [float(r.mean()) for r in results],
            "std": [float(r.std()) for r in results],
            # the fraction of the evaluation's episodes that ran to the time limit
            "survived": [float((np.asarray(n) >= horizon).mean()) for n in lengths],
        }
    card = json.loads(source.read_text())
    evals = sorted((int(k), float(v)) for k, v in card["periodic_evaluations"].items())
    return {
        "label": f"{card['task']} {card['algo']} ({source})",
        "steps": [s for s, _ in evals],
        "mean": [v for _, v in evals],
        "std": None,
        "survived": None,
    }


def markdown(curve: dict) -> list[str]:
    lines = [
        f"{curve['label']}:",
        "",
        "| env steps | mean return | std | survived |",
        "|---|---|---|---|",
    ]
    for i, step in enumerate(curve["steps"]):
        std = f"{curve['std'][i]:.1f}" if curve["std"] else "-"
        surv = f"{curve['survived'][i]:.0%}" if curve["survived"] else "-"
        lines.append(f"| {step} | {curve['mean'][i]:.1f} | {std} | {surv} |")
    return lines


def plot(curves: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(
        1, len(curves), figsize=(5.2 * len(curves), 3.8), dpi=110, squeeze=False
    )
    for ax, c in zip(axes[0], curves, strict=True):
        x, y = np.asarray(c["steps"]), np.asarray(c["mean"])
        ax.plot(x, y, marker="o", ms=3, label="mean return")
        if c["std"]:
            s = np.asarray(c["std"])
            ax.fill_between(x, y - s, y + s, alpha=0.2, label="± std over the episodes")
        ax.set_title(c["label"], fontsize=9)
        ax.xaxis.set_major_locator(MaxNLocator(5))  # long step counts: few ticks, no overlap
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return (basic reward)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle("prior training: deterministic periodic evaluations", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sources", type=Path, nargs="+")
    ap.add_argument("--name", required=True)
    args = ap.parse_args()
    for s in args.sources:
        if not (s.is_dir() and (s / "eval" / "evaluations.npz").exists()) and s.suffix != ".json":
            ap.error(f"{s}: give a run directory with eval/evaluations.npz or a card .json")
        if not s.exists():
            ap.error(f"{s} does not exist")
    curves = [read_curve(s) for s in args.sources]
    out = RESULTS / f"prior-curves-{args.name}.png"
    plot(curves, out)
    for c in curves:
        print("\n".join(markdown(c)) + "\n")
    print(f"![prior curves]({out.name})")


if __name__ == "__main__":
    main()
