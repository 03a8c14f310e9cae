"""``compare()``: check the inputs, load the task, prior and add-on once, run every unit, report.

The units (:mod:`rqcli.comparison.units`: the prior, each trained method at each seed, the
planner) are independent: each becomes a :class:`rqcli.backends.Job` running
:func:`rqcli.comparison.execute.run_unit` on a backend (``local``: in this process, or a
process pool; ``ray``: a Ray cluster; ``docs/scaling.md``). Results come back in any order;
after every one ``results.json`` and ``results.md`` are rewritten, and ``status.json`` holds
the state of every unit (queued / running on node N / retrying / done / failed), so an
interrupted comparison keeps what it finished and a rerun skips it (same fingerprints).

Every policy is scored on the same episodes: :func:`rqcli.evaluation.evaluate` with
``seed=EVAL_SEED`` (episode ``i`` reset with ``EVAL_SEED + i``, deterministic actions); the
planner plays the first of those episodes.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rqcli.backends import Backend, GridStatus, Job, get_backend
from rqcli.checks import check_count
from rqcli.comparison.execute import UnitSpec, prime, run_unit
from rqcli.comparison.inputs import (
    Inputs,
    check_inputs,
    check_mcts_keys,
    check_out,
    load_inputs,
    mcts_settings,
    out_dir,
)
from rqcli.comparison.methods import DEFAULT_METHODS, EVAL_SEED
from rqcli.comparison.progress import Reporter
from rqcli.comparison.report import build_results, write_plots, write_tables
from rqcli.comparison.units import Fingerprints, Unit, make_fingerprints, make_units, split_finished
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json
from rqcli.omega import parse_alpha_hat, parse_omega_prime

if TYPE_CHECKING:
    from rqcli.addons import AddOn
    from rqcli.priors import PriorPolicy
    from rqcli.tasks import Task


@dataclass(frozen=True)
class _Comparison:
    """What every unit of one comparison shares: the loaded objects and the settings."""

    task: Task
    prior_path: Path
    prior: PriorPolicy  # loaded once, its temperature included
    addon: AddOn  # loaded once
    episodes: int
    out: Path
    train_kw: Mapping[str, Any]  # customize()'s timesteps, hp, omega', alpha_hat, checkpoint_every
    mcts: Mapping[str, Any] | None  # the planner's settings (results.json; execute.plan_settings)
    fingerprints: Fingerprints


# ---- compare -------------------------------------------------------------------------------
def compare(
    task,
    prior: str | os.PathLike,
    addon: str | os.PathLike | None,
    methods: Iterable[str] = DEFAULT_METHODS,
    timesteps: int | None = None,
    seeds: Iterable[int] = (0, 1, 2),
    episodes: int = 200,
    out: str | os.PathLike = "compare",
    hp: list[str] | dict | None = None,
    omega_prime: float | str | None = None,
    alpha_hat: float | str | None = None,
    prior_temperature: float | None = None,
    mcts_kwargs: Mapping[str, Any] | None = None,
    mcts_episodes: int = 20,
    progress=None,
    plots: bool = True,
    checkpoint_every: int | None = None,
    backend: str | Backend = "local",
    workers: int | None = None,
    address: str | None = None,
    curve_points: int = 10,
    curve_episodes: int = 10,
) -> dict[str, Any]:
    """Train (where needed) and evaluate ``methods`` x ``seeds``; write the report to ``out``.

    ``curve_points``: every trained run is also evaluated (deterministic, episodes
    ``EVAL_SEED + i`` for i < ``curve_episodes``) at that many evenly spaced points of its
    budget; ``curves.png`` plots those evaluations (0: no evaluations, the training episodes).

    ``task``: a task name or Task (required: a comparison is about one task). ``addon``: the
    add-on file (None: the task's default add-on). ``timesteps``: env steps per trained run
    (None: the prior run's budget, as ``rq customize``). ``hp``, ``omega_prime``,
    ``alpha_hat``, ``prior_temperature``: passed to every trained method alike.
    ``mcts_kwargs``: the planner's settings (``iterations`` 50, ``horizon`` 6, ``epsilon``
    1.0, ``max_steps``, ``gamma``, ``naive``, ``workers``, ``omega_prime``/``alpha_hat``
    (default: the residual ones), ...); ``mcts_episodes``: the planner plays
    ``min(episodes, mcts_episodes)``.
    ``progress``: None, True (a rich bar of its own), a ``rich.progress.Progress`` (one task is
    added to it; started and stopped here if it is not running) or ``callable(done, total,
    description)``. ``plots=False`` skips the PNGs. ``checkpoint_every``: trained runs save a
    checkpoint (model + replay buffer) every N steps, and a run interrupted after one continues
    from it when the same comparison is run again (without: it starts over).
    ``backend``: where the units run: ``"local"`` (``workers`` processes on this machine;
    default 1 = one after another in this process), ``"ray"`` (Ray tasks on the cluster at
    ``address``, ``HOST:PORT`` or ``auto``; None: a local Ray with ``workers`` CPUs) or a
    :class:`rqcli.backends.Backend`. Every backend gives the same results for the same seeds.

    Returns the ``results.json`` dict (plus ``"files"``: the paths written).
    """
    methods, seeds, episodes, mcts_episodes, timesteps = check_inputs(
        methods, seeds, episodes, mcts_episodes, timesteps, checkpoint_every
    )
    runner = get_backend(backend, workers, address)  # a missing Ray fails here, before loading
    inputs = load_inputs(task, prior, addon, prior_temperature, methods)
    check_mcts_keys(mcts_kwargs)
    # refused here, not in every unit: the settings every trained method shares
    if omega_prime is not None:
        parse_omega_prime(omega_prime)
    if alpha_hat is not None:
        parse_alpha_hat(alpha_hat, inputs.prior.discrete)
    mcts = None
    if "mcts" in methods:
        n_plan = min(episodes, mcts_episodes)
        mcts = mcts_settings(inputs, mcts_kwargs, hp, omega_prime, alpha_hat, n_plan)[0]
    train_settings = dict(
        timesteps=timesteps,
        hp=hp,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        prior_temperature=prior_temperature,
    )
    if check_count(curve_points, "curve_points", minimum=0):
        train_settings.update(
            eval_points=curve_points,
            eval_curve_episodes=check_count(curve_episodes, "curve_episodes"),
        )
    cmp = _comparison(inputs, episodes, check_out(out), train_settings, checkpoint_every, mcts)
    settings = _settings_record(cmp, methods, seeds, train_settings)
    units = make_units(methods, seeds, cmp.out / "runs")
    done, todo = split_finished(units, cmp.fingerprints, cmp.out)
    jobs = [_job(unit, cmp) for unit in todo]
    if runner.parallel or not runner.shared_storage:
        _check_task_by_name(cmp.task)
    elif jobs:
        prime(jobs[0].spec, cmp.task, cmp.prior, cmp.addon)  # in process: no second load
    return _run_all(cmp, methods, settings, units, done, jobs, runner, progress, plots)


def _comparison(
    inputs: Inputs,
    episodes: int,
    out: Path,
    train_settings: Mapping[str, Any],
    checkpoint_every: int | None,
    mcts: Mapping[str, Any] | None,
) -> _Comparison:
    """The shared context; the prior and add-on files are hashed once for the fingerprints."""
    from rqcli.serialization import file_hash

    prior_sha, addon_sha = file_hash(inputs.prior_path), file_hash(inputs.addon.path)
    # the prior object carries its temperature: customize() is not given it again
    train_kw = {k: v for k, v in train_settings.items() if k != "prior_temperature"}
    return _Comparison(
        task=inputs.task,
        prior_path=inputs.prior_path,
        prior=inputs.prior,
        addon=inputs.addon,
        episodes=episodes,
        out=out,
        train_kw={**train_kw, "checkpoint_every": checkpoint_every},
        mcts=mcts,
        fingerprints=make_fingerprints(
            inputs.task.name, prior_sha, addon_sha, train_settings, episodes, mcts
        ),
    )


def _settings_record(
    cmp: _Comparison, methods: list[str], seeds: list[int], train_settings: Mapping[str, Any]
) -> dict[str, Any]:
    """results.json's ``settings``: what was compared, on what, with which settings."""
    return {
        "task": cmp.task.name,
        "env_id": cmp.task.env_id,
        "prior": str(cmp.prior_path),
        "prior_sha256": cmp.fingerprints.prior_sha256,
        "prior_algo": cmp.prior.algo,
        "addon": str(cmp.addon.path),
        "addon_definition": cmp.addon.describe(),
        "methods": methods,
        "seeds": seeds,
        "timesteps": train_settings["timesteps"],
        "episodes": cmp.episodes,
        "eval_seed": EVAL_SEED,
        "hp": train_settings["hp"],
        "omega_prime": train_settings["omega_prime"],
        "alpha_hat": train_settings["alpha_hat"],
        "prior_temperature": train_settings["prior_temperature"],
        "mcts": cmp.mcts,
    }


def _job(unit: Unit, cmp: _Comparison) -> Job:
    """``unit`` as a backend job: a :class:`UnitSpec` of plain data and :func:`run_unit`."""
    train_fp, eval_fp = cmp.fingerprints.of(unit)
    prior, addon = str(cmp.prior_path), str(cmp.addon.path)
    addon_sha = cmp.fingerprints.eval_base["addon_sha256"]
    spec = UnitSpec(
        method=unit.method,
        seed=unit.seed,
        name=unit.name,
        task=cmp.task.name,
        prior_path=prior,
        prior_sha256=cmp.fingerprints.prior_sha256,
        prior_temperature=cmp.fingerprints.prior_temperature,
        addon_path=addon,
        addon_sha256=addon_sha,
        episodes=cmp.episodes,
        train_kw=dict(cmp.train_kw),
        train_fp=train_fp,
        eval_fp=eval_fp,
        mcts=dict(cmp.mcts) if unit.method == "mcts" and cmp.mcts is not None else None,
        out=str(cmp.out),
        command=tuple(sys.argv),
    )
    return Job(
        key=unit.dir.name,
        label=unit.name,
        fn=run_unit,
        spec=spec,
        run_dir=unit.dir,
        inputs=((prior, cmp.fingerprints.prior_sha256), (addon, addon_sha)),
        resume_files=unit.trained and (unit.dir / "model.zip").exists(),
    )


def _check_task_by_name(task: Task) -> None:
    """Workers rebuild the task from its name: a Task object must be the one that name gives."""
    from rqcli.tasks import TASKS

    if TASKS.get(task.name) is task or (task.family == "generic" and task.name == task.env_id):
        return
    raise RQError(
        f"task '{task.name}' is a Task object that workers cannot rebuild by name; register it "
        "in rqcli.tasks.TASKS or use the local backend with one worker"
    )


def _run_all(
    cmp: _Comparison,
    methods: list[str],
    settings: dict[str, Any],
    units: list[Unit],
    done: dict[Unit, dict],
    jobs: list[Job],
    runner: Backend,
    progress,
    plots: bool,
) -> dict[str, Any]:
    """Run the ``jobs`` on ``runner`` (tables rewritten after each result), then the report."""
    by_key = {unit.dir.name: unit for unit in units}
    earlier = [(u.dir.name, u.name) for u in units if u in done]
    reporter = status = None
    outcome = "failed"
    try:
        if jobs:
            runner.start()  # before anything is written: a cluster that is not there fails first
        out_dir(cmp.out)
        reporter = Reporter(progress, total=len(jobs), skipped=len(done), per_unit=runner.parallel)
        status = GridStatus(
            cmp.out / "status.json",
            runner.describe(),
            [(j.key, j.label) for j in jobs],
            earlier,
        )

        def on_event(event) -> None:
            status(event)
            reporter.event(event, status.units[event.key]["label"])

        with contextlib.closing(runner.run(jobs, on_event)) as finished:  # closed: workers stop
            for job, record in finished:
                unit = by_key[job.key]
                done[unit] = record
                reporter.advance(f"{unit.name} done")
                partial = build_results(cmp.task, methods, settings, units, done, iqm=False)
                write_tables(partial, cmp.out)
        reporter.update("writing the report")
        results = build_results(cmp.task, methods, settings, units, done, iqm=True)
        files = write_tables(results, cmp.out)
        if plots:
            files.update(write_plots(results, units, done, cmp.out))
        results["files"] = files
        atomic_write_json(cmp.out / "results.json", results)
        outcome = "finished"
        reporter.update("done")
    except KeyboardInterrupt:
        outcome = "interrupted"
        raise
    finally:
        if status is not None:
            status.finish(outcome)
        if reporter is not None:
            reporter.close()
        runner.close()
    return results
