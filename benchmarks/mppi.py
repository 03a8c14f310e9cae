"""Residual MPPI (``rq plan --planner mppi``): speed of the batched planner against the same
planner stepping one env copy per sample in Python, and zero-shot quality against the prior.

    .venv/bin/python benchmarks/mppi.py speed   [--states 10] [--samples 64] [--horizon 16]
    .venv/bin/python benchmarks/mppi.py quality --task hopper --prior priors/hopper/sac.zip \
        --episodes 5 [--max-steps 1000] [--omega-prime prior] [--noise-std 0.3] [--lam 1] \
        [--iterations 1]

``speed``: Hopper-v5 with the shipped prior (``priors/hopper/sac.zip``). Along one prior
episode, at ``--states`` states, each variant plans one decision from the same snapshot with
the same seed: ``batched xT`` (``mujoco.rollout`` with T threads, vectorized observations,
batched add-on and log pi) and ``loop`` (one env copy restored and stepped K x H times through
rq's reward channels; log pi batched the same way). Reported: ms per decision, simulated env
steps per second, and the share of the decision spent outside the simulator.

``quality``: ``--episodes`` episodes of the prior and of the planner (episode i seeded
1e6 + i, the evaluation seeds of ``rq eval``), basic / add-on returns, success and the task's
metrics. Results are appended to ``benchmarks/results/mppi.json`` (every quality run is kept,
one per setting tried) and rendered to ``benchmarks/results/mppi.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from common import RESULTS

from rqcli.addons import load_addon
from rqcli.channels import make_env
from rqcli.evaluation import EVAL_SEED, evaluate
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.planning import MPPISettings, ResidualMPPI, plan, snapshot
from rqcli.planning.batch_sims import batch_simulator
from rqcli.serialization import load_prior
from rqcli.tasks import get_task

OUT_JSON = RESULTS / "mppi.json"


def speed(args) -> dict:
    task = get_task("hopper")
    addon = load_addon(task.default_addon_path, task)
    prior = load_prior(args.prior, task)

    def make():
        return make_env(task, addon, channel="addon", monitor=False)

    real = make()
    obs, _ = real.reset(seed=EVAL_SEED)
    states = []
    for t in range(args.states * 10):
        if t % 10 == 0:
            states.append((snapshot(real), obs))
        action, _ = prior.predict(obs[None], deterministic=True)
        obs, _, term, trunc, _ = real.step(action.reshape(-1))
        if term or trunc:
            break
    variants = {f"batched x{n}": ("auto", n) for n in (1, 2)}
    variants["loop"] = ("loop", 1)
    rows = {}
    for name, (kind, threads) in variants.items():
        s = MPPISettings(
            samples=args.samples, horizon=args.horizon, omega_prime=0.04, simulator=kind
        )
        planner = ResidualMPPI(prior, s, batch_simulator(task, addon, make, kind, threads))
        planner.reset(0)
        planner.plan(states[0][1], states[0][0])  # warm up (first nominal rollout)
        total = physics = steps = 0.0
        actions = []
        for state, o in states:
            planner.reset(0)  # the same seed and no previous plan for every variant
            t0 = time.perf_counter()
            actions.append(planner.plan(o, state))
            total += time.perf_counter() - t0
            physics += planner.stats.env_step_time
            steps += planner.stats.env_steps
        planner.close()
        n = len(states)
        rows[name] = {
            "ms_per_decision": 1000 * total / n,
            "env_steps_per_s": steps / total,
            "outside_simulator_share": 1 - physics / total,
            "actions": np.asarray(actions).tolist(),
        }
        print(name, {k: round(v, 3) for k, v in rows[name].items() if k != "actions"})
    base = rows["loop"]["ms_per_decision"]
    for r in rows.values():
        r["speedup_vs_loop"] = base / r["ms_per_decision"]
    same = all(np.allclose(rows[n]["actions"], rows["loop"]["actions"], atol=1e-6) for n in rows)
    return {
        "kind": "speed",
        "task": "hopper",
        "samples": args.samples,
        "horizon": args.horizon,
        "states": len(states),
        "same_actions_as_loop": bool(same),
        "rows": {n: {k: v for k, v in r.items() if k != "actions"} for n, r in rows.items()},
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
    }


def prior_cut(prior, task, addon, episodes: int, max_steps: int, seed: int = EVAL_SEED) -> dict:
    """The prior's episodes cut at ``max_steps`` like the planner's: mean basic and add-on
    returns and each metric's per-step mean over the same steps (deterministic, seeds 1e6 + i)."""
    basic, extra, metrics = [], [], {m.name: [] for m in task.metrics}
    for i in range(episodes):
        env = make_env(task, addon, channel="basic", monitor=False)
        obs, _ = env.reset(seed=seed + i)
        b = a = 0.0
        n = 0
        sums = dict.fromkeys(metrics, 0.0)
        while n < max_steps:
            n += 1
            action, _ = prior.predict(np.asarray(obs)[None], deterministic=True)
            obs, _, term, trunc, info = env.step(action[0])
            b += info["rq"]["basic"]
            a += info["rq"]["addon"]
            for m in task.metrics:
                sums[m.name] += float(info["rq_features"][m.feature])
            if term or trunc:
                break
        env.close()
        basic.append(b)
        extra.append(a)
        for k in metrics:
            metrics[k].append(sums[k] / n)
    return {
        "max_steps": max_steps,
        "basic_return": float(np.mean(basic)),
        "addon_return": float(np.mean(extra)),
        **{k: float(np.mean(v)) for k, v in metrics.items()},
    }


