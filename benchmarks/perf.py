"""All performance comparisons of the issues in one run, modest sizes (issue 7).

    .venv/bin/python benchmarks/perf.py [--only residual,eval,plan] [--dqn-steps 3000]
        [--sac-steps 1500] [--repeats 2] [--eval-episodes 100] [--plan-iterations 50,150]
        [--plan-decisions 2,1]

1. residual vs vanilla step time (issue 4): the makers and timers of
   ``benchmarks/perf_residual.py`` (residual soft DQN / SB3 DQN on CartPole, residual SAC /
   SB3 SAC on MountainCar; same hyperparameters and seeds, interleaved repeats, medians);
2. ``rq eval`` vs SB3 ``evaluate_policy`` (``benchmarks/eval_speed.py``'s PPO CartPole policy
   and its SB3 runner): ``evaluate`` with 16 in-process envs vs ``evaluate_policy`` on one env;
3. snapshot planner vs naive planner on highway-fast (``benchmarks/plan_speed.py``, CPU-time
   ratios, the same tree checked).

Each part writes only into benchmarks/runs/perf/ and this script's
``benchmarks/results/perf.md`` (the dedicated scripts' own result files are left alone). With the
defaults it takes ~5-6 min of CPU (more wall time on a loaded machine); every number in
perf.md comes from the one run that wrote it.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import torch
from common import RESULTS, ROOT, RUNS

from rqcli.io_utils import atomic_write_json, atomic_write_text

PARTS = ("residual", "eval", "plan")
REWARDS = ROOT.parent / "rewards"


def residual_part(dqn_steps: int, sac_steps: int, repeats: int) -> dict:
    import perf_residual as pr
    from stable_baselines3 import DQN, SAC

    from rqcli.addons import load_addon
    from rqcli.algos.residual_dqn import ResidualSoftDQN
    from rqcli.algos.residual_sac import ResidualSAC
    from rqcli.algos.soft_dqn import SoftDQN
    from rqcli.channels import make_vec_env
    from rqcli.config import algo_kwargs, resolve_hyperparams
    from rqcli.tasks import get_task

    # the same setup as perf_residual.main(), without writing its result file
    cp = get_task("cartpole")
    cp_addon = load_addon(str(REWARDS / "cartpole_center.yaml"), cp)
    hp = resolve_hyperparams("soft-dqn", "cartpole")
    kw = {k: v for k, v in algo_kwargs(hp).items() if k != "alpha"}
    kw["learning_starts"] = 1000
    prior = pr._prior(cp, SoftDQN, hp, RUNS / "perf" / "cartpole_prior.zip")

    def sb3_dqn():
        return DQN(
            "MlpPolicy",
            make_vec_env(cp, cp_addon, channel="addon", seed=0),
            seed=0,
            device="cpu",
            **kw,
        )

    def residual_dqn():
        return ResidualSoftDQN(
            "MlpPolicy",
            make_vec_env(cp, cp_addon, channel="addon", seed=0),
            prior=prior,
            omega_prime=1.0,
            alpha_hat=1.0,
            seed=0,
            device="cpu",
            **kw,
        )

    mc = get_task("mountaincar")
    mc_addon = load_addon(str(REWARDS / "mountaincar_no_negative.py"), mc)
    hp = resolve_hyperparams("sac", "mountaincar")
    skw = algo_kwargs(hp, 1)
    sprior = pr._prior(mc, SAC, hp, RUNS / "perf" / "mountaincar_prior.zip", 1)
    skw_res = {k: v for k, v in skw.items() if k != "ent_coef"}

    def sb3_sac():
        return SAC(
            "MlpPolicy",
            make_vec_env(mc, mc_addon, channel="addon", seed=0),
            seed=0,
            device="cpu",
            **skw,
        )

    def residual_sac():
        return ResidualSAC(
            "MlpPolicy",
            make_vec_env(mc, mc_addon, channel="addon", seed=0),
            prior=sprior,
            omega_prime=0.1,
            alpha_hat=0.1,
            seed=0,
            device="cpu",
            **skw_res,
        )

    return {
        "rows": [
            pr._compare(
                "CartPole: residual soft DQN / SB3 DQN", sb3_dqn, residual_dqn, dqn_steps, repeats
            ),
            pr._compare(
                "MountainCar: residual SAC / SB3 SAC", sb3_sac, residual_sac, sac_steps, repeats
            ),
        ],
        "repeats": repeats,
    }


def eval_part(episodes: int) -> dict:
    import eval_speed as es

    from rqcli.addons import load_addon
    from rqcli.evaluation import evaluate
    from rqcli.tasks import get_task

    task = get_task("cartpole")
    addon = load_addon(str(REWARDS / "cartpole_center.yaml"), task)
    model, how = es.get_model(task, 20_000)
    r = evaluate(model, task, addon, episodes=episodes, seed=0, n_envs=16)
    ours_steps = int(sum(e["length"] for e in r["episodes"]))
    ours_total = np.array([e["total_return"] for e in r["episodes"]])
    wall, rewards, lengths = es.sb3_eval(model, task, addon, episodes, 1)
    return {
        "episodes": episodes,
        "model": how,
        "evaluate_wall_s": r["wall_time_s"],
        "evaluate_steps": ours_steps,
        "evaluate_mean": float(ours_total.mean()),
        "sb3_wall_s": wall,
        "sb3_steps": int(lengths.sum()),
        "sb3_mean": float(rewards.mean()),
        "speedup": wall / r["wall_time_s"],
        "us_per_step": (1e6 * r["wall_time_s"] / ours_steps, 1e6 * wall / lengths.sum()),
    }


def plan_part(iterations, decisions) -> dict:
    import plan_speed

    return plan_speed.run(
        iterations,
        decisions,
        horizon=6,
        seed=0,
        out_md=None,
        out_json=RUNS / "perf" / "plan_speed_perf.json",
    )


def report(res: dict) -> str:
    lines = [
        "# Performance comparisons of the issues, one run (issue 7)",
        "",
        f"Generated by `python benchmarks/perf.py{(' ' + res['argv']) if res['argv'] else ''}` (defaults unless given), finished {res.get('finished', '?')}; "
        f"{platform.machine()}, {len(os.sched_getaffinity(0))} CPU cores (shared with other work), torch "
        f"{torch.__version__}, 1 thread. Total wall time {res['wall_time_s']:.0f} s. Modest sizes: the dedicated "
        "scripts (perf_residual.md, eval_speed.md, plan_speed.md) run larger ones.",
        "",
        "| comparison | size | baseline | ours | ratio | target |",
        "|---|---|---:|---:|---:|---|",
    ]
    if "residual" in res:
        for r in res["residual"]["rows"]:
            lines.append(
                f"| {r['name']} (step time) | {r['steps']} steps x {res['residual']['repeats']} repeats, "
                f"median | {r['base'] * 1e3:.3f} ms | {r['res'] * 1e3:.3f} ms | **{r['ratio']:.3f}** | <= 1.15 |"
            )
    if "eval" in res:
        e = res["eval"]
        lines.append(
            f"| CartPole eval: SB3 evaluate_policy (1 env) / rq evaluate (16 envs), wall time | "
            f"{e['episodes']} episodes | {e['sb3_wall_s']:.2f} s | {e['evaluate_wall_s']:.2f} s | "
            f"**{e['speedup']:.1f}x** faster | >= 4x |"
        )
    if "plan" in res:
        for row in res["plan"]["rows"]:
            sp = row["speedup_same_obs_setting"]
            best = row["snapshot, no rollout obs"]["speedup_vs_naive"]
            lines.append(
                f"| highway-fast planning, {row['iterations']} it, H {row['horizon']}: naive / snapshot, CPU time "
                f"| {row['decisions']} decision(s) | {row['naive']['cpu_seconds']:.1f} s | "
                f"{row['snapshot']['cpu_seconds']:.1f} s | **{sp['with rollout obs']:.2f}x** "
                f"({best:.2f}x without rollout observations) | >= 2x |"
            )
            lines.append(
                f"| highway-fast planning, {row['iterations']} it: share of planning time outside env steps "
                f"| | | {100 * row['snapshot']['outside_env_share']:.1f}% | | <= 20% |"
            )
    lines += [
        "",
        'Planning rows: the same tree is built by both planners (checked); "without rollout '
        'observations" is the snapshot planner with `rollout_observations=False` vs the plain naive '
        "planner. Raw numbers: `benchmarks/runs/perf/perf.json`. Regenerate this page from them: "
        "`python benchmarks/perf.py --report-only`.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(PARTS))
    ap.add_argument("--dqn-steps", type=int, default=3000)
    ap.add_argument("--sac-steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--plan-iterations", default="50,150")
    ap.add_argument("--plan-decisions", default="2,1")
    ap.add_argument(
        "--report-only", action="store_true", help="rewrite perf.md from runs/perf/perf.json"
    )
    args = ap.parse_args()
    if args.report_only:
        from common import load_json

        atomic_write_text(RESULTS / "perf.md", report(load_json(RUNS / "perf" / "perf.json")))
        return
    parts = [p for p in args.only.split(",") if p]
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise SystemExit(f"unknown parts {sorted(unknown)}; choose from {', '.join(PARTS)}")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    res: dict = {"argv": " ".join(sys.argv[1:])}
    if "residual" in parts:
        res["residual"] = residual_part(args.dqn_steps, args.sac_steps, args.repeats)
    if "eval" in parts:
        res["eval"] = eval_part(args.eval_episodes)
    if "plan" in parts:
        its = [int(x) for x in args.plan_iterations.split(",")]
        decs = [int(x) for x in args.plan_decisions.split(",")]
        res["plan"] = plan_part(its, decs * len(its) if len(decs) == 1 else decs)
    res["wall_time_s"] = time.perf_counter() - t0
    res["finished"] = time.strftime("%Y-%m-%d %H:%M")
    res["load_average"] = os.getloadavg()
    atomic_write_json(RUNS / "perf" / "perf.json", res)
    text = report(res)
    atomic_write_text(RESULTS / "perf.md", text)
    print(text)


if __name__ == "__main__":
    main()
