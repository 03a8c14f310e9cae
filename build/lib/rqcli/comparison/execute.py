"""One unit of a comparison as plain data (:class:`UnitSpec`) and the function that runs it.

:func:`run_unit` is what every backend (:mod:`rqcli.backends`) calls, in this process or in a
worker on another node: it loads the task, prior and add-on named by the spec (once per
process; the driver hands over the objects it already loaded), trains where needed, evaluates,
writes ``eval.json`` under ``ctx.workdir`` and returns that record. Nothing in it depends on
the process: training is seeded by the unit's seed, evaluation by ``EVAL_SEED``, with one
torch thread.

A unit is one of:

- a trained method at one seed: one :func:`rqcli.customization.customize` run (the same
  budget, ``hp``, omega', alpha_hat and prior for every method), then evaluated;
- ``prior``: the prior zip evaluated as it is;
- ``mcts``: residual max-ent MCTS (:func:`rqcli.planning.plan_episodes`, zero-shot) on
  ``mcts["episodes"]`` episodes.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rqcli.checkpoints import read_checkpoint
from rqcli.comparison.inputs import plan_settings
from rqcli.comparison.methods import EVAL_SEED, TRAINED_METHODS
from rqcli.comparison.units import Unit, mismatch_message, read_json, same
from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json

if TYPE_CHECKING:
    from rqcli.backends import UnitContext


@dataclass(frozen=True)
class UnitSpec:
    """Everything one unit needs, as plain data (picklable, the same on every node)."""

    method: str
    seed: int | None
    name: str  # the unit's label in messages
    task: str
    prior_path: str
    prior_sha256: str
    prior_temperature: float | None
    addon_path: str
    addon_sha256: str
    episodes: int
    train_kw: Mapping[str, Any]  # customize()'s timesteps, hp, omega', alpha_hat, checkpoint_every
    train_fp: Mapping[str, Any] | None
    eval_fp: Mapping[str, Any]
    mcts: Mapping[str, Any] | None  # the planner's settings as results.json records them
    out: str  # the comparison's output directory (for messages)
    # command.txt of trained runs; not in repr, which names the unit's work (Job.token)
    command: tuple[str, ...] | None = field(default=None, repr=False)

    @property
    def trained(self) -> bool:
        return self.method in TRAINED_METHODS


# loaded (task, prior, add-on) per process, keyed by what the spec names
_LOADED: dict[tuple, tuple] = {}


def _key(spec: UnitSpec, prior: str, addon: str) -> tuple:
    return (spec.task, prior, spec.prior_sha256, spec.prior_temperature, addon, spec.addon_sha256)


def prime(spec: UnitSpec, task, prior, addon) -> None:
    """Hand the driver's loaded objects to in-process units (no second load)."""
    _LOADED.clear()
    _LOADED[_key(spec, spec.prior_path, spec.addon_path)] = (task, prior, addon)


def _inputs(spec: UnitSpec, ctx: UnitContext):
    """(task, prior, add-on) of ``spec``, loaded once per process from the local files."""
    prior_path, addon_path = str(ctx.path(spec.prior_path)), str(ctx.path(spec.addon_path))
    key = _key(spec, prior_path, addon_path)
    if key not in _LOADED:
        from rqcli.addons import load_addon
        from rqcli.serialization import load_prior
        from rqcli.tasks import get_task

        task = get_task(spec.task)
        addon = load_addon(addon_path, task)
        prior = load_prior(prior_path, task, temperature=spec.prior_temperature)
        _LOADED.clear()  # one comparison at a time per process
        _LOADED[key] = (task, prior, addon)
    return _LOADED[key]


def run_unit(spec: UnitSpec, ctx: UnitContext) -> dict:
    """Run the unit (train + evaluate, evaluate the prior, or plan); returns its eval.json."""
    task, prior, addon = _inputs(spec, ctx)
    if spec.trained:
        _train(spec, ctx, prior, addon, task)
        ctx.note(f"{spec.name}: evaluating {spec.episodes} episodes")
        model = ctx.workdir / "model.zip"
        extra = {"run_dir": str(ctx.run_dir), "train": _model_info(ctx.workdir)}
        return _evaluate(spec, ctx, model, str(ctx.run_dir / "model.zip"), task, addon, extra)
    if spec.method == "prior":
        ctx.note(f"{spec.name}: evaluating {spec.episodes} episodes")
        return _evaluate(spec, ctx, ctx.path(spec.prior_path), spec.prior_path, task, addon)
    ctx.note(f"{spec.name}: planning {spec.mcts['episodes']} episodes")
    return _plan(spec, ctx, task, prior, addon)


