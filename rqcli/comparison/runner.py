"""``compare()``: check the inputs, load the task, prior and add-on once, run every unit, report.

Each unit (:mod:`rqcli.comparison.units`) is one of:

- a trained method at one seed: one :func:`rqcli.customization.customize` run into
  ``<out>/runs/<method>_<seed>`` (the same budget, ``hp``, omega', alpha_hat and prior for
  every method), then evaluated;
- ``prior``: the prior zip evaluated as it is;
- ``mcts``: residual max-ent MCTS (:func:`rqcli.planning.plan_episodes`, zero-shot,
  discrete actions only) on ``min(episodes, mcts_episodes)`` episodes.

Every policy is scored on the same episodes: :func:`rqcli.evaluation.evaluate` with
``seed=EVAL_SEED`` (episode ``i`` reset with ``EVAL_SEED + i``, deterministic actions); the
planner plays the first of those episodes. After every unit ``results.json`` and
``results.md`` are rewritten, so an interrupted comparison keeps what it finished.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rqcli.comparison.inputs import (
    Inputs,
    check_inputs,
    check_mcts_keys,
    load_inputs,
    mcts_settings,
    out_dir,
)
from rqcli.comparison.methods import DEFAULT_METHODS, EVAL_SEED
from rqcli.comparison.progress import Reporter
from rqcli.comparison.report import build_results, write_plots, write_tables
from rqcli.comparison.units import (
    Fingerprints,
    Unit,
    make_fingerprints,
    make_units,
    mismatch_message,
    read_json,
    same,
    split_finished,
)
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json

if TYPE_CHECKING:
    from rqcli.addons import AddOn
    from rqcli.planning.settings import PlanSettings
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
    mcts: Mapping[str, Any] | None  # the planner's settings as results.json records them
    plan: PlanSettings | None  # the same, as plan_episodes takes them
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
) -> dict[str, Any]:
    """Train (where needed) and evaluate ``methods`` x ``seeds``; write the report to ``out``.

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

    Returns the ``results.json`` dict (plus ``"files"``: the paths written).
    """
    methods, seeds, episodes, mcts_episodes, timesteps = check_inputs(
        methods, seeds, episodes, mcts_episodes, timesteps, checkpoint_every
    )
    inputs = load_inputs(task, prior, addon, prior_temperature, methods)
    check_mcts_keys(mcts_kwargs)
    mcts, plan = None, None
    if "mcts" in methods:
        n_plan = min(episodes, mcts_episodes)
        mcts, plan = mcts_settings(inputs, mcts_kwargs, hp, omega_prime, alpha_hat, n_plan)
    train_settings = dict(
        timesteps=timesteps,
        hp=hp,
        omega_prime=omega_prime,
        alpha_hat=alpha_hat,
        prior_temperature=prior_temperature,
    )
    cmp = _comparison(inputs, episodes, out_dir(out), train_settings, checkpoint_every, mcts, plan)
    settings = _settings_record(cmp, methods, seeds, train_settings)
    units = make_units(methods, seeds, cmp.out / "runs")
    done, todo = split_finished(units, cmp.fingerprints, cmp.out)
    return _run_all(cmp, methods, settings, units, done, todo, progress, plots)


def _comparison(
    inputs: Inputs,
    episodes: int,
    out: Path,
    train_settings: Mapping[str, Any],
    checkpoint_every: int | None,
    mcts: Mapping[str, Any] | None,
    plan: PlanSettings | None,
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
        plan=plan,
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


def _run_all(
    cmp: _Comparison,
    methods: list[str],
    settings: dict[str, Any],
    units: list[Unit],
    done: dict[Unit, dict],
    todo: list[Unit],
    progress,
    plots: bool,
) -> dict[str, Any]:
    """Run the ``todo`` units in order (tables rewritten after each), then the final report."""
    reporter = Reporter(progress, total=len(todo), skipped=len(done))
    try:
        for unit in todo:
            done[unit] = _run_unit(unit, cmp, reporter)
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
        reporter.update("done")
    finally:
        reporter.close()
    return results


# ---- one unit ------------------------------------------------------------------------------
def _run_unit(unit: Unit, cmp: _Comparison, reporter: Reporter) -> dict:
    """Run ``unit`` (train + evaluate, evaluate the prior, or plan); returns its eval.json."""
    train_fp, eval_fp = cmp.fingerprints.of(unit)
    if unit.trained:
        return _run_trained(unit, train_fp, eval_fp, cmp, reporter)
    if unit.method == "prior":
        reporter.update(f"{unit.name}: evaluating {cmp.episodes} episodes")
        return _evaluate_unit(unit, None, eval_fp, cmp.prior_path, cmp)
    reporter.update(f"{unit.name}: planning {cmp.mcts['episodes']} episodes")
    return _run_mcts(unit, eval_fp, cmp)


def _evaluate_unit(
    unit: Unit,
    train_fp: dict | None,
    eval_fp: dict,
    model_path: Path,
    cmp: _Comparison,
    extra: dict | None = None,
) -> dict:
    """Evaluate the zip at ``model_path`` on the shared episodes; write and return eval.json."""
    from rqcli.evaluation import evaluate

    result = evaluate(model_path, cmp.task, addon=cmp.addon, episodes=cmp.episodes, seed=EVAL_SEED)
    record = {
        "method": unit.method,
        "seed": unit.seed,
        "kind": "trained" if unit.trained else "prior",
        "model_path": str(model_path),
        "train_fingerprint": train_fp,
        "eval_fingerprint": eval_fp,
        "summary": result["summary"],
        "episodes": result["episodes"],
        "eval_settings": result["settings"],
        "eval_wall_time_s": result["wall_time_s"],
        **(extra or {}),
    }
    unit.dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(unit.dir / "eval.json", record)
    return record


def _run_trained(
    unit: Unit, train_fp: dict, eval_fp: dict, cmp: _Comparison, reporter: Reporter
) -> dict:
    """Train ``unit`` unless its model exists (same fingerprint), then evaluate it."""
    _train(unit, train_fp, cmp, reporter)
    reporter.update(f"{unit.name}: evaluating {cmp.episodes} episodes")
    return _evaluate_unit(
        unit,
        train_fp,
        eval_fp,
        unit.dir / "model.zip",
        cmp,
        extra={"run_dir": str(unit.dir), "train": _model_info(unit.dir)},
    )


def _train(unit: Unit, train_fp: dict, cmp: _Comparison, reporter: Reporter) -> None:
    """Make ``unit.dir/model.zip``: keep it (same fingerprint, else RQError), continue from a
    checkpoint of the same run, or start over (``compare_train.json`` stamps the fingerprint)."""
    from rqcli import customization as customize_mod
    from rqcli import training

    stamp = unit.dir / "compare_train.json"
    old = read_json(stamp) if stamp.exists() else None
    same_run = same((old or {}).get("fingerprint"), train_fp)
    if (unit.dir / "model.zip").exists():
        if not same_run:
            raise RQError(
                mismatch_message(unit, (old or {}).get("fingerprint") or {}, train_fp, cmp.out)
            )
    elif same_run and (unit.dir / "checkpoints" / "model.zip").exists():
        # interrupted after a checkpoint: continue from it (model + replay buffer)
        reporter.update(f"{unit.name}: resuming from its checkpoint")
        _interruptible(
            lambda: training.resume(unit.dir, progress=False, eval_episodes=0), unit, cmp.out
        )
    else:
        if unit.dir.exists():  # an interrupted run without a checkpoint: start it over
            shutil.rmtree(unit.dir)
        unit.dir.mkdir(parents=True)
        atomic_write_json(stamp, {"fingerprint": train_fp, "started": time.time()})
        steps = cmp.train_kw.get("timesteps")
        reporter.update(f"{unit.name}: training {steps if steps is not None else 'default'} steps")
        _interruptible(
            lambda: customize_mod.customize(
                cmp.prior,
                cmp.addon,
                task=cmp.task,
                method=unit.method,
                seed=unit.seed,
                out=unit.dir,
                eval_episodes=0,
                progress=False,
                **cmp.train_kw,
            ),
            unit,
            cmp.out,
        )


def _interruptible(train, unit: Unit, out: Path) -> None:
    """Run ``train()``; an interruption becomes "run the same command again to continue"."""
    try:
        train()
    except RQError as exc:
        if str(exc).startswith("interrupted"):
            raise RQError(
                f"compare interrupted while training {unit.name}; finished runs are kept in {out}: "
                "run the same command again to continue"
            ) from None
        raise


def _model_info(run_dir: Path) -> dict[str, Any]:
    """What the run recorded: algo, resolved budget, omega', alpha_hat, train time, prior scale."""
    from rqcli.runs import read_config

    try:
        cfg = read_config(run_dir)
    except RQError:
        cfg = {}
    hp = cfg.get("hyperparams") or {}
    metrics = read_json(run_dir / "metrics.json") or {}
    return {
        "algo": cfg.get("algo"),
        "timesteps": cfg.get("timesteps"),
        "omega_prime": hp.get("omega_prime"),
        "alpha_hat": hp.get("alpha_hat"),
        "train_wall_time_s": metrics.get("train_wall_time_s"),
        "train_episodes": metrics.get("train_episodes"),
        "prior_scale": metrics.get("prior_scale") or cfg.get("prior_scale"),
    }


def _run_mcts(unit: Unit, eval_fp: dict, cmp: _Comparison) -> dict:
    """Plan ``cmp.mcts["episodes"]`` episodes (seeds EVAL_SEED + i); write and return eval.json."""
    from rqcli.evaluation import summarize
    from rqcli.planning import plan_episodes

    start = time.perf_counter()
    records = plan_episodes(
        cmp.task, cmp.prior, cmp.addon, cmp.mcts["episodes"], EVAL_SEED, settings=cmp.plan
    )
    records = [{"seed": EVAL_SEED + i, **r} for i, r in enumerate(records)]
    record = {
        "method": unit.method,
        "seed": None,
        "kind": "planner",
        "model_path": None,
        "train_fingerprint": None,
        "eval_fingerprint": eval_fp,
        "summary": summarize(records, cmp.task),
        "episodes": records,
        "eval_settings": {**cmp.mcts, "seed": EVAL_SEED},
        "eval_wall_time_s": time.perf_counter() - start,
    }
    unit.dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(unit.dir / "eval.json", record)
    return record
