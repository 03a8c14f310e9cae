"""Pictures of a method comparison (``rq compare``) as PNG files (matplotlib, Agg canvas).

All three take the ``results.json`` dict that :func:`rqcli.comparison.compare` writes (or its
pieces) and write one file atomically:

- :func:`bars_plot`: one panel per column of the results table (success rate, basic return,
  the task's metrics, add-on return, total return); one bar per method at the mean with an
  error bar of the std (over seeds of each seed's mean; over episodes for a one-run method);
- :func:`curves_plot`: basic and add-on return of the training episodes against env steps for
  each trained method: each seed's ``learning_curve.csv`` smoothed with a rolling mean over
  ``window`` episodes, put on a common step grid, then the mean across seeds with a +-1 std
  band (no band with one seed); the prior's evaluation return is drawn as a dashed line;
- :func:`scatter_plot`: basic return against add-on return, one point per (method, seed).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.plots import COLORS, _new_figure, _save

__all__ = ["bars_plot", "curves_plot", "method_colors", "rolling_mean", "scatter_plot", "seed_band"]

# a fixed colour per method, whatever subset is compared
_METHOD_ORDER = ("prior", "residual", "greedy", "kl-reward", "likelihood-reward", "full", "mcts")


def method_colors(methods: Sequence[str]) -> dict[str, str]:
    """method -> colour, stable across plots and runs (known methods keep their colour)."""
    out: dict[str, str] = {}
    extra = 0
    for m in methods:
        if m in _METHOD_ORDER:
            out[m] = COLORS[_METHOD_ORDER.index(m) % len(COLORS)]
        else:
            out[m] = COLORS[(len(_METHOD_ORDER) + extra) % len(COLORS)]
            extra += 1
    return out


def _label(results: Mapping[str, Any], method: str) -> str:
    return results["results"][method].get("label", method)


# ---- bars -------------------------------------------------------------------------------
def bars_plot(results: Mapping[str, Any], out: str | os.PathLike) -> Path:
    """One panel per results-table column, a bar per method (mean, error bar = std)."""
    methods = [m for m in results["methods"] if results["results"].get(m, {}).get("aggregate")]
    columns = results["columns"]
    colors = method_colors(methods)
    n = len(columns)
    ncols = min(n, 3)
    nrows = int(np.ceil(n / ncols))
    fig = _new_figure(figsize=(4.2 * ncols, 3.4 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, col in zip(axes, columns, strict=False):
        key = col["key"]
        means, stds, names, cols = [], [], [], []
        for m in methods:
            agg = results["results"][m]["aggregate"].get(key) or {}
            if agg.get("mean") is None:
                continue
            scale = 100.0 if col.get("percent") else 1.0
            means.append(scale * agg["mean"])
            stds.append(scale * (agg.get("std") or 0.0))
            names.append(_label(results, m))
            cols.append(colors[m])
        x = np.arange(len(means))
        err = np.array([stds, stds], dtype=np.float64).reshape(2, -1)
        if col.get("percent"):  # a rate's error bar stays inside [0, 100] %
            m = np.asarray(means, dtype=np.float64)
            err = np.stack([np.minimum(err[0], m), np.minimum(err[1], 100.0 - m)])
        ax.bar(x, means, yerr=err, color=cols, capsize=4, edgecolor="black", linewidth=0.5)
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        arrow = " (lower is better)" if col.get("lower_is_better") else ""
        unit = " [%]" if col.get("percent") else ""
        ax.set_title(f"{col['label']}{unit}{arrow}", fontsize=9)
        ax.set_ylabel(
            "% of episodes" if col.get("percent") else f"{col['label']} per episode", fontsize=8
        )
        ax.grid(axis="y", alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle(
        f"{results['task']}: mean ± std over seeds (one-run rows: over episodes)", fontsize=10
    )
    return _save(fig, out)


# ---- learning curves ----------------------------------------------------------------------
def rolling_mean(values: Sequence[float], window: int) -> np.ndarray:
    """Trailing rolling mean; the first ``window - 1`` points average what is there so far."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return v
    w = max(1, min(int(window), v.size))
    c = np.cumsum(np.insert(v, 0, 0.0))
    out = np.empty_like(v)
    idx = np.arange(v.size)
    lo = np.maximum(0, idx - w + 1)
    out[:] = (c[idx + 1] - c[lo]) / (idx + 1 - lo)
    return out


