"""``rq compare`` at a benchmark budget: writes benchmarks/results/compare-<task>.md and its plots.

    .venv/bin/python benchmarks/compare.py --task cartpole [--timesteps 100000] [--seeds 0,1,2]

Uses the benchmark prior of benchmarks/priors.py. Resumable (compare keeps finished runs).
"""

from __future__ import annotations

import argparse
import shutil

from common import RESULTS, ROOT, RUNS, repo_relative_text

from rqcli.comparison import compare

PRIORS = {"cartpole": "cartpole-soft-dqn", "mountaincar": "mountaincar-sac"}
ADDONS = {"cartpole": "cartpole_center.yaml", "mountaincar": "mountaincar_no_negative.py"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--task", default="cartpole", choices=sorted(PRIORS))
    ap.add_argument("--timesteps", type=int, default=100_000)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--methods", default="prior,residual,greedy,full,likelihood-reward,kl-reward")
    args = ap.parse_args()
    out = RUNS / f"compare-{args.task}-{args.timesteps}"
    res = compare(
        args.task,
        RUNS / "priors" / PRIORS[args.task] / "model.zip",
        ROOT.parent / "rewards" / ADDONS[args.task],
        methods=args.methods.split(","),
        timesteps=args.timesteps,
        seeds=[int(s) for s in args.seeds.split(",")],
        episodes=args.episodes,
        out=out,
        progress=None,
    )
    dest = RESULTS / f"compare-{args.task}"
    dest.mkdir(parents=True, exist_ok=True)
    for key, path in res.get("files", {}).items():
        if str(path).endswith(".png"):
            shutil.copy(path, dest / f"{key}.png")
    md = repo_relative_text((out / "results.md").read_text())
    pics = "\n".join(
        f"![{k}](compare-{args.task}/{k}.png)"
        for k, p in res.get("files", {}).items()
        if str(p).endswith(".png")
    )
    (RESULTS / f"compare-{args.task}.md").write_text(
        md
        + f"\n\nReproduce: `.venv/bin/python benchmarks/compare.py --task {args.task} --timesteps {args.timesteps} "
        f"--seeds {args.seeds}`\n\n{pics}\n"
    )
    print(md)


if __name__ == "__main__":
    main()
