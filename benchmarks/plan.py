"""Planner quality ("Quality"): residual max-entropy MCTS vs the prior alone.

    .venv/bin/python benchmarks/plan.py [--episodes 50] [--iterations 100] [--horizon 6]
                                        [--max-steps N] [--pilot-steps 100]

CartPole: the soft-DQN prior ``benchmarks/runs/priors/cartpole-soft-dqn/model.zip`` (alpha 1,
1e5 steps, from benchmarks/priors.py) customized with ``rewards/cartpole_center.yaml``
(r_R = -|x| / 2.4) by planning (``rqcli.planning.plan_episodes``; omega' = alpha_hat = 1,
epsilon 1, the prior's gamma 0.99). Episode i is seeded ``SEED + i`` for the planner and
for the prior alone (``rqcli.evaluation.evaluate``, deterministic), so the comparison is
paired. Metrics: mean |x| (the add-on's target), success (500 steps without falling), basic
and add-on returns.

First a speed pilot (one episode cut at ``--pilot-steps`` decisions) prints decisions/s and
the CPU time the full run would need at these settings. Every finished episode is saved to
``benchmarks/runs/plan/cartpole_it<I>_h<H>[_cut<M>].json`` at once, so a rerun resumes.
``--max-steps`` cuts episodes (the prior is then run with the same cut).

Highway: only run when ``benchmarks/runs/priors/highway-fast-soft-dqn/model.zip`` exists;
otherwise plan.md says why not. Writes ``benchmarks/results/plan.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from common import RESULTS, ROOT, RUNS, load_json

from rqcli.addons import load_addon
from rqcli.channels import make_env
from rqcli.evaluation import evaluate, summarize
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.planning import PlanSettings, plan_episodes
from rqcli.serialization import load_prior
from rqcli.tasks import get_task

SEED = 1_000_000  # the evaluation seeds of benchmarks/customize.py
CARTPOLE_PRIOR = RUNS / "priors" / "cartpole-soft-dqn" / "model.zip"
CARTPOLE_ADDON = ROOT.parent / "rewards" / "cartpole_center.yaml"
HIGHWAY_PRIOR = RUNS / "priors" / "highway-fast-soft-dqn-1e5" / "model.zip"
HIGHWAY_ADDON = ROOT.parent / "rewards" / "highway_right_lane.yaml"


def planner_settings(args) -> dict:
    return {
        "iterations": args.iterations,
        "horizon": args.horizon,
        "omega_prime": 1.0,
        "alpha_hat": 1.0,
        "epsilon": 1.0,
        "max_steps": args.max_steps,
    }


def search_settings(s: dict, **extra) -> PlanSettings:
    """The planner's PlanSettings from a settings record ``s`` (other keys of ``s`` ignored)."""
    keys = ("iterations", "horizon", "omega_prime", "alpha_hat", "epsilon", "max_steps")
    return PlanSettings(**{**{k: s.get(k) for k in keys}, **extra})


def pilot(task, prior, addon, s: dict, steps: int, episodes: int) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    settings = search_settings(s, max_steps=steps)
    rec = plan_episodes(task, prior, addon, episodes=1, seed=SEED + 999, settings=settings)[0]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    per_episode = min(s["max_steps"] or 500, 500)
    out = {
        "decisions": rec["decisions"],
        "wall_s": wall,
        "cpu_s": cpu,
        "decisions_per_second": rec["decisions"] / wall,
        "env_steps_per_decision": rec["env_steps_per_decision"],
        "outside_env_share": rec["outside_env_share"],
        "estimated_cpu_s": cpu / rec["decisions"] * per_episode * episodes,
    }
    print(
        f"pilot: {rec['decisions']} decisions in {wall:.1f} s wall / {cpu:.1f} s CPU, "
        f"{out['decisions_per_second']:.1f} decisions/s, {rec['env_steps_per_decision']:.0f} env steps/decision; "
        f"full run ~{out['estimated_cpu_s'] / 60:.1f} min CPU (at most {episodes} x {per_episode} decisions)",
        flush=True,
    )
    return out


