"""Planner speed ("Performance"): snapshot planner vs naive deep-copy-and-replay planner.

    .venv/bin/python benchmarks/plan_speed.py [--iterations 50,150] [--decisions 4,2] [--horizon 6]

highway-fast (``rqcli.tasks.get_task("highway-fast")``: highway-fast-v0, 20 vehicles, 3
lanes, 5 Hz simulation / 1 Hz decisions) with the add-on ``rewards/highway_right_lane.yaml``.
At every measured state of one real episode, four planners search the same state with the
same seed, iterations, horizon and hyperparameters:

- ``snapshot``: :class:`ResidualMENTS` with ``strategy="snapshot"`` (restores node snapshots;
  what ``rq plan`` runs),
- ``snapshot, no rollout obs``: the same with ``rollout_observations=False`` (rollout steps
  skip highway-env's Kinematics observation),
- ``naive``: :class:`ResidualMENTS` with ``strategy="replay"`` (deep-copies the root env every
  iteration and replays the path, as highway-env's own MCTS does),
- ``naive, no rollout obs``: the naive planner with the same option (replay and rollout steps
  skip the observation).

All four build the same tree (checked: identical root Q_R, visit counts and action at every
state), so the comparison is of cost only. The real env then takes the snapshot planner's
action. Before the measurement the script checks ``step_unobserved`` against ``env.step``
(identical states, rewards, info on random steps) and that it refuses add-ons that read
observations.

``--workers K`` (K > 1) adds a fifth variant, ``root-parallel xK, no rollout obs``
(:class:`rqcli.planning.parallel.RootParallelPlanner`: the iterations split over K processes,
roots merged): a different search (K shallower trees), so it is compared on wall time only,
and only means something when K cores are free.

Prior: ``benchmarks/runs/priors/highway-fast-soft-dqn-1e5/model.zip`` when it exists, else a freshly
initialised soft DQN saved to ``benchmarks/runs/plan/untrained_highway_prior.zip`` (speed does
not depend on the prior's quality; the tree shape a little). Writes
``benchmarks/results/plan_speed.md`` and ``benchmarks/runs/plan/plan_speed.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from common import RESULTS, ROOT, RUNS

from rqcli.addons import AddOn, load_addon
from rqcli.channels import make_env
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json, atomic_write_text
from rqcli.planning import (
    PlanSettings,
    ResidualMENTS,
    RootParallelPlanner,
    SearchStats,
    snapshot,
    step_unobserved,
    unobserved_steps_problem,
)
from rqcli.serialization import load_prior
from rqcli.tasks import get_task

TASK = "highway-fast"
ADDON = ROOT.parent / "rewards" / "highway_right_lane.yaml"
TRAINED_PRIOR = RUNS / "priors" / "highway-fast-soft-dqn-1e5" / "model.zip"
UNTRAINED_PRIOR = RUNS / "plan" / "untrained_highway_prior.zip"
VARIANTS = (  # name, simulator strategy, rollout_observations
    ("snapshot", "snapshot", True),
    ("snapshot, no rollout obs", "snapshot", False),
    ("naive", "replay", True),
    ("naive, no rollout obs", "replay", False),
)


def get_prior(task):
    if TRAINED_PRIOR.exists():
        return load_prior(
            TRAINED_PRIOR, task
        ), f"trained soft-DQN prior `{TRAINED_PRIOR.relative_to(ROOT.parent)}`"
    if not UNTRAINED_PRIOR.exists():
        from rqcli.algos.soft_dqn import SoftDQN

        UNTRAINED_PRIOR.parent.mkdir(parents=True, exist_ok=True)
        SoftDQN("MlpPolicy", task.make(), alpha=1.0, seed=0, device="cpu").save(UNTRAINED_PRIOR)
    return load_prior(UNTRAINED_PRIOR, task), (
        f"freshly initialised soft DQN (alpha 1, seed 0; no highway-fast prior was trained), "
        f"`{UNTRAINED_PRIOR.relative_to(ROOT.parent)}`"
    )


def check_unobserved_steps(task, addon, steps: int = 12) -> dict:
    """step_unobserved == env.step (state, rewards, info); refusals for obs-reading add-ons."""
    a = make_env(task, addon, channel="addon", monitor=False)
    b = make_env(task, addon, channel="addon", monitor=False)
    for env in (a, b):
        env.reset(seed=3)
        for _ in range(2):  # gymnasium's env checker looks at the first two steps
            env.step(1)
    rng = np.random.default_rng(0)
    t_obs = t_unobs = 0.0
    for _ in range(steps):
        act = int(rng.integers(5))
        t0 = time.perf_counter()
        oa, ra, ta, tra, ia = a.step(act)
        t1 = time.perf_counter()
        ob, rb, tb, trb, ib = step_unobserved(b, act)
        t2 = time.perf_counter()
        t_obs += t1 - t0
        t_unobs += t2 - t1
        assert ob is None, "highway step_unobserved should return obs None"
        assert (ra, ta, tra) == (rb, tb, trb) and ia["rq"] == ib["rq"], "unobserved step differs"
        assert ia["rq_features"] == ib["rq_features"]
        if ta or tra:
            break
    np.testing.assert_array_equal(
        a.unwrapped.observation_type.observe(), b.unwrapped.observation_type.observe()
    )
    assert unobserved_steps_problem(b) is None
    # refusals: an expression reading next_obs, a Python add-on
    reads_obs = AddOn(
        "reads_obs",
        Path("reads_obs.yaml"),
        "yaml",
        task.name,
        "",
        lambda *x: 0.0,
        expression="next_obs[0][1]",
    )
    python = AddOn("py", Path("py.py"), "python", task.name, "", lambda *x: 0.0)
    refused = {}
    for ad in (reads_obs, python):
        env = make_env(task, ad, channel="addon", monitor=False)
        env.reset(seed=0)
        refused[ad.name] = unobserved_steps_problem(env)
        assert refused[ad.name] is not None
        settings = PlanSettings(iterations=1, horizon=2, rollout_observations=False)
        planner = ResidualMENTS(_Uniform(), 5, settings)
        try:
            planner.search(env, env.unwrapped.observation_type.observe())
            raise AssertionError("the planner should refuse rollout_observations=False here")
        except RQError:
            pass
    return {
        "steps_checked": steps,
        "step_ms": 1e3 * t_obs / steps,
        "unobserved_step_ms": 1e3 * t_unobs / steps,
        "refused": refused,
    }


class _Uniform:
    discrete = True

    def log_prob_all(self, obs):
        return np.full((len(obs), 5), -np.log(5.0))


def measure(
    task, addon, prior, iterations: int, horizon: int, decisions: int, seed: int, workers: int = 1
) -> dict:
    """Run the four variants (five with ``workers`` > 1) at ``decisions`` states of one episode."""
    gamma = float(getattr(prior.model, "gamma", 0.99))
    real = make_env(task, addon, channel="addon", monitor=False)
    sim = make_env(task, addon, channel="addon", monitor=False)
    sim.reset(seed=seed)
    obs, _ = real.reset(seed=seed)
    for _ in range(2):  # past gymnasium's env checker (it checks the first two steps normally)
        obs, *_ = real.step(1)
    stats = {name: SearchStats() for name, _, _ in VARIANTS}
    cpu = dict.fromkeys(stats, 0.0)
    parallel, par_name = None, f"root-parallel x{workers}, no rollout obs"
    if workers > 1:

        def make_sim():
            env = make_env(task, addon, channel="addon", monitor=False)
            env.reset(seed=seed)
            return env

        settings = PlanSettings(
            iterations=iterations,
            horizon=horizon,
            gamma=gamma,
            rollout_observations=False,
            workers=workers,
        )
        parallel = RootParallelPlanner(prior, 5, settings, make_sim)
        parallel.reset([seed])  # decision d is seeded [seed, d]
        stats[par_name] = SearchStats()
    for d in range(decisions):
        roots = {}
        for k in range(len(VARIANTS)):  # a rotating order: load changes hit every variant alike
            name, strategy, observe = VARIANTS[(k + d) % len(VARIANTS)]
            settings = PlanSettings(
                iterations=iterations,
                horizon=horizon,
                gamma=gamma,
                strategy=strategy,
                rollout_observations=observe,
            )
            planner = ResidualMENTS(prior, 5, settings, rng=np.random.default_rng([seed, d]))
            t0, c0 = time.perf_counter(), time.process_time()
            if strategy == "replay":  # deep copies of the real env, as highway-env's MCTS does
                root = planner.search(real, obs)
            else:
                root = planner.search(sim, obs, state=snapshot(real))
            action = int(np.argmax(planner.root_scores(root)))
            planner.stats.total_time = time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
            stats[name].add(planner.stats)
            roots[name] = (root.q.copy(), root.n.copy(), action)
            print(
                f"  it={iterations} decision {d}: {name:26s} {planner.stats.total_time:6.2f} s, "
                f"{planner.stats.env_steps} env steps",
                flush=True,
            )
        if parallel is not None:  # a different search: timed (wall), not compared
            t0 = time.perf_counter()
            parallel.plan(obs, snapshot(real))
            parallel.stats.total_time = time.perf_counter() - t0
            stats[par_name].add(parallel.stats)
            print(
                f"  it={iterations} decision {d}: {par_name:26s} {parallel.stats.total_time:6.2f} s"
            )
        q0, n0, a0 = roots["snapshot"]
        for name, (q, n, a) in roots.items():
            assert np.array_equal(q, q0) and np.array_equal(n, n0) and a == a0, (
                f"{name}: different tree"
            )
        obs, _, terminated, truncated, _ = real.step(a0)
        if terminated or truncated:
            obs, _ = real.reset(seed=seed + 1000 + d)
            for _ in range(2):
                obs, *_ = real.step(1)
    real.close()
    sim.close()
    out = {"iterations": iterations, "horizon": horizon, "decisions": decisions}
    if parallel is not None:
        parallel.close()
        p = stats[par_name].summary()
        p["speedup_vs_naive_wall"] = stats["naive"].total_time / stats[par_name].total_time
        p["speedup_vs_naive_no_obs_wall"] = (
            stats["naive, no rollout obs"].total_time / stats[par_name].total_time
        )
        p["workers"] = workers
        out["parallel"] = p
    for name, _, _ in VARIANTS:
        s = stats[name].summary()
        s["env_step_seconds"] = stats[name].env_step_time
        s["cpu_seconds"] = cpu[name]
        s["decisions_per_cpu_second"] = decisions / cpu[name]
        out[name] = s
    for key in ("planning_seconds", "cpu_seconds"):
        base = out["naive"][key]
        for name, _, _ in VARIANTS:
            out[name][f"speedup_vs_naive_{key}"] = base / out[name][key]
    # CPU time is the headline: the machine is shared, so wall times move with the load
    for name, _, _ in VARIANTS:
        out[name]["speedup_vs_naive"] = out[name]["speedup_vs_naive_cpu_seconds"]
    out["speedup_same_obs_setting"] = {
        "with rollout obs": out["naive"]["cpu_seconds"] / out["snapshot"]["cpu_seconds"],
        "no rollout obs": out["naive, no rollout obs"]["cpu_seconds"]
        / out["snapshot, no rollout obs"]["cpu_seconds"],
    }
    return out


def run(
    iterations=(50, 150),
    decisions=(4, 2),
    horizon: int = 6,
    seed: int = 0,
    out_md: Path | None = RESULTS / "plan_speed.md",
    heading: str = "#",
    out_json: Path = RUNS / "plan" / "plan_speed.json",
    workers: int = 1,
) -> dict:
    """Measure and write ``out_md`` (None: don't) and ``out_json``; return the results."""
    torch.set_num_threads(1)
    task = get_task(TASK)
    addon = load_addon(str(ADDON), task)
    prior, prior_text = get_prior(task)
    t_start = time.perf_counter()
    check = check_unobserved_steps(task, addon)
    print(f"step_unobserved check passed: {check}", flush=True)
    rows = [
        measure(task, addon, prior, it, horizon, dec, seed, workers)
        for it, dec in zip(iterations, decisions, strict=True)
    ]
    wall = time.perf_counter() - t_start
    result = {
        "task": TASK,
        "vehicles_count": int(task.config["vehicles_count"]),
        "addon": str(ADDON.name),
        "prior": prior_text,
        "seed": seed,
        "check": check,
        "rows": rows,
        "wall_time_s": wall,
        "load_average_at_end": os.getloadavg(),
        "workers": workers,
    }
    atomic_write_json(out_json, result)
    text = report(result, heading)
    if out_md is not None:
        atomic_write_text(out_md, text)
    print(text)
    return result


def report(r: dict, h: str = "#") -> str:
    c = r["check"]
    lines = [
        f"{h} Planner speed: snapshot planner vs naive deep-copy-and-replay planner",
        "",
        f"Generated by `python benchmarks/plan_speed.py` on {time.strftime('%Y-%m-%d %H:%M')}; "
        f"{platform.machine()}, {len(os.sched_getaffinity(0))} CPU cores (load average "
        f"{r.get('load_average_at_end', ['?'])[0]:.2f} at the end), torch 1 thread; "
        f"{'one process' if r.get('workers', 1) == 1 else str(r['workers']) + ' processes for the root-parallel variant, one for the others'}, "
        f"wall {r['wall_time_s']:.0f} s.",
        f"Task `{r['task']}` (highway-fast-v0, {r['vehicles_count']} vehicles, 3 lanes, 5 Hz simulation, "
        f"1 decision/s), add-on `{r['addon']}`, prior: {r['prior']}. Planner: omega' = alpha_hat = 1, "
        "epsilon 1, the prior's gamma, 5 actions. All variants search the same states with the same "
        "seed and build **the same tree** (root Q_R, visit counts and action checked identical), so "
        "only cost differs. Times include taking the real env's snapshot. The variants run in a "
        "rotating order at each state; ratios are of process CPU time (`time.process_time`), which the "
        "other jobs' load does not inflate the way it does wall time (wall-time ratios in the json).",
        "",
        "| iterations | horizon | decisions | planner | decisions/s (wall) | decisions/CPU-s | "
        "env steps/decision | time outside env steps | vs naive (CPU) | vs naive (wall) |",
        "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for row in r["rows"]:
        for name, _, _ in VARIANTS:
            s = row[name]
            lines.append(
                f"| {row['iterations']} | {row['horizon']} | {row['decisions']} | {name} | "
                f"{s['decisions_per_second']:.3f} | {s['decisions_per_cpu_second']:.3f} | "
                f"{s['env_steps_per_decision']:.1f} | {100 * s['outside_env_share']:.1f}% | "
                f"{s['speedup_vs_naive']:.2f}x | {s['speedup_vs_naive_planning_seconds']:.2f}x |"
            )
    lines += ["", "Speed ratio, naive CPU time / snapshot CPU time (target >= 2x):", ""]
    for row in r["rows"]:
        sp = row["speedup_same_obs_setting"]
        steps_ratio = (
            row["naive"]["env_steps_per_decision"] / row["snapshot"]["env_steps_per_decision"]
        )
        best = row["snapshot, no rollout obs"]["speedup_vs_naive"]
        lines.append(
            f"- {row['iterations']} iterations, horizon {row['horizon']}: **{sp['with rollout obs']:.2f}x** "
            f"(both building every observation), {sp['no rollout obs']:.2f}x (both skipping rollout "
            f"observations); the snapshot planner without rollout observations vs the plain naive "
            f"planner (highway-env's MCTS design): **{best:.2f}x**. Env steps ratio {steps_ratio:.2f}."
        )
    lines += [
        "",
        f"Unobserved steps: a highway-fast step takes {c['step_ms']:.1f} ms with its observation and "
        f"{c['unobserved_step_ms']:.1f} ms without ({c['steps_checked']} random steps; identical rewards, "
        "features, terminations and final observation, checked). Refused, with the reason, for add-ons "
        f"that may read observations: {'; '.join(c['refused'].values())}.",
        "",
        "Why the ratio is bounded: with rollouts to depth H, a naive iteration costs about H env "
        "steps whatever the tree (replay d + expansion 1 + rollout H - d - 1), a snapshot iteration "
        "H - d (restore and snapshot are ~0.5 ms each, a step ~15-20 ms). So naive/snapshot is about "
        "H / (H - d) for the mean selection depth d, 1.2x-1.5x at d = 1-2; 2x needs d >= 3, a tree "
        "deeper than 150 iterations with 5 actions grows. The planner's own overhead is small here: "
        "the share of planning time outside env steps is the target figure (<= 20%).",
        "",
    ]
    par_rows = [row for row in r["rows"] if "parallel" in row]
    if par_rows:
        lines += [
            f"Root parallelization (`rq plan --workers {par_rows[0]['parallel']['workers']}`: the "
            "iterations split over processes, their roots merged by visit counts; a different, "
            "shallower search), wall time per decision vs the naive planner at the same states:",
            "",
        ]
        for row in par_rows:
            p = row["parallel"]
            lines.append(
                f"- {row['iterations']} iterations, horizon {row['horizon']}: "
                f"{p['decisions_per_second']:.3f} decisions/s, **{p['speedup_vs_naive_wall']:.2f}x** the "
                f"naive planner's wall time ({p['speedup_vs_naive_no_obs_wall']:.2f}x the naive planner "
                "without rollout observations)."
            )
    else:
        lines.append(
            "Root parallelization (`rq plan --workers K`) was not measured in this run (`--workers 2` "
            "adds it; it needs free cores)."
        )
    lines += [
        "",
        "Reproduce: `.venv/bin/python benchmarks/plan_speed.py "
        f"--iterations {','.join(str(x['iterations']) for x in r['rows'])} "
        f"--decisions {','.join(str(x['decisions']) for x in r['rows'])} --horizon {r['rows'][0]['horizon']}"
        + (f" --workers {r['workers']}" if r.get("workers", 1) > 1 else "")
        + "`",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", default="50,150", help="comma-separated iteration counts")
    ap.add_argument(
        "--decisions", default="4,2", help="measured decisions for each iteration count"
    )
    ap.add_argument("--horizon", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1, help="> 1 adds the root-parallel variant")
    args = ap.parse_args()
    its = [int(x) for x in args.iterations.split(",")]
    decs = [int(x) for x in args.decisions.split(",")]
    if len(decs) == 1:
        decs = decs * len(its)
    run(its, decs, args.horizon, args.seed, workers=args.workers)


if __name__ == "__main__":
    main()
