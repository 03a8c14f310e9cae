"""``rq sweep``: residual Q-learning at several omega' and seeds, the basic-vs-add-on front.

One residual run per (omega', seed), all evaluated on the same episodes (``EVAL_SEED + i``,
deterministic), plus the prior and (optionally) RL full on ``r + r_R`` per seed as reference
points. omega' values are numbers, ``prior`` (the prior's own temperature) or multiples of the
``auto`` value: ``0.1x, 0.3x, 1x, 3x, 10x`` (:func:`rqcli.omega.resolve_omega_prime`). alpha_hat
is one value for every point (default: ``residual.yml``; ``omega`` for discrete priors without
an entropy temperature, as ``rq customize``), or ``omega``: alpha_hat = omega' at each point
(the pairing for which a zero add-on returns the prior exactly, docs/method.md).

The units are the same as ``rq compare``'s (:mod:`rqcli.comparison.execute`): they run on any
execution backend (:mod:`rqcli.backends`: local processes or Ray), each writes
``<out>/runs/<unit>/eval.json`` with its fingerprints, and a rerun reuses finished units.
Writes ``front.json``, ``front.md`` and ``front.png`` (:mod:`rqcli.sweep_report`).
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from rqcli.backends import GridStatus, Job, get_backend
from rqcli.checks import check_unique, split_list
from rqcli.comparison.execute import UnitSpec, prime, run_unit
from rqcli.comparison.inputs import load_inputs, out_dir
from rqcli.comparison.progress import Reporter
from rqcli.comparison.units import Unit, mismatch_message, read_json, same
from rqcli.config import resolve_hyperparams
from rqcli.errors import RQError
from rqcli.evaluation import EVAL_SEED
from rqcli.io_utils import atomic_write_json, atomic_write_text, json_ready
from rqcli.omega import parse_alpha_hat, resolve_omega_prime
from rqcli.sources import resolve_source
from rqcli.sweep_report import build_front, front_markdown, front_plot
from rqcli.zipdata import file_hash

DEFAULT_GRID = ("0.1x", "0.3x", "1x", "3x", "10x")


def parse_grid(values: Iterable[str | float]) -> list[str | float]:
    """``"0.1x,1x,0.05,prior"`` (or a list) -> entries; each a number, ``Nx`` or ``prior``."""
    items = split_list(values, "--omega-prime") if isinstance(values, str) else list(values)
    out: list[str | float] = []
    for item in items:
        if item in ("", None):
            raise RQError("--omega-prime has an empty item; separate values by single commas")
        if isinstance(item, int | float) and not isinstance(item, bool):
            out.append(float(item))
        elif item == "prior" or re.fullmatch(r"[0-9.eE+-]+x", str(item)):
            out.append(str(item))
        else:
            try:
                out.append(float(item))
            except ValueError:
                raise RQError(
                    f"--omega-prime entries are numbers, multiples of auto (0.3x) or 'prior'; got {item!r}"
                ) from None
    if not out:
        raise RQError("--omega-prime needs at least one value (e.g. 0.1x,1x,10x)")
    check_unique(out, "--omega-prime")
    return out


def resolve_grid(grid, prior, task, addon, alpha_hat) -> list[dict[str, Any]]:
    """Each grid entry -> ``{"label", "omega_prime", "alpha_hat"}``, sorted by omega'."""
    auto = None
    points = []
    for entry in grid:
        if isinstance(entry, str) and entry.endswith("x"):
            if auto is None:  # what rq customize's auto picks with this alpha_hat
                auto = resolve_omega_prime("auto", prior, task, addon, alpha_hat).omega_prime
            w, label = float(entry[:-1]) * auto, entry
        elif entry == "prior":
            w, label = resolve_omega_prime("prior", prior, task, addon, 1.0).omega_prime, "prior"
        else:
            w, label = float(entry), None
        if not math.isfinite(w) or w <= 0:
            raise RQError(f"omega' must be a finite number > 0; {entry!r} gives {w}")
        a = w if alpha_hat == "omega" else alpha_hat
        points.append({"label": label, "omega_prime": float(f"{w:.6g}"), "alpha_hat": a})
    points.sort(key=lambda p: p["omega_prime"])
    if len({p["omega_prime"] for p in points}) != len(points):
        raise RQError("the --omega-prime values resolve to repeated omega'; give distinct values")
    return points, auto