def diagnose(task, prior, addon, s: dict, decisions: int) -> dict:
    """Why the planner does (not) change the prior's actions: root gaps along one episode."""
    from rqcli.planning import ResidualMENTS, snapshot

    real = make_env(task, addon, channel="addon", monitor=False)
    sim = make_env(task, addon, channel="addon", monitor=False)
    obs, _ = real.reset(seed=SEED)
    sim.reset(seed=SEED)
    settings = search_settings(s, gamma=float(prior.model.gamma))
    planner = ResidualMENTS(prior, 2, settings, rng=np.random.default_rng([SEED, 0]))
    q_gap, lp_gap, differs = [], [], []
    for _ in range(decisions):
        root = planner.search(sim, obs, state=snapshot(real))
        lp = planner.node_log_pi(root)
        action = int(np.argmax(planner.root_scores(root)))
        q_gap.append(abs(root.q[1] - root.q[0]))
        lp_gap.append(abs(s["omega_prime"] * (lp[1] - lp[0])))
        differs.append(action != int(np.argmax(lp)))
        obs, _, term, trunc, _ = real.step(action)
        if term or trunc:
            break
    q_gap, lp_gap = np.array(q_gap), np.array(lp_gap)
    out = {
        "decisions": len(q_gap),
        "q_gap_median": float(np.median(q_gap)),
        "q_gap_p90": float(np.quantile(q_gap, 0.9)),
        "logpi_gap_median": float(np.median(lp_gap)),
        "logpi_gap_p10": float(np.quantile(lp_gap, 0.1)),
        "share_q_gap_exceeds_logpi_gap": float(np.mean(q_gap > lp_gap)),
        "share_action_differs": float(np.mean(differs)),
    }
    print(f"diagnosis: {out}", flush=True)
    return out


def planner_records(
    task, prior, addon, s: dict, episodes: int, path, metric: str = "abs_x", **plan_kwargs
) -> dict:
    """Per-episode planner records, resumed from / saved to ``path`` after every episode.

    ``s``: the settings (planner hyperparameters; a change starts the records afresh);
    ``plan_kwargs``: further :class:`PlanSettings` fields that do not change the search."""
    state = load_json(path, None)
    if state is None or state["settings"] != s:
        state = {"settings": s, "records": {}}
    for i in range(episodes):
        if str(i) in state["records"]:
            continue
        t0, c0 = time.perf_counter(), time.process_time()
        settings = search_settings(s, **plan_kwargs)
        rec = plan_episodes(task, prior, addon, episodes=1, seed=SEED + i, settings=settings)[0]
        rec["episode_wall_s"] = time.perf_counter() - t0
        rec["episode_cpu_s"] = time.process_time() - c0
        state["records"][str(i)] = rec
        atomic_write_json(path, state)
        print(
            f"{task.name} planner episode {i}: length {rec['length']}, {metric} {rec[metric]:.3f}, "
            f"success {rec['success']}, {rec['episode_wall_s']:.0f} s wall / {rec['episode_cpu_s']:.0f} s CPU",
            flush=True,
        )
    return state


def prior_records(
    task, model_path, addon, episodes: int, max_steps: int | None
) -> tuple[list, float]:
    """The prior alone on the same seeds: ``evaluate`` (or the same cut as the planner)."""
    t0 = time.perf_counter()
    if max_steps is None or max_steps >= 500:
        res = evaluate(
            str(model_path), task, addon, episodes=episodes, seed=SEED, deterministic=True
        )
        return res["episodes"], time.perf_counter() - t0
    prior = load_prior(model_path, task)
    records = []
    for i in range(episodes):
        env = make_env(task, addon, channel="addon", monitor=False)
        obs, _ = env.reset(seed=SEED + i)
        rec = None
        for _ in range(max_steps):
            action, _ = prior.model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = env.step(int(action))
            if "rq_episode" in info:
                rec = dict(info["rq_episode"])
                break
        if rec is None:
            rec = env.episode_summary(False, True, info["rq_features"], info)
        records.append(rec)
    return records, time.perf_counter() - t0