def quality(args) -> dict:
    task = get_task(args.task)
    addon = load_addon(task.default_addon_path, task)
    prior = load_prior(args.prior, task)
    t0 = time.time()
    base = evaluate(prior, task, addon=addon, episodes=args.episodes, seed=args.seed)["summary"]
    cut = (
        prior_cut(prior, task, addon, args.episodes, args.max_steps, args.seed)
        if args.max_steps
        else None
    )
    w = args.omega_prime
    w = float(w) if w not in ("auto", "prior") else w
    settings = MPPISettings(
        samples=args.samples,
        horizon=args.horizon,
        lam=args.lam,
        noise_std=args.noise_std,
        omega_prime=w,
        max_steps=args.max_steps,
        iterations=args.iterations,
        threads=args.threads,
    )
    t1 = time.time()
    res = plan(task, prior, addon, settings, episodes=args.episodes, seed=args.seed)
    summ = res["summary"]
    print(json.dumps({k: summ[k] for k in ("basic_return", "addon_return", "success_rate")}))
    return {
        "kind": "quality",
        "task": args.task,
        "prior": args.prior,
        "episodes": args.episodes,
        "seed": args.seed,
        "max_steps": args.max_steps,
        "planner": summ["planner"],
        "prior_summary": base,
        "prior_cut": cut,
        "mppi_summary": summ,
        "wall_time_s": {"prior": t1 - t0, "mppi": time.time() - t1},
    }


def _setting(r: dict) -> tuple:
    """What makes two quality runs the same experiment (the rollout threads do not change a
    plan: every sample's physics is the same on any thread)."""
    planner = {k: v for k, v in r["planner"].items() if k != "threads"}
    return r["task"], r["prior"], r["max_steps"], json.dumps(planner, sort_keys=True)


def _pooled_groups(results: list[dict]) -> dict[tuple, list[dict]]:
    """Settings run one episode per process (``--episodes 1 --seed S``, e.g. spread over
    sessions) at least twice -> their runs."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        if r["kind"] == "quality" and r["episodes"] == 1:
            groups.setdefault(_setting(r), []).append(r)
    return {k: runs for k, runs in groups.items() if len(runs) > 1}


def render_pooled(groups: dict[tuple, list[dict]]) -> list[str]:
    """One table per pooled setting: its episodes, each beside the prior's on the same seed."""
    lines = []
    for (task, prior, _, _), runs in groups.items():
        runs = sorted(runs, key=lambda r: r.get("seed", EVAL_SEED))
        metric = get_task(task).metrics[0].name
        s = runs[0]["planner"]
        lines += [
            "",
            f"## Pooled: {task}, {len(runs)} episodes, one per run (seeds "
            + ", ".join(str(r.get("seed", EVAL_SEED)) for r in runs)
            + ")",
            "",
            f"Planner: K {s['samples']}, H {s['horizon']}, {s.get('iterations', 1)} "
            f"iteration(s), lambda {s['lam']}, noise {s['noise_std']}, omega' "
            f"{s['omega_prime']:.4g}, gamma {s['gamma']:.3g}; prior `{prior}`.",
            "",
            f"| seed | prior basic | MPPI basic | MPPI / prior | prior {metric} | MPPI {metric} "
            "| MPPI success |",
            "|---|---|---|---|---|---|---|",
        ]
        rows = []
        for r in runs:
            p, m = r["prior_summary"], r["mppi_summary"]
            pb, mb = p["basic_return"]["mean"], m["basic_return"]["mean"]
            pm, mm = p[metric]["mean"], m[metric]["mean"]
            rows.append((pb, mb, pm, mm, m.get("success_rate") or 0.0))
            lines.append(
                f"| {r.get('seed', EVAL_SEED)} | {pb:.1f} | {mb:.1f} | {100 * mb / pb:.1f} % | {pm:.4g} | "
                f"{mm:.4g} | {100 * (m.get('success_rate') or 0):.0f} % |"
            )
        a = np.asarray(rows)
        lines += [
            f"| **mean** | {a[:, 0].mean():.1f} | {a[:, 1].mean():.1f} | "
            f"{100 * a[:, 1].mean() / a[:, 0].mean():.1f} % | {a[:, 2].mean():.4g} | "
            f"{a[:, 3].mean():.4g} | {100 * a[:, 4].mean():.0f} % |",
            "",
            f"{metric} above the prior's in {int((a[:, 3] > a[:, 2]).sum())} of {len(a)} "
            f"episodes (mean difference {np.mean(a[:, 3] - a[:, 2]):+.4g}, std "
            f"{np.std(a[:, 3] - a[:, 2]):.3g}); basic return >= 90 % of the prior's in "
            f"{int((a[:, 1] >= 0.9 * a[:, 0]).sum())} of {len(a)}.",
        ]
    return lines