def sweep(
    prior: str | Path,
    addon: str | Path | None = None,
    task: str | None = None,
    omega_primes: Iterable[str | float] | str = DEFAULT_GRID,
    alpha_hat: float | str | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    timesteps: int | None = None,
    episodes: int = 200,
    out: str | Path = "runs/sweep",
    hp: list[str] | dict | None = None,
    prior_temperature: float | None = None,
    full: bool = True,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    progress=None,
    plots: bool = True,
) -> dict[str, Any]:
    """Train and evaluate the grid; write front.json / front.md / front.png into ``out``."""
    from rqcli.comparison.inputs import check_inputs

    methods = ["prior", "residual", *(["full"] if full else [])]
    _, seeds, episodes, _, timesteps = check_inputs(methods, seeds, episodes, 1, timesteps, None)
    prior = resolve_source(prior).zip  # a run directory: its best model
    if task is None:
        from rqcli.inputs import infer_task

        task = infer_task(Path(prior), addon, None)
    inp = load_inputs(task, prior, addon, prior_temperature, methods)
    discrete = inp.prior.discrete
    default_a = resolve_hyperparams("residual", inp.task.name).get("alpha_hat", 1.0)
    if alpha_hat is None and discrete and inp.prior.entropy_temperature() is None:
        alpha_hat = "omega"  # the default knob for priors without a temperature (customize's)
    a = (
        "omega"
        if alpha_hat == "omega"
        else parse_alpha_hat(default_a if alpha_hat is None else alpha_hat, discrete)
    )
    points, auto = resolve_grid(parse_grid(omega_primes), inp.prior, inp.task, inp.addon, a)
    runner = get_backend(backend, workers, address)
    out = out_dir(out, "sweep")
    jobs, done, units = _plan(
        inp, points, seeds, timesteps, episodes, hp, prior_temperature, full, out
    )
    records = dict(done)
    if jobs:
        runner.start()  # an unreachable cluster fails here, before any progress is shown
    reporter = Reporter(progress, total=len(jobs), skipped=len(done), per_unit=runner.parallel)
    status = GridStatus(
        out / "status.json",
        runner.describe(),
        [(j.key, j.label) for j in jobs],
        [(k, k) for k in done],
    )
    outcome = "failed"
    try:
        if jobs:
            prime(jobs[0].spec, inp.task, inp.prior, inp.addon)  # in process: no second load

        def on_event(event) -> None:
            status(event)
            reporter.event(event, status.units[event.key]["label"])

        for job, record in runner.run(jobs, on_event):
            records[job.key] = record
            reporter.advance(f"{job.label} done")
        outcome = "finished"
    finally:
        status.finish(outcome)
        reporter.close()
        runner.close()
    return _report(inp, points, auto, units, records, seeds, timesteps, episodes, out, plots)