def _ms(values) -> str:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return "-"
    return f"{a.mean():.3f} ± {a.std():.3f}"


def _pct(rate) -> str:
    return "-" if rate is None else f"{100 * rate:.0f}%"


def report(res: dict) -> str:
    s, p, d = res["settings"], res["pilot"], res["diagnosis"]
    plan = [res["planner"][str(i)] for i in range(res["episodes"])]
    prior = res["prior"]
    cut = (
        f", episodes cut at {s['max_steps']} steps (prior on the same cut)"
        if s["max_steps"]
        else ""
    )
    diff = np.array([a["abs_x"] - b["abs_x"] for a, b in zip(plan, prior, strict=True)])
    se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
    ratio = np.mean([r["abs_x"] for r in plan]) / np.mean([r["abs_x"] for r in prior])
    ps, qs = summarize(plan, "cartpole"), summarize(prior, "cartpole")
    wall = sum(r["episode_wall_s"] for r in plan)
    cpu = sum(r["episode_cpu_s"] for r in plan)
    lines = [
        "# Planner quality: residual max-entropy MCTS vs the prior alone",
        "",
        f"Generated by `python benchmarks/plan.py` on {time.strftime('%Y-%m-%d %H:%M')}; {platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} CPU cores shared with two other long benchmark jobs, torch 1 thread.",
        "",
        "## CartPole",
        "",
        f"Prior: soft DQN `{CARTPOLE_PRIOR.relative_to(ROOT.parent)}` (alpha 1, 1e5 steps). Add-on "
        f"`rewards/cartpole_center.yaml` (r_R = -|x|/2.4). Planner: **{s['iterations']} iterations, horizon "
        f"{s['horizon']}**, omega' = alpha_hat = {s['omega_prime']:g}, epsilon {s['epsilon']:g}, gamma 0.99 "
        f"(the prior's), one search per decision; **{res['episodes']} episodes**, seeds {SEED}..{SEED + res['episodes'] - 1}"
        f" for both{cut}. The prior alone: `rqcli.evaluation.evaluate`, deterministic, the same seeds.",
        "",
        f"Speed pilot before the run (one episode, {p['decisions']} decisions): {p['decisions_per_second']:.1f} "
        f"decisions/s, {p['env_steps_per_decision']:.0f} env steps/decision, "
        f"{100 * p['outside_env_share']:.0f}% of planning time outside env steps (CartPole steps are ~60 us, so "
        "per-node work — prior forward pass, snapshots, backups — dominates); estimated "
        f"{p['estimated_cpu_s'] / 60:.1f} min CPU for the run.",
        "",
        "| policy | episodes | mean abs(x) | success | basic return | add-on return | length | wall time |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        f"| prior alone | {len(prior)} | {_ms(r['abs_x'] for r in prior)} | "
        f"{_pct(qs['success_rate'])} | {_ms(r['basic_return'] for r in prior)} | "
        f"{_ms(r['addon_return'] for r in prior)} | {_ms(r['length'] for r in prior)} | {res['prior_wall_s']:.1f} s |",
        f"| planner ({s['iterations']} it, H {s['horizon']}) | {len(plan)} | {_ms(r['abs_x'] for r in plan)} | "
        f"{_pct(ps['success_rate'])} | {_ms(r['basic_return'] for r in plan)} | "
        f"{_ms(r['addon_return'] for r in plan)} | {_ms(r['length'] for r in plan)} | {wall:.0f} s ({cpu:.0f} s CPU) |",
        "",
        f"Mean abs(x), planner / prior: **{ratio:.2f}**; paired difference per episode {diff.mean():+.4f} ± "
        f"{se:.4f} (s.e.), {diff.mean() / se if se > 0 else 0.0:+.1f} standard errors. "
        f"Planner: {np.mean([r['decisions_per_second'] for r in plan]):.1f} decisions/s, "
        f"{np.mean([r['env_steps_per_decision'] for r in plan]):.0f} env steps/decision, "
        f"{100 * np.mean([r['outside_env_share'] for r in plan]):.0f}% outside env steps.",
        "",
        f"Diagnosis (the first {d['decisions']} decisions of episode 0, same settings): the root's "
        f"|Q_R(s,1) - Q_R(s,0)| has median {d['q_gap_median']:.4f} (90th percentile {d['q_gap_p90']:.4f}); "
        f"the prior's omega' |log pi(1|s) - log pi(0|s)| has median {d['logpi_gap_median']:.3f} (10th "
        f"percentile {d['logpi_gap_p10']:.3f}); the Q_R gap is the larger one at "
        f"{100 * d['share_q_gap_exceeds_logpi_gap']:.1f}% of decisions and the planner's action differs from "
        f"the prior's argmax at {100 * d['share_action_differs']:.1f}%. The search sees r_R = -|x|/2.4 over "
        f"only H = {s['horizon']} steps ({0.02 * s['horizon']:.2f} s of CartPole time), where one push "
        "barely moves x, so it re-ranks actions only where the prior is nearly indifferent. Residual soft "
        "DQN (benchmarks/customize.py) learns Q_R over the whole discounted future and is the method "
        "that moves |x| on CartPole.",
        "",
    ]
    lines += sweep_report(res.get("sweep"), s)
    lines += [
        "",
        "## Highway",
        "",
    ]
    if res.get("highway") is None:
        lines += [
            "Not run: no highway-fast prior "
            f"(`{HIGHWAY_PRIOR.relative_to(ROOT.parent)}` does not exist; train it with "
            "`benchmarks/priors.py --only highway-fast-soft-dqn-1e5`).",
        ]
    else:
        lines += highway_report(res["highway"])
    lines += [
        "",
        f"Reproduce: `.venv/bin/python benchmarks/plan.py --episodes {res['episodes']} --iterations "
        f"{s['iterations']} --horizon {s['horizon']}"
        + (f" --max-steps {s['max_steps']}" if s["max_steps"] else "")
        + "`"
        + (
            f"; highway: `--highway-only --highway-iterations {res['highway']['settings']['iterations']} "
            f"--highway-episodes {res['highway']['episodes']}`"
            if res.get("highway")
            else ""
        )
        + " (both resume from the per-episode json in benchmarks/runs/plan/).",
        "",
    ]
    return "\n".join(lines)