def seed_band(
    curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int = 200
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(x, y) per seed -> (grid, mean, std) over seeds on a common step grid.

    The grid spans the steps every seed covers (no extrapolation); if the seeds do not
    overlap, the union, each curve held flat beyond its ends. None without any points.
    """
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return None
    lo = max(float(x[0]) for x, _ in curves)
    hi = min(float(x[-1]) for x, _ in curves)
    if hi <= lo:
        lo = min(float(x[0]) for x, _ in curves)
        hi = max(float(x[-1]) for x, _ in curves)
    grid = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0, ddof=1) if len(ys) > 1 else np.zeros(len(grid))


def curves_plot(
    curves: Mapping[str, Sequence[Sequence[Mapping[str, Any]]]],
    out: str | os.PathLike,
    labels: Mapping[str, str] | None = None,
    reference: Mapping[str, Mapping[str, float]] | None = None,
    window: int = 20,
    keys: Sequence[tuple[str, str]] = (
        ("basic_return", "basic return"),
        ("addon_return", "add-on return"),
    ),
    title: str = "",
    per: str = "training episode",
) -> Path:
    """``curves[method]`` = one list of learning-curve rows per seed (``runs.read_curve``);
    ``per`` names what a row is (``training episode`` or ``evaluation``).

    ``reference[name][key]`` draws a dashed horizontal line (e.g. the prior's eval return).
    """
    labels = labels or {}
    colors = method_colors(list(curves))
    fig = _new_figure(figsize=(6.0 * len(keys), 4.2))
    axes = fig.subplots(1, len(keys), squeeze=False)[0]
    for ax, (key, name) in zip(axes, keys, strict=True):
        for method, seeds in curves.items():
            per_seed = []
            for rows in seeds:
                pts = [
                    (r["timesteps"], r[key])
                    for r in rows
                    if r.get("timesteps") is not None and r.get(key) is not None
                ]
                if not pts:
                    continue
                x = np.asarray([p[0] for p in pts], dtype=np.float64)
                y = rolling_mean([p[1] for p in pts], window)
                per_seed.append((x, y))
            band = seed_band(per_seed)
            if band is None:
                continue
            grid, mean, std = band
            n = len(per_seed)
            ax.plot(
                grid,
                mean,
                color=colors[method],
                label=f"{labels.get(method, method)} ({n} seed{'s' * (n > 1)})",
            )
            if n > 1:
                ax.fill_between(
                    grid, mean - std, mean + std, color=colors[method], alpha=0.2, linewidth=0
                )
        for i, (ref_name, values) in enumerate((reference or {}).items()):
            if values.get(key) is not None:
                ax.axhline(
                    values[key],
                    color="black",
                    linestyle=("--", ":", "-.")[i % 3],
                    linewidth=1,
                    label=f"{ref_name} (eval)",
                )
        ax.set_xlabel("env steps")
        ax.set_ylabel(f"{name} per episode (mean of each {per})")
        smooth = f"rolling mean over {window} episodes; " if window > 1 else ""
        ax.set_title(f"{name} ({smooth}band: ±1 std over seeds)", fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out)


# ---- scatter ------------------------------------------------------------------------------
def scatter_plot(results: Mapping[str, Any], out: str | os.PathLike) -> Path:
    """Basic return (x) against add-on return (y): one point per (method, seed)."""
    methods = [m for m in results["methods"] if results["results"].get(m, {}).get("per_seed")]
    colors = method_colors(methods)
    fig = _new_figure(figsize=(6.5, 4.8))
    ax = fig.subplots()
    for m in methods:
        entry = results["results"][m]
        pts = [
            (r["summary"]["basic_return"]["mean"], r["summary"]["addon_return"]["mean"])
            for r in entry["per_seed"]
            if r["summary"]["basic_return"]["mean"] is not None
            and r["summary"]["addon_return"]["mean"] is not None
        ]
        if not pts:
            continue
        one_run = entry.get("kind") != "trained"
        ax.scatter(
            [p[0] for p in pts],
            [p[1] for p in pts],
            color=colors[m],
            label=_label(results, m),
            marker="*" if one_run else "o",
            s=140 if one_run else 45,
            edgecolor="black",
            linewidth=0.5,
            zorder=3,
        )
    ax.set_xlabel("basic return (mean over evaluation episodes)")
    ax.set_ylabel("add-on return (mean over evaluation episodes)")
    ax.set_title(f"{results['task']}: basic vs add-on, one point per method and seed", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _save(fig, out)