def _plan(inp, points, seeds, timesteps, episodes, hp, prior_temperature, full, out: Path):
    """The units of the grid: (finished key -> record, jobs to run, key -> (kind, point, seed))."""
    prior_sha, addon_sha = file_hash(inp.prior_path), file_hash(inp.addon.path)
    eval_fp = {
        "task": inp.task.name,
        "addon_sha256": addon_sha,
        "episodes": episodes,
        "eval_seed": EVAL_SEED,
        "deterministic": True,
    }
    cells: list[tuple[str, str, dict | None, int | None]] = [("prior", "prior", None, None)]
    for i, p in enumerate(points):
        cells += [(f"residual_w{i}_s{s}", "residual", p, s) for s in seeds]
    if full:
        cells += [(f"full_s{s}", "full", None, s) for s in seeds]
    jobs, done, units = [], {}, {}
    for key, method, point, seed in cells:
        run_dir = out / "runs" / key
        train_kw = None
        if method != "prior":
            train_kw = {"timesteps": timesteps, "hp": hp, "prior_temperature": prior_temperature}
            if point is not None:
                train_kw.update(omega_prime=point["omega_prime"], alpha_hat=point["alpha_hat"])
        train_fp = (
            None
            if train_kw is None
            else json_ready(
                {
                    "task": inp.task.name,
                    "prior_sha256": prior_sha,
                    "addon_sha256": addon_sha,
                    "method": method,
                    "seed": seed,
                    **train_kw,
                }
            )
        )
        fp = {**eval_fp, "prior_sha256": prior_sha} if method == "prior" else eval_fp
        units[key] = (method, point, seed)
        record = read_json(run_dir / "eval.json")
        if record is not None:
            if train_fp is not None and not same(record.get("train_fingerprint"), train_fp):
                unit = Unit(method, seed, run_dir)
                raise RQError(
                    mismatch_message(unit, record.get("train_fingerprint") or {}, train_fp, out)
                )
            if same(record.get("eval_fingerprint"), fp):
                done[key] = record
                continue
        label = (
            "prior"
            if method == "prior"
            else f"{method} seed {seed}"
            if point is None
            else (f"omega' {point['omega_prime']:.3g} seed {seed}")
        )
        kw = {k: v for k, v in (train_kw or {}).items() if k != "prior_temperature"}
        spec = UnitSpec(
            method=method,
            seed=seed,
            name=label,
            task=inp.task.name,
            prior_path=str(inp.prior_path),
            prior_sha256=prior_sha,
            prior_temperature=prior_temperature,
            addon_path=str(inp.addon.path),
            addon_sha256=addon_sha,
            episodes=episodes,
            train_kw=kw,
            train_fp=train_fp,
            eval_fp=fp,
            mcts=None,
            out=str(out),
            command=tuple(sys.argv),
        )
        jobs.append(
            Job(
                key=key,
                label=label,
                fn=run_unit,
                spec=spec,
                run_dir=run_dir,
                inputs=((str(inp.prior_path), prior_sha), (str(inp.addon.path), addon_sha)),
                resume_files=method != "prior" and (run_dir / "model.zip").exists(),
            )
        )
    return jobs, done, units


def _report(inp, points, auto, units, records, seeds, timesteps, episodes, out: Path, plots: bool):
    sweep_points, full, prior = [], [], None
    for key, (method, point, seed) in units.items():
        record = records.get(key)
        if record is None:
            continue
        if method == "prior":
            prior = record["summary"]
        elif method == "full":
            full.append(record["summary"])
        else:
            sweep_points.append({**point, "seed": seed, "summary": record["summary"]})
    front = build_front(sweep_points, prior, full)
    front.update(
        task=inp.task.name,
        prior=front.get("prior"),
        prior_path=str(inp.prior_path),
        addon=str(inp.addon.path),
        auto_omega_prime=auto,
        seeds=list(seeds),
        timesteps=timesteps,
        episodes=episodes,
        eval_seed=EVAL_SEED,
    )
    title = f"omega' sweep: {inp.task.name}, add-on {inp.addon.name}"
    lines = [
        f"- prior: `{inp.prior_path}`; add-on: `{inp.addon.path}` ({inp.addon.describe()})",
        f"- residual Q-learning, {timesteps or 'the default number of'} env steps per run, seeds "
        f"{', '.join(map(str, seeds))}; auto omega' = {auto if auto is not None else '-'}",
        f"- evaluation: {episodes} deterministic episodes, episode i seeded {EVAL_SEED} + i, the "
        "same for every point",
    ]
    atomic_write_text(out / "front.md", front_markdown(front, title, lines))
    files = {"front.md": str(out / "front.md"), "front.json": str(out / "front.json")}
    if plots and front["points"]:
        files["front.png"] = str(front_plot(front, out / "front.png", title))
    front["files"] = files
    atomic_write_json(out / "front.json", json_ready(front))
    return front