def omega_sweep(args, task, prior, addon) -> dict:
    """CartPole with smaller omega' (= alpha_hat): the planner weighs log pi less against Q_R."""
    out = {}
    prior_recs = None
    for w in [float(x) for x in args.omega_sweep.split(",") if x]:
        s = {**planner_settings(args), "omega_prime": w, "alpha_hat": w}
        name = f"cartpole_it{s['iterations']}_h{s['horizon']}_omega{w:g}"
        state = planner_records(
            task, prior, addon, s, args.sweep_episodes, RUNS / "plan" / f"{name}.json"
        )
        out[f"{w:g}"] = [state["records"][str(i)] for i in range(args.sweep_episodes)]
    if out:
        prior_recs, _ = prior_records(
            task, CARTPOLE_PRIOR, addon, args.sweep_episodes, args.max_steps
        )
    return {"episodes": args.sweep_episodes, "planner": out, "prior": prior_recs}


def sweep_report(sw: dict, s: dict) -> list[str]:
    if not sw or not sw.get("planner"):
        return []
    lines = [
        "",
        f"### omega' sweep (omega' = alpha_hat; {s['iterations']} iterations, horizon {s['horizon']}, "
        f"{sw['episodes']} episodes, the same seeds)",
        "",
        "| policy | mean abs(x) | success | basic return | add-on return | length |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    rows = [("prior alone", sw["prior"])] + [
        (f"planner, omega' = {w}", recs) for w, recs in sw["planner"].items()
    ]
    for name, recs in rows:
        succ = np.mean([bool(r["success"]) for r in recs])
        lines.append(
            f"| {name} | {_ms(r['abs_x'] for r in recs)} | {100 * succ:.0f}% | "
            f"{_ms(r['basic_return'] for r in recs)} | {_ms(r['addon_return'] for r in recs)} | "
            f"{_ms(r['length'] for r in recs)} |"
        )
    base = np.mean([r["abs_x"] for r in sw["prior"]])
    worse = [w for w, recs in sw["planner"].items() if np.mean([r["abs_x"] for r in recs]) > base]
    if worse:
        lines += [
            "",
            f"Weighing the prior less does not help: at omega' = {', '.join(worse)} mean abs(x) is above "
            "the prior's. Over H steps with random rollouts, Q_R(s, .) differs between the two pushes by "
            "far less than its estimation noise, so trusting it more makes the actions noisier, not "
            "more centred.",
        ]
    return lines


