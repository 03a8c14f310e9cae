"""``rq compare``: methods x seeds on one task, the same budget and the same evaluation episodes.

``compare(task, prior, addon, methods, timesteps, seeds, episodes, out)``:

- **trained methods** (``residual`` and the baselines of appendix F: ``greedy``,
  ``kl-reward``, ``likelihood-reward``, ``full``; see :data:`rqcli.baselines.METHOD_ALGOS`):
  one :func:`rqcli.customize.customize` run per (method, seed) into
  ``<out>/runs/<method>_<seed>``, every one with the same ``timesteps``, ``hp``, omega',
  alpha_hat and prior temperature;
- ``prior``: the prior zip as it is (no training seed: one row);
- ``mcts``: residual max-ent MCTS (zero-shot, :func:`rqcli.planning.mcts.plan_episodes`;
  discrete actions only) on ``min(episodes, mcts_episodes)`` episodes (one row).

Every policy is scored on the same episodes: :func:`rqcli.evaluation.evaluate` with
``seed=EVAL_SEED`` (episode ``i`` reset with ``EVAL_SEED + i``, deterministic actions); the
planner plays the first of those episodes.

**Resumable.** A finished (method, seed) writes ``<out>/runs/<unit>/eval.json`` (summary,
per-episode records, the settings it was made with). A rerun skips the units whose
``eval.json`` matches the current settings; a run dir with ``model.zip`` but no ``eval.json``
is only evaluated; one without ``model.zip`` (interrupted training) is deleted and retrained.
Changing the evaluation settings (``episodes``) re-evaluates the trained models; changing
the training settings (timesteps, hp, prior, add-on, ...) of an existing run dir is an
:class:`RQError` (pick another ``out``): trained models are never deleted silently.

**Outputs** in ``out``: ``results.json``, ``results.md`` (a table shaped like appendix
Table 6), ``bars.png``, ``curves.png`` and ``scatter.png`` (:mod:`rqcli.report_plots`).

Statistics. Per (method, seed): mean and std over the evaluation episodes
(:func:`rqcli.evaluation.summarize`). Per method, across seeds: the mean and the sample std
(ddof=1) of each seed's mean (``std_over: "seeds"``); a method with a single run (``prior``,
``mcts``, or one seed) reports its std over episodes instead (``std_over: "episodes"``).
With >= 3 seeds: the interquartile mean (IQM, 25 % trimmed mean) of each seed's mean basic
and add-on return with a 95 % percentile stratified-bootstrap CI (rliable's
``get_interval_estimates`` with ``metrics.aggregate_iqm``; runs x 1 task). Where rliable
cannot be imported, :func:`iqm_intervals` computes the same estimate with numpy/scipy and
records ``backend: "numpy"`` and why. With 3 seeds the IQM trims nothing (it is the mean).
"""

from __future__ import annotations

import math
import os
import shutil
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from rqcli.errors import RQError
from rqcli.io_utils import atomic_write_json, atomic_write_text, json_ready

__all__ = [
    "DEFAULT_METHODS",
    "EVAL_SEED",
    "LOWER_IS_BETTER",
    "MCTS_DEFAULTS",
    "METHODS",
    "METHOD_LABELS",
    "aggregate",
    "compare",
    "iqm_intervals",
    "make_progress",
    "results_markdown",
]

EVAL_SEED = 1_000_000  # evaluation episode i is reset with EVAL_SEED + i, for every method
TRAINED_METHODS = ("residual", "greedy", "kl-reward", "likelihood-reward", "full")
METHODS = ("prior", *TRAINED_METHODS, "mcts")
DEFAULT_METHODS = ("prior", "residual", "greedy", "kl-reward", "likelihood-reward", "full")
METHOD_LABELS = {
    "prior": "Prior",
    "residual": "Residual-Q",
    "greedy": "Greedy (RL fine-tuning)",
    "kl-reward": "KL-augmented reward",
    "likelihood-reward": "Likelihood-augmented reward",
    "full": "RL full (r + r_R)",
    "mcts": "Residual MCTS",
}
LOWER_IS_BETTER = frozenset({"abs_x", "n_neg", "violations"})
NO_BEST = frozenset({"mean_x"})  # descriptive metrics: neither direction is better
PERCENT_KEYS = frozenset({"success_rate", "no_violation", "right_lane_share"})
MCTS_DEFAULTS = {"iterations": 50, "horizon": 6, "epsilon": 1.0}
MCTS_KEYS = frozenset(
    {
        "iterations",
        "horizon",
        "epsilon",
        "gamma",
        "max_steps",
        "tree_policy_uses_prior",
        "naive",
        "omega_prime",
        "alpha_hat",
        "rollout_observations",
        "workers",
    }
)
IQM_REPS = 2000
IQM_CONFIDENCE = 0.95
IQM_MIN_SEEDS = 3

