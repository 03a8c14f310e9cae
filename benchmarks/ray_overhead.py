"""What Ray costs ``rq compare``: launch latency, result transfer, a tiny comparison; and the
projected wall time of the paper's Tables 6-7 on N nodes. Writes benchmarks/results/ray_overhead.md.

    taskset -c 0 .venv/bin/python benchmarks/ray_overhead.py [--latency-tasks 50] [--reps 5]

On a local one-node Ray (``ray.init(num_cpus=1)``, the driver and every worker pinned to the
same core by ``taskset``):

- launch latency: ``ray.get(f.remote())`` of a task that does nothing, one at a time (median,
  90th percentile), and the same 50 tasks submitted at once (wall / 50);
- result transfer: a task returning a run directory of 1, 10 and 50 MB as bytes (the
  ``shared_storage=False`` default of the Ray backend), minus the empty task's latency, plus
  the driver's atomic install of the files (:func:`rqcli.backends.files.install_files`);
- the tests' tiny comparison (CartPole, a 300-step soft-DQN prior, prior/residual/greedy,
  seeds 0 and 1, 300 steps, 5 episodes): the local backend in this process, then Ray cold
  (new workers import torch and rq) and warm (the same workers again).

The projection (``PAPER_UNITS``: per-step costs measured in benchmarks/results/*.md, each
row naming its file) schedules the protocol's units longest first onto ``2 N`` slots (a node
= this machine: 2 cores, one unit per core) and adds the measured per-unit overheads.
"""

from __future__ import annotations

import argparse
import heapq
import json
import logging
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import ray
from common import RESULTS, ROOT, RUNS

SIZES_MB = (1, 10, 50)
SEEDS = 3  # seeds per trained method (reproduce-cartpole.md's protocol; assumed for every task)
SLOTS_PER_NODE = 2

# per-step training cost (ms) at the paper's budget (steps): (task, unit, steps, ms, source)
# Table 6 tasks: RL prior -> residual, greedy, full; GAIL prior -> residual, greedy.
# Table 7 tasks: RL prior -> residual, greedy, full. "=" marks a cost assumed, not measured.
HWY = 37.0 - 20.0  # highway (30 vehicles) vs highway-fast step, ms (README, "Choices for highway")
PAPER_UNITS = [
    ("cartpole", "RL residual", 100_000, 1.737, "reproduce-cartpole.md (199, 160, 162 s)"),
    ("cartpole", "RL greedy", 100_000, 1.823, "reproduce-cartpole.md (232, 157, 158 s)"),
    ("cartpole", "RL full", 100_000, 1.570, "reproduce-cartpole.md (189, 139, 143 s)"),
    ("cartpole", "IL residual", 100_000, 1.627, "reproduce-cartpole.md (165, 161, 162 s)"),
    ("cartpole", "IL greedy", 100_000, 1.657, "reproduce-cartpole.md (182, 156, 159 s)"),
    ("mountaincar", "RL residual", 100_000, 6.12, "reproduce-mountaincar.md (612 s)"),
    ("mountaincar", "RL greedy", 100_000, 6.54, "reproduce-mountaincar.md (654 s)"),
    ("mountaincar", "RL full", 100_000, 6.45, "reproduce-mountaincar.md (645 s)"),
    ("mountaincar", "IL residual", 100_000, 6.04, "reproduce-mountaincar.md (604 s)"),
    ("mountaincar", "IL greedy", 100_000, 5.69, "reproduce-mountaincar.md (569 s)"),
    *[
        ("highway", m, 500_000, 22.86 + HWY, "reproduce-highway-fast.md (1143 s / 5e4) + 17 ms")
        for m in ("RL residual", "RL greedy =", "RL full =", "IL residual =", "IL greedy =")
    ],
    *[
        ("parking", m, 800_000, 28.79, "reproduce-parking.md (2303 s / 8e4)")
        for m in ("RL residual", "RL greedy =", "RL full =", "IL residual =", "IL greedy =")
    ],
    ("hopper", "RL residual", 1_000_000, 23.94, "reproduce-hopper.md (2394 s / 1e5)"),
    ("hopper", "RL greedy", 1_000_000, 26.99, "reproduce-hopper.md (2699 s / 1e5)"),
    ("hopper", "RL full", 1_000_000, 19.39, "reproduce-hopper.md (1939 s / 1e5)"),
    *[
        (task, f"RL {m} =", steps, ms, "= hopper's (not run; a lower bound)")
        for task, steps in (("ant", 1_000_000), ("humanoid", 2_000_000))
        for m, ms in (("residual", 23.94), ("greedy", 26.99), ("full", 19.39))
    ],
]
# the priors the units start from (trained once, not per seed): (task, prior, steps, ms, source)
PAPER_PRIORS = [
    ("cartpole", "soft-DQN", 100_000, 5.993, "priors.md (599.3 s)"),
    ("cartpole", "GAIL", 100_000, 3.53, "priors.md (353.0 s)"),
    ("mountaincar", "SAC", 100_000, 9.262, "priors.md (926.2 s)"),
    ("mountaincar", "GAIL", 100_000, 5.467, "priors.md (546.67 s)"),
    ("highway", "soft-DQN", 500_000, 24.70 + HWY, "priors.md (2469.9 s / 1e5, fast) + 17 ms"),
    ("highway", "GAIL =", 500_000, 24.70 + HWY, "= the soft-DQN prior's"),
    ("parking", "SAC", 800_000, 19.72, "priors.md (1972.0 s / 1e5)"),
    ("parking", "GAIL =", 800_000, 19.72, "= the SAC prior's"),
    ("hopper", "SAC", 1_000_000, 14.26, "priors.md (1426.2 s / 1e5)"),
    ("ant", "SAC =", 1_000_000, 14.26, "= hopper's"),
    ("humanoid", "SAC =", 2_000_000, 14.26, "= hopper's"),
]
UNIT_MB = 10.0  # a customized SAC run directory without checkpoints (model.zip holds the prior)