def _rel(path: str) -> str:
    try:
        return str(Path(path).resolve().relative_to(ROOT.parent.resolve()))
    except ValueError:
        return path


def highway_report(h: dict) -> list[str]:
    s = h["settings"]
    plan, prior = h["planner"], h["prior"]
    wall = sum(r["episode_wall_s"] for r in plan)
    diff = np.array([a["lane"] - b["lane"] for a, b in zip(plan, prior, strict=True)])
    se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
    lines = [
        f"Task `highway-fast` ({s['vehicles']} vehicles, 3 lanes, 40 decisions at 1 Hz). Prior: soft DQN "
        f"`{_rel(s['prior'])}` (1e5 steps, see priors.md). Add-on `rewards/highway_right_lane.yaml` (0.5 lane/(lanes-1), "
        f"lane 0 = leftmost). Planner: **{s['iterations']} iterations, horizon {s['horizon']}**, omega' = "
        f"alpha_hat = {s['omega_prime']:g}, epsilon {s['epsilon']:g}, gamma {s['gamma']:g} (the prior's), "
        f"rollouts without observations; **{h['episodes']} episodes**, seeds {SEED}..{SEED + h['episodes'] - 1}, "
        "the prior alone deterministic on the same seeds.",
        "",
        "| policy | episodes | success | lane fraction | right-lane share | basic return | add-on return | length | wall time |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, recs, t in (
        ("prior alone", prior, f"{h['prior_wall_s']:.1f} s"),
        (f"planner ({s['iterations']} it, H {s['horizon']})", plan, f"{wall:.0f} s"),
    ):
        succ = np.mean([bool(r["success"]) for r in recs])
        lines.append(
            f"| {name} | {len(recs)} | {100 * succ:.0f}% | {_ms(r['lane'] for r in recs)} | "
            f"{_ms(r['right_lane_share'] for r in recs)} | {_ms(r['basic_return'] for r in recs)} | "
            f"{_ms(r['addon_return'] for r in recs)} | {_ms(r['length'] for r in recs)} | {t} |"
        )
    lines += [
        "",
        f"Lane fraction, planner - prior, paired per episode: {diff.mean():+.3f} ± {se:.3f} (s.e.). "
        f"Planner: {np.mean([r['decisions_per_second'] for r in plan]):.2f} decisions/s, "
        f"{np.mean([r['env_steps_per_decision'] for r in plan]):.0f} env steps/decision, "
        f"{100 * np.mean([r['outside_env_share'] for r in plan]):.1f}% of planning time outside env steps.",
    ]
    return lines


