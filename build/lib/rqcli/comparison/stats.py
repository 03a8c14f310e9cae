"""Statistics of a comparison: per-method aggregates over seeds and rliable IQM intervals.

Per (method, seed): mean and std over the evaluation episodes (:func:`rqcli.evaluation.summarize`).
Per method, across seeds: the mean and the sample std (ddof=1) of each seed's mean
(``std_over: "seeds"``); a method with a single run (``prior``, ``mcts``, or one seed) reports
its std over episodes instead (``std_over: "episodes"``). With >= 3 seeds: the interquartile
mean (IQM, 25 % trimmed mean) of each seed's mean basic and add-on return with a 95 %
percentile stratified-bootstrap CI (rliable's ``get_interval_estimates`` with
``metrics.aggregate_iqm``; runs x 1 task). Where rliable cannot be imported,
:func:`iqm_intervals` computes the same estimate with numpy/scipy and records
``backend: "numpy"`` and why. With 3 seeds the IQM trims nothing (it is the mean).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

IQM_REPS = 2000
IQM_CONFIDENCE = 0.95
IQM_MIN_SEEDS = 3
IQM_KEYS = ("basic_return", "addon_return")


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
    same estimate in numpy (:func:`_numpy_iqm`). Returns ``{"backend", "reps", "confidence",
    "methods": {method: {"iqm", "ci": [lo, hi], "n"}}}`` (plus ``"fallback_reason"``).
    """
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
    out["methods"] = _numpy_iqm(data, reps, confidence, seed)
    return out


def _numpy_iqm(
    data: Mapping[str, np.ndarray], reps: int, confidence: float, seed: int
) -> dict[str, dict[str, Any]]:
    """rliable's estimate without rliable: resample the seeds with replacement ``reps`` times,
    25 % trimmed mean of each resample, CI = the (1 - confidence) / 2 tail percentiles."""
    from scipy.stats import trim_mean

    rng = np.random.default_rng(seed)
    tail = 100.0 * (1.0 - confidence) / 2.0
    methods: dict[str, dict[str, Any]] = {}
    for m, x in data.items():
        n = x.shape[0]
        idx = rng.integers(0, n, size=(int(reps), n))
        boot = trim_mean(x[idx, 0], proportiontocut=0.25, axis=1)
        lo, hi = np.percentile(boot, [tail, 100.0 - tail])
        methods[m] = {
            "iqm": float(trim_mean(x, proportiontocut=0.25, axis=None)),
            "ci": [float(lo), float(hi)],
            "n": int(n),
        }
    return methods


def iqm_section(per: Mapping[str, Mapping[str, Any]], methods: Sequence[str]) -> dict | None:
    """results.json's ``iqm``: basic and add-on return IQMs of the trained methods with
    >= ``IQM_MIN_SEEDS`` seeds (None when there are none). ``per``: results.json's ``results``."""
    eligible = [
        m
        for m in methods
        if per[m]["kind"] == "trained" and len(per[m]["per_seed"]) >= IQM_MIN_SEEDS
    ]
    if not eligible:
        return None
    by_key = {
        k: iqm_intervals({m: per[m]["aggregate"][k]["values"] for m in eligible}) for k in IQM_KEYS
    }
    first = by_key["basic_return"]
    section = {
        "backend": first["backend"],
        "reps": first["reps"],
        "confidence": first["confidence"],
        "scores": "each seed's mean return over the evaluation episodes",
        "methods": {m: {k: by_key[k]["methods"][m] for k in by_key} for m in eligible},
    }
    if "fallback_reason" in first:
        section["fallback_reason"] = first["fallback_reason"]
    return section