ProgressFn = Callable[[int, int, str], Any]  # progress(units_done, units_total, description)


# ---- units of work -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Unit:
    method: str
    seed: int | None  # None: prior / mcts (no training seed)
    dir: Path

    @property
    def trained(self) -> bool:
        return self.method in TRAINED_METHODS

    @property
    def name(self) -> str:
        label = METHOD_LABELS.get(self.method, self.method)
        return label if self.seed is None else f"{label} seed {self.seed}"


def _units(methods: Sequence[str], seeds: Sequence[int], runs: Path) -> list[_Unit]:
    """Prior first, then the trained methods seed by seed (a whole comparison per seed), MCTS last."""
    units = [_Unit("prior", None, runs / "prior")] if "prior" in methods else []
    for s in seeds:
        units += [_Unit(m, s, runs / f"{m}_{s}") for m in methods if m in TRAINED_METHODS]
    if "mcts" in methods:
        units.append(_Unit("mcts", None, runs / "mcts"))
    return units


# ---- input checks --------------------------------------------------------------------------
def _check_methods(methods: Iterable[str]) -> list[str]:
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    out: list[str] = []
    for m in methods:
        if m not in METHODS:
            raise RQError(f"unknown method '{m}'; choose from {', '.join(METHODS)}")
        if m not in out:
            out.append(m)
    if not out:
        raise RQError(f"no methods to compare; choose from {', '.join(METHODS)}")
    return out


def _is_int(x: Any) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _check_seeds(seeds: Iterable[int] | int) -> list[int]:
    if _is_int(seeds):
        seeds = [seeds]
    out: list[int] = []
    for s in seeds:
        if not _is_int(s) or s < 0:
            raise RQError(f"seeds must be non-negative integers, got {s!r}")
        if int(s) not in out:
            out.append(int(s))
    if not out:
        raise RQError("give at least one seed")
    return out


def _check_positive_int(value: Any, flag: str) -> int:
    if not _is_int(value) or value < 1:
        raise RQError(f"{flag} must be a positive integer, got {value!r}")
    return int(value)


# ---- statistics ----------------------------------------------------------------------------
def _metric_keys(task) -> list[str]:
    return [
        "success_rate",
        "basic_return",
        "addon_return",
        "total_return",
        "length",
        *(m.name for m in task.metrics),
    ]


def _value(summary: Mapping[str, Any], key: str) -> tuple[float | None, float | None]:
    """(mean, std over episodes) of ``key`` in a summary; success_rate's std is sqrt(p(1-p))."""
    v = summary.get(key)
    if isinstance(v, Mapping):
        return v.get("mean"), v.get("std")
    if v is None:
        return None, None
    p = float(v)
    return p, math.sqrt(max(p * (1.0 - p), 0.0))