def highway(args) -> dict | None:
    """Planner vs prior on highway-fast, one episode at a time, resumed from a json per setting."""
    prior_path = Path(args.highway_prior)
    if not prior_path.exists():
        return None
    task = get_task("highway-fast")
    addon = load_addon(str(HIGHWAY_ADDON), task)
    prior = load_prior(prior_path, task)
    s = {
        "prior": str(prior_path),
        "iterations": args.highway_iterations,
        "horizon": 6,
        "omega_prime": 1.0,
        "alpha_hat": 1.0,
        "epsilon": 1.0,
        "gamma": float(prior.model.gamma),
        "vehicles": int(task.config.get("vehicles_count", 0)),
    }
    path = RUNS / "plan" / f"highway-fast_it{s['iterations']}_h{s['horizon']}.json"
    state = planner_records(
        task, prior, addon, s, args.highway_episodes, path, "lane", rollout_observations="auto"
    )
    t0 = time.perf_counter()
    base = evaluate(str(prior_path), task, addon, episodes=args.highway_episodes, seed=SEED)
    return {
        "settings": s,
        "episodes": args.highway_episodes,
        "planner": [state["records"][str(i)] for i in range(args.highway_episodes)],
        "prior": base["episodes"],
        "prior_wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--horizon", type=int, default=6)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--pilot-steps", type=int, default=100)
    ap.add_argument("--pilot-only", action="store_true", help="only the speed pilot")
    ap.add_argument("--diagnose-decisions", type=int, default=200)
    ap.add_argument("--highway-episodes", type=int, default=20)
    ap.add_argument("--highway-iterations", type=int, default=50)
    ap.add_argument("--highway-prior", default=str(HIGHWAY_PRIOR))
    ap.add_argument("--omega-sweep", default="", help="e.g. 0.3,0.1: CartPole with these omega'")
    ap.add_argument("--sweep-episodes", type=int, default=10)
    ap.add_argument(
        "--sweep-only", action="store_true", help="run the sweep; reuse the other saved results"
    )
    ap.add_argument(
        "--highway-only",
        action="store_true",
        help="run the highway part; reuse the saved CartPole result for the report",
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.highway_only or args.sweep_only:
        name = f"cartpole_it{args.iterations}_h{args.horizon}" + (
            f"_cut{args.max_steps}" if args.max_steps else ""
        )
        res = load_json(RUNS / "plan" / f"{name}_result.json", None)
        if res is None:
            raise SystemExit(f"no saved CartPole result {name}_result.json: run the whole script")
        new = {}
        if args.highway_only:
            new["highway"] = highway(args)
        if args.sweep_only:
            task = get_task("cartpole")
            addon = load_addon(str(CARTPOLE_ADDON), task)
            new["sweep"] = omega_sweep(args, task, load_prior(CARTPOLE_PRIOR, task), addon)
        # re-read: a --highway-only and a --sweep-only run may share the file
        res = {**load_json(RUNS / "plan" / f"{name}_result.json", res), **new}
        atomic_write_json(RUNS / "plan" / f"{name}_result.json", res)
        atomic_write_text(RESULTS / "plan.md", report(res))
        print(report(res))
        return
    task = get_task("cartpole")
    addon = load_addon(str(CARTPOLE_ADDON), task)
    prior = load_prior(CARTPOLE_PRIOR, task)
    s = planner_settings(args)
    p = pilot(task, prior, addon, s, args.pilot_steps, args.episodes)
    if args.pilot_only:
        return
    name = f"cartpole_it{s['iterations']}_h{s['horizon']}" + (
        f"_cut{s['max_steps']}" if s["max_steps"] else ""
    )
    state = planner_records(task, prior, addon, s, args.episodes, RUNS / "plan" / f"{name}.json")
    prior_recs, prior_wall = prior_records(
        task, CARTPOLE_PRIOR, addon, args.episodes, s["max_steps"]
    )
    diagnosis = diagnose(task, prior, addon, s, args.diagnose_decisions)
    res = {
        "settings": s,
        "episodes": args.episodes,
        "pilot": p,
        "diagnosis": diagnosis,
        "planner": state["records"],
        "prior": prior_recs,
        "prior_wall_s": prior_wall,
        "highway": highway(args),
        "sweep": omega_sweep(args, task, prior, addon) if args.omega_sweep else None,
    }
    atomic_write_json(RUNS / "plan" / f"{name}_result.json", res)
    text = report(res)
    atomic_write_text(RESULTS / "plan.md", text)
    print(text)


if __name__ == "__main__":
    main()