def render(results: list[dict]) -> str:
    lines = ["# Residual MPPI (`rq plan --planner mppi`)", "", "Written by `benchmarks/mppi.py`."]
    groups = _pooled_groups(results)
    lines += render_pooled(groups)
    pooled = {id(r) for runs in groups.values() for r in runs}
    for r in results:
        if id(r) in pooled:
            continue  # in its pooled table above
        if r["kind"] == "speed":
            lines += [
                "",
                f"## Speed: Hopper-v5, K = {r['samples']}, H = {r['horizon']}, "
                f"{r['states']} states of a prior episode ({r['machine']})",
                "",
                f"Same actions as the loop planner at every state: {r['same_actions_as_loop']}. "
                "For `loop` the simulator time is the whole `env.step` loop (rq's wrappers and "
                "the add-on included), so its outside share is only the weights and log pi.",
                "",
                "| variant | ms / decision | env steps / s | outside the simulator | vs loop |",
                "|---|---|---|---|---|",
            ]
            for name, row in r["rows"].items():
                lines.append(
                    f"| {name} | {row['ms_per_decision']:.1f} | {row['env_steps_per_s']:.0f} | "
                    f"{100 * row['outside_simulator_share']:.0f} % | {row['speedup_vs_loop']:.2f}x |"
                )
        else:
            p, m, s = r["prior_summary"], r["mppi_summary"], r["planner"]
            metric = get_task(r["task"]).metrics[0].name
            lines += [
                "",
                f"## Quality: {r['task']}, {r['episodes']} episodes (seeds "
                f"{r.get('seed', EVAL_SEED)} + i)"
                + (f", cut at {r['max_steps']} steps" if r["max_steps"] else ""),
                "",
                f"Planner: K {s['samples']}, H {s['horizon']}, {s.get('iterations', 1)} "
                f"iteration(s), lambda {s['lam']}, noise "
                f"{s['noise_std']}, omega' {s['omega_prime']:.4g}, gamma {s['gamma']:.3g}; "
                f"{m['decisions_per_second']:.2f} decisions/s; prior `{r['prior']}`.",
                "",
                f"| policy | success | basic return | add-on return | {metric} |",
                "|---|---|---|---|---|",
            ]
            for name, x in (("prior", p), ("residual MPPI", m)):
                met = x.get(metric) or {}
                lines.append(
                    f"| {name} | {100 * (x.get('success_rate') or 0):.0f} % | "
                    f"{x['basic_return']['mean']:.2f} ± {x['basic_return']['std']:.2f} | "
                    f"{x['addon_return']['mean']:.2f} | {met.get('mean', float('nan')):.4g} |"
                )
            cut = r.get("prior_cut")
            if cut:  # the prior over the planner's steps (success is not defined on a cut)
                lines.append(
                    f"| prior, first {cut['max_steps']} steps | - | {cut['basic_return']:.2f} | "
                    f"{cut['addon_return']:.2f} | {cut.get(metric, float('nan')):.4g} |"
                )
    return "\n".join(lines) + "\n"


def rerender(out_json: Path = OUT_JSON) -> None:
    atomic_write_text(out_json.with_suffix(".md"), render(json.loads(out_json.read_text())))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["speed", "quality"])
    ap.add_argument("--task", default="hopper")
    ap.add_argument("--prior", default="priors/hopper/sac.zip")
    ap.add_argument("--states", type=int, default=10)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--horizon", type=int, default=16)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--omega-prime", default="prior")
    ap.add_argument("--noise-std", type=float, default=0.3)
    ap.add_argument("--lam", type=float, default=1.0)
    ap.add_argument("--iterations", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2, help="mujoco.rollout threads (quality)")
    ap.add_argument("--seed", type=int, default=EVAL_SEED, help="episode i is seeded seed + i")
    ap.add_argument(
        "--out",
        default=OUT_JSON.name,
        help="results file under benchmarks/results (its .md is rendered beside it); one "
        "file per concurrent process",
    )
    args = ap.parse_args()
    out_json = RESULTS / args.out
    result = speed(args) if args.what == "speed" else quality(args)
    old = json.loads(out_json.read_text()) if out_json.exists() else []
    # a new speed measurement replaces the old one; quality runs accumulate (one per setting)
    old = [r for r in old if not (r["kind"] == "speed" == result["kind"])]
    results = [*old, result]
    atomic_write_json(out_json, results)
    atomic_write_text(out_json.with_suffix(".md"), render(results))


if __name__ == "__main__":
    main()