@ray.remote(num_cpus=1)
def _noop():
    return None


@ray.remote(num_cpus=1)
def _files(n_bytes: int):
    return {"record": {}, "files": {"model.zip": b"\0" * n_bytes}}


def _median_s(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def measure_scheduling(n_tasks: int, reps: int) -> dict:
    from rqcli.backends.files import install_files

    t = time.perf_counter()
    ray.get(_noop.remote())
    cold = time.perf_counter() - t
    lat = []
    for _ in range(n_tasks):
        t = time.perf_counter()
        ray.get(_noop.remote())
        lat.append(time.perf_counter() - t)
    t = time.perf_counter()
    ray.get([_noop.remote() for _ in range(n_tasks)])
    batch = (time.perf_counter() - t) / n_tasks
    base = statistics.median(lat)
    transfer, install = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for mb in SIZES_MB:
            n = mb * 1_000_000
            ray.get(_files.remote(n))  # warm
            transfer[mb] = _median_s(lambda n=n: ray.get(_files.remote(n)), reps) - base
            files = ray.get(_files.remote(n))["files"]
            install[mb] = _median_s(lambda f=files: install_files(Path(tmp) / "run", f), reps)
    # seconds per MB: least squares through the three sizes
    xs, ys = list(SIZES_MB), [transfer[m] + install[m] for m in SIZES_MB]
    mx, my = statistics.mean(xs), statistics.mean(ys)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sum(
        (x - mx) ** 2 for x in xs
    )
    return {
        "first_task_s": cold,
        "latency_median_s": base,
        "latency_p90_s": sorted(lat)[int(0.9 * len(lat)) - 1],
        "batch_per_task_s": batch,
        "n_tasks": n_tasks,
        "transfer_s": transfer,
        "install_s": install,
        "s_per_mb": slope,
    }


def measure_tiny_comparison(work: Path) -> dict:
    from rqcli.comparison import compare
    from rqcli.training import train_prior

    prior = train_prior(
        "cartpole", "soft-dqn", timesteps=300, out=work / "prior", eval_episodes=0,
        progress=False, hp={"learning_starts": 50},
    ).model_path  # fmt: skip
    kw = dict(
        methods=("prior", "residual", "greedy"), timesteps=300, seeds=(0, 1), episodes=5,
        hp={"learning_starts": 50, "train_freq": 16, "gradient_steps": 4}, plots=False,
    )  # fmt: skip
    addon = ROOT.parent / "rewards" / "cartpole_center.yaml"
    out = {}
    for name, backend in (("local", "local"), ("ray_cold", "ray"), ("ray_warm", "ray")):
        t = time.perf_counter()
        res = compare("cartpole", prior, addon, out=work / name, backend=backend, **kw)
        out[name] = time.perf_counter() - t
        out[f"{name}_summary"] = res["results"]["residual"]["aggregate"]["basic_return"]["mean"]
    run = work / "ray_warm" / "runs" / "residual_0"
    out["run_dir_mb"] = sum(p.stat().st_size for p in run.rglob("*") if p.is_file()) / 1e6
    out["units"] = 5
    return out


def _lpt(durations: list[float], slots: int) -> float:
    """Makespan of longest-processing-time-first list scheduling on ``slots`` machines."""
    loads = [0.0] * slots
    heapq.heapify(loads)
    for d in sorted(durations, reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + d)
    return max(loads)


def project(sched: dict, tiny: dict) -> dict:
    per_unit = (
        sched["latency_median_s"]
        + UNIT_MB * sched["s_per_mb"]
        + max(tiny["ray_warm"] - tiny["local"], 0.0) / tiny["units"]
    )
    units = [
        steps * ms / 1000 + per_unit for _, _, steps, ms, _ in PAPER_UNITS for _ in range(SEEDS)
    ]
    priors = [steps * ms / 1000 + per_unit for _, _, steps, ms, _ in PAPER_PRIORS]
    rl = [p for p, row in zip(priors, PAPER_PRIORS, strict=True) if "GAIL" not in row[1]]
    il = [p for p, row in zip(priors, PAPER_PRIORS, strict=True) if "GAIL" in row[1]]
    rows = {}
    for n in (1, 8, 64):
        slots = SLOTS_PER_NODE * n
        units_only = _lpt(units, slots)
        # priors first (GAIL imitates the RL prior), then the comparison units
        staged = _lpt(rl, slots) + _lpt(il, slots) + units_only
        rows[n] = {"units_h": units_only / 3600, "with_priors_h": staged / 3600}
    return {
        "per_unit_overhead_s": per_unit,
        "units": len(units),
        "unit_cpu_h": sum(units) / 3600,
        "prior_cpu_h": sum(priors) / 3600,
        "longest_unit_h": max(units) / 3600,
        "rows": rows,
    }


def report(sched: dict, tiny: dict, proj: dict, meta: dict) -> str:
    ms = 1000
    lines = [
        "# Ray overhead for `rq compare`, and the paper's protocol on N nodes",
        "",
        f"Generated by `{meta['command']}` on {meta['date']}; {meta['machine']}, one local Ray "
        f"node (`ray.init(num_cpus=1)`, Ray {ray.__version__}), driver and workers pinned to one "
        "core (the other core ran a training job). Raw numbers: `benchmarks/runs/ray_overhead.json`.",
        "",
        "## Scheduling",
        "",
        "| what | time |",
        "|---|---:|",
        f"| first task (starts a worker process) | {sched['first_task_s']:.2f} s |",
        f"| launch latency, empty task, one at a time (median of {sched['n_tasks']}) | "
        f"{sched['latency_median_s'] * ms:.2f} ms |",
        f"| launch latency, 90th percentile | {sched['latency_p90_s'] * ms:.2f} ms |",
        f"| {sched['n_tasks']} empty tasks submitted at once, per task | "
        f"{sched['batch_per_task_s'] * ms:.2f} ms |",
    ]
    for mb in SIZES_MB:
        lines.append(
            f"| a task returning {mb} MB of run-directory bytes: transfer + driver's atomic install "
            f"| {sched['transfer_s'][mb] * ms:.1f} + {sched['install_s'][mb] * ms:.1f} ms |"
        )
    lines += [
        f"| **result transfer + install per MB** (least squares over 1, 10, 50 MB) | "
        f"**{sched['s_per_mb'] * ms:.2f} ms/MB** |",
        "",
        "## The tests' tiny comparison (5 units: CartPole, prior/residual/greedy x seeds 0, 1, "
        "300 steps, 5 episodes)",
        "",
        "| backend | wall time | residual basic return (mean over seeds) |",
        "|---|---:|---:|",
        f"| local (in this process) | {tiny['local']:.1f} s | {tiny['local_summary']:.4f} |",
        f"| Ray, 1 node, cold (new workers import torch + rq) | {tiny['ray_cold']:.1f} s | "
        f"{tiny['ray_cold_summary']:.4f} |",
        f"| Ray, 1 node, warm (the same workers) | {tiny['ray_warm']:.1f} s | "
        f"{tiny['ray_warm_summary']:.4f} |",
        "",
        f"Ray's cost per unit, warm: {(tiny['ray_warm'] - tiny['local']) / tiny['units']:.2f} s "
        f"(loading the prior and add-on in the worker, the board actor, files as bytes); one "
        f"tiny run directory is {tiny['run_dir_mb']:.2f} MB.",
        "",
        "## The paper's Tables 6-7 on N nodes",
        "",
        f"{proj['units']} trained units ({SEEDS} seeds; Table 6: cartpole, mountaincar, highway, "
        "parking x RL residual/greedy/full + GAIL residual/greedy; Table 7: hopper, ant, humanoid "
        f"x RL residual/greedy/full) = **{proj['unit_cpu_h']:.0f} CPU-hours**, plus "
        f"{len(PAPER_PRIORS)} priors = {proj['prior_cpu_h']:.0f} CPU-hours; longest unit "
        f"{proj['longest_unit_h']:.1f} h. A node = this machine (2 cores, one unit per core); "
        f"per-unit overhead added: {proj['per_unit_overhead_s']:.2f} s (launch + {UNIT_MB:.0f} MB "
        "of results + the tiny comparison's warm per-unit cost). Longest first onto 2 N slots.",
        "",
        "| nodes | slots | comparison units (priors given) | priors (RL, then GAIL) + units |",
        "|---:|---:|---:|---:|",
    ]
    for n, row in proj["rows"].items():
        lines.append(
            f"| {n} | {SLOTS_PER_NODE * n} | {row['units_h']:.1f} h | {row['with_priors_h']:.1f} h |"
        )
    lines += ["", "Per-step costs used (ms; `=`: assumed, not measured):", ""]
    lines += [
        f"- {task} {what}: {steps:.0e} steps x {ms_:.2f} ms ({src})"
        for task, what, steps, ms_, src in PAPER_UNITS + PAPER_PRIORS
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--latency-tasks", type=int, default=50)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    t = time.perf_counter()
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    init_s = time.perf_counter() - t
    try:
        sched = {"ray_init_s": init_s, **measure_scheduling(args.latency_tasks, args.reps)}
        with tempfile.TemporaryDirectory() as tmp:
            tiny = measure_tiny_comparison(Path(tmp))
    finally:
        ray.shutdown()
    proj = project(sched, tiny)
    meta = {
        "command": "taskset -c 0 .venv/bin/python benchmarks/ray_overhead.py "
        + " ".join(sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU cores",
    }
    RUNS.mkdir(exist_ok=True)
    raw = {"scheduling": sched, "tiny": tiny, "projection": proj, "meta": meta}
    (RUNS / "ray_overhead.json").write_text(json.dumps(raw, indent=2, default=str) + "\n")
    (RESULTS / "ray_overhead.md").write_text(report(sched, tiny, proj, meta))
    print((RESULTS / "ray_overhead.md").read_text())


if __name__ == "__main__":
    main()