def aggregate(
    summaries: Sequence[Mapping[str, Any]], keys: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Per key: mean and std over runs of each run's mean (std over episodes for one run).

    Returns ``{key: {"mean", "std", "n", "std_over", "values"}}``; ``values`` are the runs'
    means. Keys a summary lacks (or has as None) are left out of that key's statistics.
    """
    out: dict[str, dict[str, Any]] = {}
    for key in keys:
        pairs = [_value(s, key) for s in summaries]
        means = [m for m, _ in pairs if m is not None]
        if not means:
            out[key] = {"mean": None, "std": None, "n": 0, "std_over": None, "values": []}
        elif len(means) == 1:
            std = next(sd for m, sd in pairs if m is not None)
            out[key] = {
                "mean": float(means[0]),
                "std": None if std is None else float(std),
                "n": 1,
                "std_over": "episodes",
                "values": [float(means[0])],
            }
        else:
            arr = np.asarray(means, dtype=np.float64)
            out[key] = {
                "mean": float(arr.mean()),
                "std": float(arr.std(ddof=1)),
                "n": len(means),
                "std_over": "seeds",
                "values": [float(v) for v in arr],
            }
    return out


def _rliable():
    """rliable's (library, metrics) modules, or raise with why not (import errors of its deps too)."""
    from rliable import library as rly
    from rliable import metrics

    return rly, metrics


def iqm_intervals(
    scores: Mapping[str, Sequence[float]],
    reps: int = IQM_REPS,
    confidence: float = IQM_CONFIDENCE,
    seed: int = 0,
) -> dict[str, Any]:
    """IQM of each method's per-seed scores with a percentile stratified-bootstrap CI.

    ``scores[method]`` = one score per seed (one task). Uses rliable
    (``get_interval_estimates`` + ``metrics.aggregate_iqm``) when it imports; otherwise the
    same estimate in numpy (resample seeds with replacement ``reps`` times, 25 % trimmed mean,
    percentiles of the bootstrap distribution). Returns ``{"backend", "reps", "confidence",
    "methods": {method: {"iqm", "ci": [lo, hi], "n"}}}`` (plus ``"fallback_reason"``).
    """
    from scipy.stats import trim_mean

    data = {m: np.asarray(v, dtype=np.float64).reshape(-1, 1) for m, v in scores.items() if len(v)}
    out: dict[str, Any] = {"reps": int(reps), "confidence": float(confidence), "methods": {}}
    try:
        rly, metrics = _rliable()
        state = np.random.get_state()
        try:
            np.random.seed(seed)  # rliable draws from numpy's global RandomState
            point, interval = rly.get_interval_estimates(
                data,
                lambda x: np.array([metrics.aggregate_iqm(x)]),
                reps=int(reps),
                confidence_interval_size=float(confidence),
            )
        finally:
            np.random.set_state(state)
        out["backend"] = "rliable"
        for m in data:
            ci = np.asarray(interval[m]).reshape(2, -1)[:, 0]
            out["methods"][m] = {
                "iqm": float(np.asarray(point[m]).reshape(-1)[0]),
                "ci": [float(ci[0]), float(ci[1])],
                "n": int(data[m].shape[0]),
            }
        return out
    except Exception as exc:  # noqa: BLE001  (rliable or one of its dependencies did not work)
        out["backend"] = "numpy"
        out["fallback_reason"] = (
            f"rliable unavailable: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        )
    rng = np.random.default_rng(seed)
    tail = 100.0 * (1.0 - confidence) / 2.0
    for m, x in data.items():
        n = x.shape[0]
        idx = rng.integers(0, n, size=(int(reps), n))
        boot = trim_mean(x[idx, 0], proportiontocut=0.25, axis=1)
        lo, hi = np.percentile(boot, [tail, 100.0 - tail])
        out["methods"][m] = {
            "iqm": float(trim_mean(x, proportiontocut=0.25, axis=None)),
            "ci": [float(lo), float(hi)],
            "n": int(n),
        }
    return out


# ---- the table -----------------------------------------------------------------------------
def _columns(task) -> list[dict[str, Any]]:
    """Table 6's columns: basic task (success, basic return), add-on task (metrics, add-on return), total."""
    cols = [
        {"key": "success_rate", "label": "Success rate", "group": "Basic task"},
        {"key": "basic_return", "label": "Basic return", "group": "Basic task"},
    ]
    cols += [{"key": m.name, "label": m.name, "group": "Add-on task"} for m in task.metrics]
    cols += [
        {"key": "addon_return", "label": "Add-on return", "group": "Add-on task"},
        {"key": "total_return", "label": "Total return", "group": "Full task"},
    ]
    for c in cols:
        c["lower_is_better"] = c["key"] in LOWER_IS_BETTER
        c["percent"] = c["key"] in PERCENT_KEYS
    return cols


def _decimals(std: float | None) -> int | None:
    """Decimals that show two significant digits of ``std`` (None: no usable std)."""
    if std is None or not math.isfinite(std) or std <= 0:
        return None
    return int(min(6, max(0, 1 - math.floor(math.log10(std)))))


def _fmt(x: float | None, percent: bool = False, decimals: int | None = None) -> str:
    if x is None:
        return "-"
    if percent:
        return f"{100.0 * x:.1f}"
    return f"{x:.{decimals}f}" if decimals is not None else f"{x:.4g}"


def _cell(agg: Mapping[str, Any] | None, key: str) -> str:
    """``mean ± std``, both rounded to two significant digits of the std (rates in %)."""
    if not agg or agg.get("mean") is None:
        return "-"
    pct = key in PERCENT_KEYS
    std = agg.get("std")
    dec = _decimals(std)
    text = _fmt(agg["mean"], pct, dec)
    if std is not None:
        text += f" ± {_fmt(std, pct, dec)}"
    return text + ("%" if pct else "")


def _best(results: Mapping[str, Any], methods: Sequence[str], col: Mapping[str, Any]) -> set[str]:
    vals = {m: results[m]["aggregate"].get(col["key"], {}).get("mean") for m in methods}
    vals = {m: v for m, v in vals.items() if v is not None}
    if len(vals) < 2 or col["key"] in NO_BEST:
        return set()
    target = min(vals.values()) if col["lower_is_better"] else max(vals.values())
    best = {m for m, v in vals.items() if math.isclose(v, target, rel_tol=1e-9, abs_tol=1e-12)}
    return (
        set() if len(best) == len(vals) else best
    )  # all equal (e.g. 100 % success): nothing stands out


def results_markdown(results: Mapping[str, Any]) -> str:
    """``results.md``: settings, the Table-6-shaped table (best per column in bold), the IQM section."""
    per = results["results"]
    methods = [m for m in results["methods"] if per.get(m, {}).get("aggregate")]
    pending = [m for m in results["methods"] if m not in methods]
    cols = results["columns"]
    lines = [f"# rq compare: {results['task']}", ""]
    s = results["settings"]
    lines += [
        f"- prior: `{s['prior']}`",
        f"- add-on: `{s['addon']}` ({s['addon_definition']})",
        f"- training budget: {s['timesteps'] if s['timesteps'] is not None else 'the prior run budget'} env steps "
        f"per trained run, seeds {', '.join(map(str, s['seeds']))}",
        f"- evaluation: {s['episodes']} deterministic episodes, episode i seeded {s['eval_seed']} + i, the same for "
        "every method",
    ]
    if s.get("hp"):
        lines.append(f"- hyperparameter overrides (every trained method): `{s['hp']}`")
    if s.get("mcts"):
        m = s["mcts"]
        lines.append(
            f"- MCTS: {m['episodes']} episodes, iterations {m['iterations']}, horizon {m['horizon']}, "
            f"epsilon {m['epsilon']}, omega' {m['omega_prime']}, alpha_hat {m['alpha_hat']}"
            + (f", max_steps {m['max_steps']}" if m.get("max_steps") else "")
        )
    lines.append("")
    header = ["Method", "Runs"] + [
        f"{c['group']}: {c['label']}{' ↓' if c['lower_is_better'] else ''}" for c in cols
    ]
    lines += [
        "| " + " | ".join(header) + " |",
        "|" + "|".join([":--", "--:"] + ["--:"] * len(cols)) + "|",
    ]
    best = {c["key"]: _best(per, methods, c) for c in cols}
    footnote = False
    for m in methods:
        entry = per[m]
        n = len(entry["per_seed"])
        one_run = any(a.get("std_over") == "episodes" for a in entry["aggregate"].values())
        footnote |= one_run
        runs = ("1" if entry["kind"] != "trained" else f"{n} seed{'s' * (n > 1)}") + (
            " †" if one_run else ""
        )
        cells = [entry["label"], runs]
        for c in cols:
            text = _cell(entry["aggregate"].get(c["key"]), c["key"])
            cells.append(f"**{text}**" if m in best[c["key"]] else text)
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        "mean ± std over seeds of each seed's mean over the evaluation episodes; best value per column "
        "in bold (↓: lower is better, else higher)."
    )
    if footnote:
        lines.append("† one run: std over the evaluation episodes.")
    if pending:
        lines.append(f"Not finished yet: {', '.join(METHOD_LABELS.get(m, m) for m in pending)}.")
    iqm = results.get("iqm")
    if iqm and iqm.get("methods"):
        lines += [
            "",
            f"## Interquartile mean over seeds ({100 * iqm['confidence']:.0f}% stratified-bootstrap CI, "
            f"{iqm['reps']} reps, {iqm['backend']})",
            "",
        ]
        if iqm.get("fallback_reason"):
            lines += [f"computed without rliable ({iqm['fallback_reason']}).", ""]
        lines += [
            "| Method | Seeds | Basic return IQM [CI] | Add-on return IQM [CI] |",
            "|:--|--:|--:|--:|",
        ]
        for m, est in iqm["methods"].items():
            cells = [per[m]["label"], str(est["basic_return"]["n"])]
            for key in ("basic_return", "addon_return"):
                e = est[key]
                cells.append(f"{_fmt(e['iqm'])} [{_fmt(e['ci'][0])}, {_fmt(e['ci'][1])}]")
            lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


# ---- progress ------------------------------------------------------------------------------
def make_progress(console=None):
    """The rich Progress ``rq compare`` shows: what runs now, units done / total, elapsed, ETA."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )


class _Reporter:
    """Adapts ``progress`` (None, True, a rich Progress or a callback) to start/step/finish."""

    def __init__(self, progress, total: int, skipped: int):
        self.total, self.done, self.skipped = total, 0, skipped
        self.callback: ProgressFn | None = None
        self.rich = None
        self._owns = False
        if progress is True:
            progress = make_progress()
        if progress is None or progress is False:
            return
        if hasattr(progress, "add_task") and hasattr(progress, "update"):
            self.rich = progress
            live = getattr(progress, "live", None)
            if live is not None and not live.is_started:
                progress.start()
                self._owns = True
            self.task_id = progress.add_task(
                self._text("starting"), total=max(total, 1), completed=0
            )
        elif callable(progress):
            self.callback = progress
        else:
            raise RQError(
                "progress must be a rich.progress.Progress, a callable(done, total, description) or None"
            )

    def _text(self, what: str) -> str:
        skip = f" ({self.skipped} done earlier)" if self.skipped else ""
        return f"compare {self.done}/{self.total}{skip}: {what}"

    def update(self, what: str) -> None:
        if self.rich is not None:
            self.rich.update(self.task_id, description=self._text(what), completed=self.done)
        elif self.callback is not None:
            self.callback(self.done, self.total, what)

    def advance(self, what: str) -> None:
        self.done += 1
        self.update(what)

    def close(self) -> None:
        if self.rich is not None and self._owns:
            self.rich.stop()


# ---- one unit ------------------------------------------------------------------------------
def _read_json(path: Path) -> dict | None:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _same(a: Any, b: Any) -> bool:
    return json_ready(a) == json_ready(b)


def _diff(a: Mapping, b: Mapping) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [k for k in keys if not _same(a.get(k), b.get(k))]


def _model_info(run_dir: Path) -> dict[str, Any]:
    """What the run recorded: algo, resolved budget, omega', alpha_hat, train time, prior scale."""
    from rqcli.runs import read_config

    info: dict[str, Any] = {}
    try:
        cfg = read_config(run_dir)
    except RQError:
        cfg = {}
    hp = cfg.get("hyperparams") or {}
    info.update(
        algo=cfg.get("algo"),
        timesteps=cfg.get("timesteps"),
        omega_prime=hp.get("omega_prime"),
        alpha_hat=hp.get("alpha_hat"),
    )
    metrics = _read_json(run_dir / "metrics.json") or {}
    info.update(
        train_wall_time_s=metrics.get("train_wall_time_s"),
        train_episodes=metrics.get("train_episodes"),
        prior_scale=metrics.get("prior_scale") or cfg.get("prior_scale"),
    )
    return info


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
    ``mcts_kwargs``: ``plan_episodes`` settings (``iterations`` 50, ``horizon`` 6, ``epsilon``
    1.0, ``max_steps``, ``gamma``, ``omega_prime``/``alpha_hat`` (default: the residual
    ones), ...); ``mcts_episodes``: the planner plays ``min(episodes, mcts_episodes)``.
    ``progress``: None, True (a rich bar of its own), a ``rich.progress.Progress`` (one task is
    added to it; started and stopped here if it is not running) or ``callable(done, total,
    description)``. ``plots=False`` skips the PNGs. ``checkpoint_every``: trained runs save a
    checkpoint (model + replay buffer) every N steps, and a run interrupted after one continues
    from it when the same comparison is run again (without: it starts over).

    Returns the ``results.json`` dict (plus ``"files"``: the paths written).
    """
    from rqcli.addons import load_addon
    from rqcli.config import resolve_hyperparams
    from rqcli.models import file_hash
    from rqcli.priors import load_prior
    from rqcli.tasks import Task, get_task
    from rqcli.training import check_timesteps

    methods = _check_methods(methods)
    seeds = _check_seeds(seeds)
    episodes = _check_positive_int(episodes, "--episodes")
    mcts_episodes = _check_positive_int(mcts_episodes, "--mcts-episodes")
    check_timesteps(timesteps, checkpoint_every)
    if timesteps is not None:
        if isinstance(timesteps, float) and timesteps.is_integer():
            timesteps = int(timesteps)  # 1e5
        timesteps = _check_positive_int(timesteps, "--timesteps")
    if task is None:
        raise RQError("pass the task (--task T): a comparison is about one task")
    task_obj = task if isinstance(task, Task) else get_task(task)
    prior_path = Path(prior)
    if not prior_path.is_file():
        raise RQError(f"prior not found: {prior}")
    if addon is None:
        if task_obj.default_addon_path is None:
            raise RQError(f"task '{task_obj.name}' has no default add-on: pass --addon FILE")
        addon = task_obj.default_addon_path
    _, act_space = task_obj.spaces()
    if "mcts" in methods and not isinstance(act_space, gym.spaces.Discrete):
        raise RQError(
            f"method 'mcts' needs discrete actions; task '{task_obj.name}' has a continuous action "
            "space (drop mcts from --methods)"
        )
    addon_obj = load_addon(addon, task_obj)
    # fail fast, before any training: the prior must give log-probabilities on this task
    prior_obj = load_prior(prior_path, task_obj, temperature=prior_temperature)
    unknown = set(mcts_kwargs or {}) - MCTS_KEYS
    if unknown:
        raise RQError(
            f"unknown MCTS settings {sorted(unknown)}; known: {', '.join(sorted(MCTS_KEYS))}"
        )
    mcts_settings = None
    if "mcts" in methods:
        mcts_settings = _mcts_settings(
            task_obj,
            prior_obj,
            addon_obj,
            mcts_kwargs,
            hp,
            omega_prime,
            alpha_hat,
            min(episodes, mcts_episodes),
            resolve_hyperparams,
        )

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RQError(f"--out {out} exists and is not a directory")
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)

    prior_sha, addon_sha = file_hash(prior_path), file_hash(addon_obj.path)
    train_fp_base = {
        "task": task_obj.name,
        "prior_sha256": prior_sha,
        "addon_sha256": addon_sha,
        "timesteps": timesteps,
        "hp": hp,
        "omega_prime": omega_prime,
        "alpha_hat": alpha_hat,
        "prior_temperature": prior_temperature,
    }
    eval_fp_base = {
        "task": task_obj.name,
        "addon_sha256": addon_sha,
        "episodes": episodes,
        "eval_seed": EVAL_SEED,
        "deterministic": True,
    }
    settings = {
        "task": task_obj.name,
        "env_id": task_obj.env_id,
        "prior": str(prior_path),
        "prior_sha256": prior_sha,
        "prior_algo": prior_obj.algo,
        "addon": str(addon_obj.path),
        "addon_definition": addon_obj.describe(),
        "methods": methods,
        "seeds": seeds,
        "timesteps": timesteps,
        "episodes": episodes,
        "eval_seed": EVAL_SEED,
        "hp": hp,
        "omega_prime": omega_prime,
        "alpha_hat": alpha_hat,
        "prior_temperature": prior_temperature,
        "mcts": mcts_settings,
    }

    def fingerprints(unit: _Unit) -> tuple[dict | None, dict]:
        if unit.trained:
            return {**train_fp_base, "method": unit.method, "seed": unit.seed}, eval_fp_base
        if unit.method == "prior":
            return None, {**eval_fp_base, "prior_sha256": prior_sha}
        return None, {
            **eval_fp_base,
            "prior_sha256": prior_sha,
            "prior_temperature": prior_temperature,
            "mcts": mcts_settings,
        }

    units = _units(methods, seeds, runs)
    done: dict[_Unit, dict] = {}
    todo: list[_Unit] = []
    for unit in units:
        train_fp, eval_fp = fingerprints(unit)
        record = _read_json(unit.dir / "eval.json")
        if record is not None:
            if train_fp is not None and not _same(record.get("train_fingerprint"), train_fp):
                raise RQError(_mismatch(unit, record.get("train_fingerprint") or {}, train_fp, out))
            if _same(record.get("eval_fingerprint"), eval_fp):
                done[unit] = record
                continue
        todo.append(unit)

    reporter = _Reporter(progress, total=len(todo), skipped=len(done))
    files: dict[str, str] = {}
    try:
        for unit in todo:
            train_fp, eval_fp = fingerprints(unit)
            if unit.trained:
                done[unit] = _run_trained(
                    unit,
                    train_fp,
                    eval_fp,
                    task_obj,
                    prior_path,
                    addon_obj,
                    dict(
                        timesteps=timesteps,
                        hp=hp,
                        omega_prime=omega_prime,
                        alpha_hat=alpha_hat,
                        prior_temperature=prior_temperature,
                        checkpoint_every=checkpoint_every,
                    ),
                    episodes,
                    reporter,
                    out,
                )
            elif unit.method == "prior":
                reporter.update(f"{unit.name}: evaluating {episodes} episodes")
                done[unit] = _evaluate_unit(
                    unit, None, eval_fp, prior_path, task_obj, addon_obj, episodes
                )
            else:
                reporter.update(f"{unit.name}: planning {mcts_settings['episodes']} episodes")
                done[unit] = _run_mcts(unit, eval_fp, task_obj, prior_obj, addon_obj, mcts_settings)
            reporter.advance(f"{unit.name} done")
            results = _results(task_obj, methods, settings, units, done, iqm=False)
            files = _write_tables(results, out)
        reporter.update("writing the report")
        results = _results(task_obj, methods, settings, units, done, iqm=True)
        files = _write_tables(results, out)
        if plots:
            files.update(_write_plots(results, units, done, out))
        results["files"] = files
        atomic_write_json(out / "results.json", results)
        reporter.update("done")
    finally:
        reporter.close()
    return results


def _mismatch(unit: _Unit, old: Mapping, new: Mapping, out: Path) -> str:
    keys = _diff(old, new)
    return (
        f"{unit.dir} was trained with other settings ({', '.join(keys) or 'unknown'} differ); "
        f"use another --out than {out} or delete that run directory"
    )


def _mcts_settings(
    task_obj,
    prior_obj,
    addon_obj,
    mcts_kwargs,
    hp,
    omega_prime,
    alpha_hat,
    n_episodes,
    resolve_hyperparams,
) -> dict[str, Any]:
    kwargs = dict(mcts_kwargs or {})  # keys checked by compare()
    residual = resolve_hyperparams("residual", task_obj.name, None, hp)
    w = kwargs.pop(
        "omega_prime", omega_prime if omega_prime is not None else residual.get("omega_prime", 1.0)
    )
    a = kwargs.pop(
        "alpha_hat", alpha_hat if alpha_hat is not None else residual.get("alpha_hat", 1.0)
    )
    if a == "auto":
        raise RQError(
            "--alpha-hat auto is only available for continuous actions; MCTS needs a number"
        )
    a = float(a)
    if w == "auto":
        from rqcli.customize import measure_prior_scale

        w = measure_prior_scale(prior_obj, task_obj, addon_obj, "auto", a, seed=0).omega_prime
    settings = {
        **MCTS_DEFAULTS,
        "max_steps": None,
        **kwargs,
        "omega_prime": float(w),
        "alpha_hat": a,
        "episodes": int(n_episodes),
    }
    for key in ("iterations", "horizon"):
        _check_positive_int(settings[key], f"MCTS {key}")
    if settings["max_steps"] is not None:
        _check_positive_int(settings["max_steps"], "MCTS max_steps")
    return settings


def _evaluate_unit(
    unit: _Unit,
    train_fp: dict | None,
    eval_fp: dict,
    model_path: Path,
    task_obj,
    addon_obj,
    episodes: int,
    extra: dict | None = None,
) -> dict:
    from rqcli.evaluation import evaluate

    result = evaluate(model_path, task_obj, addon=addon_obj, episodes=episodes, seed=EVAL_SEED)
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
    unit: _Unit,
    train_fp: dict,
    eval_fp: dict,
    task_obj,
    prior_path: Path,
    addon_obj,
    train_kw: dict,
    episodes: int,
    reporter: _Reporter,
    out: Path,
) -> dict:
    """Train ``unit`` unless its model exists (same fingerprint), then evaluate it.

    ``train_kw``: customize()'s timesteps, hp, omega_prime, alpha_hat, prior_temperature and
    checkpoint_every, the same for every unit."""
    from rqcli import customize as customize_mod
    from rqcli import training

    model_path = unit.dir / "model.zip"
    stamp = unit.dir / "compare_train.json"
    old = _read_json(stamp) if stamp.exists() else None
    same_run = _same((old or {}).get("fingerprint"), train_fp)
    if model_path.exists():
        if not same_run:
            raise RQError(_mismatch(unit, (old or {}).get("fingerprint") or {}, train_fp, out))
    elif same_run and (unit.dir / "checkpoints" / "model.zip").exists():
        # interrupted after a checkpoint: continue from it (model + replay buffer)
        reporter.update(f"{unit.name}: resuming from its checkpoint")
        _interruptible(
            lambda: training.resume(unit.dir, progress=False, eval_episodes=0), unit, out
        )
    else:
        if unit.dir.exists():  # an interrupted run without a checkpoint: start it over
            shutil.rmtree(unit.dir)
        unit.dir.mkdir(parents=True)
        atomic_write_json(stamp, {"fingerprint": train_fp, "started": time.time()})
        steps = train_kw.get("timesteps")
        reporter.update(f"{unit.name}: training {steps if steps is not None else 'default'} steps")
        _interruptible(
            lambda: customize_mod.customize(
                prior_path,
                addon_obj.path,
                task=task_obj,
                method=unit.method,
                seed=unit.seed,
                out=unit.dir,
                eval_episodes=0,
                progress=False,
                **train_kw,
            ),
            unit,
            out,
        )
    reporter.update(f"{unit.name}: evaluating {episodes} episodes")
    return _evaluate_unit(
        unit,
        train_fp,
        eval_fp,
        model_path,
        task_obj,
        addon_obj,
        episodes,
        extra={"run_dir": str(unit.dir), "train": _model_info(unit.dir)},
    )


def _interruptible(train, unit: _Unit, out: Path) -> None:
    try:
        train()
    except RQError as exc:
        if str(exc).startswith("interrupted"):
            raise RQError(
                f"compare interrupted while training {unit.name}; finished runs are kept in {out}: "
                "run the same command again to continue"
            ) from None
        raise


def _run_mcts(
    unit: _Unit, eval_fp: dict, task_obj, prior_obj, addon_obj, s: Mapping[str, Any]
) -> dict:
    from rqcli.evaluation import summarize
    from rqcli.planning.mcts import plan_episodes

    start = time.perf_counter()
    records = plan_episodes(
        task_obj,
        prior_obj,
        addon_obj,
        s["episodes"],
        EVAL_SEED,
        iterations=int(s["iterations"]),
        horizon=int(s["horizon"]),
        omega_prime=s["omega_prime"],
        alpha_hat=s["alpha_hat"],
        epsilon=float(s["epsilon"]),
        gamma=s.get("gamma"),
        max_steps=s.get("max_steps"),
        tree_policy_uses_prior=bool(s.get("tree_policy_uses_prior", True)),
        naive=bool(s.get("naive", False)),
    )
    records = [{"seed": EVAL_SEED + i, **r} for i, r in enumerate(records)]
    record = {
        "method": unit.method,
        "seed": None,
        "kind": "planner",
        "model_path": None,
        "train_fingerprint": None,
        "eval_fingerprint": eval_fp,
        "summary": summarize(records, task_obj),
        "episodes": records,
        "eval_settings": {**s, "seed": EVAL_SEED},
        "eval_wall_time_s": time.perf_counter() - start,
    }
    unit.dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(unit.dir / "eval.json", record)
    return record


# ---- results -------------------------------------------------------------------------------
def _results(
    task_obj,
    methods: Sequence[str],
    settings: Mapping[str, Any],
    units: Sequence[_Unit],
    done: Mapping[_Unit, dict],
    iqm: bool,
) -> dict[str, Any]:
    keys = _metric_keys(task_obj)
    per: dict[str, Any] = {}
    for m in methods:
        mine = [u for u in units if u.method == m and u in done]
        per_seed = [
            {
                "seed": u.seed,
                "summary": done[u]["summary"],
                "eval_json": str(u.dir / "eval.json"),
                "run_dir": str(u.dir) if u.trained else None,
                "train": done[u].get("train"),
            }
            for u in mine
        ]
        label = METHOD_LABELS.get(m, m)
        if m == "mcts" and (settings.get("mcts") or {}).get("max_steps"):
            label += f" (episodes cut at {settings['mcts']['max_steps']} steps)"
        per[m] = {
            "label": label,
            "kind": "trained" if m in TRAINED_METHODS else ("prior" if m == "prior" else "planner"),
            "per_seed": per_seed,
            "aggregate": aggregate([p["summary"] for p in per_seed], keys) if per_seed else {},
        }
    out: dict[str, Any] = {
        "task": task_obj.name,
        "methods": list(methods),
        "settings": dict(settings),
        "metric_keys": keys,
        "columns": _columns(task_obj),
        "lower_is_better": sorted(k for k in keys if k in LOWER_IS_BETTER),
        "results": per,
        "iqm": None,
    }
    if iqm:
        eligible = [
            m
            for m in methods
            if per[m]["kind"] == "trained" and len(per[m]["per_seed"]) >= IQM_MIN_SEEDS
        ]
        if eligible:
            by_key = {
                k: iqm_intervals({m: per[m]["aggregate"][k]["values"] for m in eligible})
                for k in ("basic_return", "addon_return")
            }
            first = by_key["basic_return"]
            out["iqm"] = {
                "backend": first["backend"],
                "reps": first["reps"],
                "confidence": first["confidence"],
                "scores": "each seed's mean return over the evaluation episodes",
                "methods": {m: {k: by_key[k]["methods"][m] for k in by_key} for m in eligible},
            }
            if "fallback_reason" in first:
                out["iqm"]["fallback_reason"] = first["fallback_reason"]
    return out


def _write_tables(results: dict[str, Any], out: Path) -> dict[str, str]:
    md = atomic_write_text(out / "results.md", results_markdown(results))
    files = {"results_json": str(out / "results.json"), "results_md": str(md)}
    atomic_write_json(out / "results.json", {**results, "files": files})
    return files


def _write_plots(
    results: dict[str, Any], units: Sequence[_Unit], done: Mapping[_Unit, dict], out: Path
) -> dict[str, str]:
    from rqcli import report_plots
    from rqcli.runs import read_curve

    files = {
        "bars": str(report_plots.bars_plot(results, out / "bars.png")),
        "scatter": str(report_plots.scatter_plot(results, out / "scatter.png")),
    }
    curves: dict[str, list[list[dict]]] = {}
    for u in units:
        if u.trained and u in done:
            rows = read_curve(u.dir / "learning_curve.csv")
            if rows:
                curves.setdefault(u.method, []).append(rows)
    if curves:
        reference = None
        prior_agg = results["results"].get("prior", {}).get("aggregate")
        if prior_agg:
            reference = {
                "prior": {k: prior_agg[k]["mean"] for k in ("basic_return", "addon_return")}
            }
        files["curves"] = str(
            report_plots.curves_plot(
                curves,
                out / "curves.png",
                labels=METHOD_LABELS,
                reference=reference,
                title=f"{results['task']}: training episodes of each trained method",
            )
        )
    return files