def _evaluate(spec, ctx, model_path: Path, model_name: str, task, addon, extra=None) -> dict:
    """Evaluate the zip at ``model_path`` on the shared episodes; write and return eval.json."""
    from rqcli.evaluation import evaluate

    result = evaluate(model_path, task, addon=addon, episodes=spec.episodes, seed=EVAL_SEED)
    record = {
        "method": spec.method,
        "seed": spec.seed,
        "kind": "trained" if spec.trained else "prior",
        "model_path": model_name,
        "train_fingerprint": spec.train_fp,
        "eval_fingerprint": spec.eval_fp,
        "summary": result["summary"],
        "episodes": result["episodes"],
        "eval_settings": result["settings"],
        "eval_wall_time_s": result["wall_time_s"],
        **(extra or {}),
    }
    ctx.workdir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(ctx.workdir / "eval.json", record)
    return record


def _train(spec: UnitSpec, ctx: UnitContext, prior, addon, task) -> None:
    """Make ``workdir/model.zip``: keep it (same fingerprint, else RQError), continue from a
    checkpoint of the same run, or start over (``compare_train.json`` stamps the fingerprint)."""
    from rqcli import customization as customize_mod
    from rqcli import training

    work, unit = ctx.workdir, Unit(spec.method, spec.seed, ctx.run_dir)
    stamp = work / "compare_train.json"
    old = read_json(stamp) if stamp.exists() else None
    same_run = same((old or {}).get("fingerprint"), spec.train_fp)
    if (work / "model.zip").exists():
        if not same_run:
            fp = (old or {}).get("fingerprint") or {}
            raise RQError(mismatch_message(unit, fp, spec.train_fp, Path(spec.out)))
    elif same_run and read_checkpoint(work / "checkpoints") is not None:
        # interrupted after a checkpoint: continue from it (model + replay buffer)
        ctx.note(f"{spec.name}: resuming from its checkpoint")
        _interruptible(
            lambda: training.resume(work, progress=False, eval_episodes=0), spec.name, spec.out
        )
    else:
        if work.exists():  # an interrupted run without a checkpoint: start it over
            shutil.rmtree(work)
        work.mkdir(parents=True)
        atomic_write_json(stamp, {"fingerprint": spec.train_fp, "started": time.time()})
        steps = spec.train_kw.get("timesteps")
        ctx.note(f"{spec.name}: training {steps if steps is not None else 'default'} steps")
        command = list(spec.command) if spec.command is not None else None
        _interruptible(
            lambda: customize_mod.customize(
                prior,
                addon,
                task=task,
                method=spec.method,
                seed=spec.seed,
                out=work,
                eval_episodes=0,
                select_points=0,  # a comparison scores each method's last weights (the paper's)
                progress=False,
                command=command,
                **spec.train_kw,
            ),
            spec.name,
            spec.out,
        )


def _interruptible(train, name: str, out: str) -> None:
    """Run ``train()``; an interruption becomes "run the same command again to continue"."""
    from rqcli.checkpoints import TrainingInterrupted

    try:
        train()
    except TrainingInterrupted as exc:  # Ctrl-C: the run saved its checkpoint (exit 130)
        raise TrainingInterrupted(
            f"compare interrupted while training {name} ({exc}); finished runs are kept in "
            f"{out}: run the same command again to continue"
        ) from None
    except RQError as exc:
        if str(exc).startswith("interrupted"):
            raise RQError(
                f"compare interrupted while training {name}; finished runs are kept in {out}: "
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


def _plan(spec: UnitSpec, ctx: UnitContext, task, prior, addon) -> dict:
    """Plan ``mcts["episodes"]`` episodes (seeds EVAL_SEED + i); write and return eval.json."""
    from rqcli.evaluation import summarize
    from rqcli.planning import plan_episodes

    start = time.perf_counter()
    n = spec.mcts["episodes"]
    records = plan_episodes(task, prior, addon, n, EVAL_SEED, settings=plan_settings(spec.mcts))
    records = [{"seed": EVAL_SEED + i, **r} for i, r in enumerate(records)]
    record = {
        "method": spec.method,
        "seed": None,
        "kind": "planner",
        "model_path": None,
        "train_fingerprint": None,
        "eval_fingerprint": spec.eval_fp,
        "summary": summarize(records, task),
        "episodes": records,
        "eval_settings": {**spec.mcts, "seed": EVAL_SEED},
        "eval_wall_time_s": time.perf_counter() - start,
    }
    ctx.workdir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(ctx.workdir / "eval.json", record)
    return record
