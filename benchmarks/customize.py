"""Quality of customization: residual Q-learning from the benchmark priors.

    .venv/bin/python benchmarks/customize.py --only cartpole [--seeds 0,1,2] [--timesteps N]
    .venv/bin/python benchmarks/customize.py --only mountaincar --timesteps 50000
    .venv/bin/python benchmarks/customize.py --only ppo-sweep

Priors come from benchmarks/priors.py (benchmarks/runs/priors/*). Every finished run and
evaluation is kept (benchmarks/runs/customize/*, benchmarks/results/customize.json), so a rerun
resumes. Evaluation: 200 deterministic episodes, seeds 1000000 + i, the same for every policy.
Writes benchmarks/results/customize.md.
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import RESULTS, ROOT, RUNS, fmt, load_json, pct, repo_relative

from rqcli.customization import customize
from rqcli.evaluation import evaluate
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.tasks import get_task
from rqcli.training import train_prior

EVAL_SEED = 1_000_000
REWARDS = ROOT.parent / "rewards"
SETS = {  # name: (task, prior stage, addon, metric)
    "cartpole": ("cartpole", "cartpole-soft-dqn", str(REWARDS / "cartpole_center.yaml"), "abs_x"),
    "mountaincar": (
        "mountaincar",
        "mountaincar-sac",
        str(REWARDS / "mountaincar_no_negative.py"),
        "n_neg",
    ),
    "cartpole-gail": ("cartpole", "cartpole-gail", str(REWARDS / "cartpole_center.yaml"), "abs_x"),
    "mountaincar-gail": (
        "mountaincar",
        "mountaincar-gail",
        str(REWARDS / "mountaincar_no_negative.py"),
        "n_neg",
    ),
}
PPO_OMEGAS = ["1", "auto", "0.1", "0.01"]


def prior_path(stage: str):
    return RUNS / "priors" / stage / "model.zip"


def evaluated(results: dict, key: str, model, task, addon, episodes: int) -> dict:
    if key in results and results[key]["summary"]["episodes"] == episodes:
        return results[key]
    t0 = time.time()
    res = evaluate(model, get_task(task), addon=addon, episodes=episodes, seed=EVAL_SEED)
    results[key] = {"summary": res["summary"], "eval_wall_time_s": round(time.time() - t0, 1)}
    save(results)
    return results[key]


def save(results: dict) -> None:
    """Merge into the results file (several benchmark processes may write it)."""
    merged = load_json(RESULTS / "customize.json", {})
    merged.update(results)
    results.update(merged)
    atomic_write_json(RESULTS / "customize.json", merged)


def run_set(name: str, seeds, timesteps, episodes, results) -> None:
    task, stage, addon, _ = SETS[name]
    if not prior_path(stage).exists():
        print(f"[skip] {name}: prior {stage} not trained (run benchmarks/priors.py)")
        return
    evaluated(results, f"{name}/prior", prior_path(stage), task, addon, episodes)
    for seed in seeds:
        out = RUNS / "customize" / name / f"residual_{seed}"
        key = f"{name}/residual_{seed}"
        if not (out / "model.zip").exists():
            if out.exists():
                import shutil

                shutil.rmtree(out)
            t0 = time.time()
            r = customize(
                prior_path(stage),
                addon,
                task=task,
                timesteps=timesteps,
                seed=seed,
                out=out,
                eval_episodes=0,
                progress=False,
                command=["benchmarks/customize.py", name],
            )
            results[f"{key}/train"] = {
                "wall_time_s": round(time.time() - t0, 1),
                "timesteps": r.metrics["timesteps"],
                "prior_scale": r.metrics["prior_scale"],
            }
        evaluated(results, key, out / "model.zip", task, addon, episodes)


def run_ppo_sweep(timesteps, episodes, results) -> None:
    """A plain SB3 PPO CartPole prior (rl_zoo3 hyperparameters, no entropy bonus) customized with
    an add-on asking for a visibly different behaviour: drive the cart to the right, x -> +1."""
    addon = str(REWARDS / "cartpole_right.yaml")
    prior_dir = RUNS / "priors" / "cartpole-ppo"
    if not (prior_dir / "model.zip").exists():
        t0 = time.time()
        # trained on CartPole's own reward (+1 per step), i.e. a plain SB3 prior
        train_prior(
            "CartPole-v1",
            "ppo",
            timesteps=100_000,
            seed=0,
            out=prior_dir,
            eval_episodes=0,
            progress=False,
            hp={
                "n_envs": 8,
                "n_steps": 32,
                "batch_size": 256,
                "gae_lambda": 0.8,
                "gamma": 0.98,
                "n_epochs": 20,
                "ent_coef": 0.0,
                "learning_rate": "lin_0.001",
                "clip_range": "lin_0.2",
            },
        )
        results["ppo-sweep/prior/train"] = {"wall_time_s": round(time.time() - t0, 1)}
    evaluated(results, "ppo-sweep/prior", prior_dir / "model.zip", "cartpole", addon, episodes)
    for w in PPO_OMEGAS:
        out = RUNS / "customize" / "ppo-sweep" / f"omega_{w}"
        key = f"ppo-sweep/omega_{w}"
        if not (out / "model.zip").exists():
            t0 = time.time()
            r = customize(
                prior_dir / "model.zip",
                addon,
                task="cartpole",
                omega_prime=w if w == "auto" else float(w),
                timesteps=timesteps,
                seed=0,
                out=out,
                eval_episodes=0,
                progress=False,
            )
            results[f"{key}/train"] = {
                "wall_time_s": round(time.time() - t0, 1),
                "prior_scale": r.metrics["prior_scale"],
            }
        evaluated(results, key, out / "model.zip", "cartpole", addon, episodes)


def write_markdown(results: dict) -> None:
    lines = [
        "# Customization quality",
        "",
        "Residual Q-learning (`rq customize`) from the priors of `benchmarks/priors.py`. 200 deterministic "
        "evaluation episodes (seeds 1000000 + i, identical for every row); mean ± std over episodes for one "
        "seed, and the mean ± std over seeds of the per-seed means in the *seeds* rows. This 2-core CPU "
        "machine; wall times include contention with other jobs.",
        "",
    ]
    for name, (_task, stage, addon, metric) in SETS.items():
        prior = results.get(f"{name}/prior")
        if not prior:
            continue
        lines += [
            f"## {name} (prior: {stage}, add-on: `{repo_relative(addon)}`)",
            "",
            f"| policy | success | basic return | {metric} | add-on return | train steps | train time |",
            "|---|---|---|---|---|---|---|",
        ]
        rows = [("prior", prior, None)]
        seeds = sorted(
            k.split("_")[-1]
            for k in results
            if k.startswith(f"{name}/residual_") and not k.endswith("/train")
        )
        rows += [
            (
                f"residual seed {s}",
                results[f"{name}/residual_{s}"],
                results.get(f"{name}/residual_{s}/train"),
            )
            for s in seeds
        ]
        for label, r, tr in rows:
            s = r["summary"]
            lines.append(
                f"| {label} | {pct(s['success_rate'])} | {fmt(s['basic_return'])} | {fmt(s[metric], 3)} | "
                f"{fmt(s['addon_return'])} | {tr['timesteps'] if tr else '-'} | "
                f"{str(tr['wall_time_s']) + ' s' if tr else '-'} |"
            )
        if len(seeds) >= 2:
            ss = [results[f"{name}/residual_{s}"]["summary"] for s in seeds]

            def agg(key, sub="mean", ss=ss):
                vals = [x[key] if sub is None else x[key][sub] for x in ss]
                return f"{statistics.mean(vals):.3f} ± {statistics.pstdev(vals):.3f}"

            lines.append(
                f"| residual, {len(seeds)} seeds | {agg('success_rate', None)} | {agg('basic_return')} | "
                f"{agg(metric)} | {agg('addon_return')} | | |"
            )
            ratio = (
                statistics.mean(x[metric]["mean"] for x in ss) / prior["summary"][metric]["mean"]
            )
            lines.append(f"\nResidual mean {metric} / prior's: **{ratio:.2f}**.")
        lines.append("")
    if "ppo-sweep/prior" in results:
        lines += [
            "## Plain SB3 PPO prior, omega' sweep",
            "",
            "Prior: SB3 PPO on CartPole-v1's own reward, rl_zoo3 hyperparameters (ent_coef 0), 1e5 steps. "
            "Add-on `rewards/cartpole_right.yaml`: `-abs(x - 1) / 2.4`, asks the cart to hold x = +1 "
            "instead of wherever the prior keeps it. Residual soft DQN, alpha_hat 1, same budget for every "
            "omega'.",
            "",
            "| omega' | measured ratio (omega' gap / add-on range) | success | mean x | add-on return | basic return |",
            "|---|---|---|---|---|---|",
        ]
        p = results["ppo-sweep/prior"]["summary"]
        lines.append(
            f"| prior | - | {pct(p['success_rate'])} | {fmt(p.get('mean_x'), 3)} | {fmt(p['addon_return'])} | "
            f"{fmt(p['basic_return'])} |"
        )
        for w in PPO_OMEGAS:
            r = results.get(f"ppo-sweep/omega_{w}")
            if not r:
                continue
            tr = results.get(f"ppo-sweep/omega_{w}/train", {})
            sc = tr.get("prior_scale", {})
            label = f"auto = {sc.get('omega_prime', 0):.3g}" if w == "auto" else w
            s = r["summary"]
            lines.append(
                f"| {label} | {sc.get('ratio', float('nan')):.3g} | {pct(s['success_rate'])} | "
                f"{fmt(s.get('mean_x'), 3)} | {fmt(s['addon_return'])} | {fmt(s['basic_return'])} |"
            )
    atomic_write_text(RESULTS / "customize.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="cartpole")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument(
        "--timesteps", type=int, default=None, help="default: the prior's budget (paper: 1e5)"
    )
    ap.add_argument("--episodes", type=int, default=200)
    args = ap.parse_args()
    results = load_json(RESULTS / "customize.json", {})
    seeds = [int(s) for s in args.seeds.split(",")]
    for name in args.only.split(","):
        if name == "ppo-sweep":
            run_ppo_sweep(args.timesteps or 100_000, args.episodes, results)
        elif name in SETS:
            run_set(name, seeds, args.timesteps, args.episodes, results)
        else:
            raise SystemExit(f"unknown set {name}")
        save(results)
        write_markdown(results)


if __name__ == "__main__":
    main()
