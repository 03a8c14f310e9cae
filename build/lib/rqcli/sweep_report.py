"""The basic-vs-add-on front of a sweep over omega': statistics, the knee, front.md and front.png.

Each sweep point is one omega' (and its alpha_hat), trained with several seeds and evaluated on
the same episodes. Per point and seed: the basic return, the success rate and the add-on return
per step (``addon_return / length``: the add-on's rate, comparable across episode lengths). Over
seeds: the mean and a 95 % percentile-bootstrap interval of the mean (rliable's estimator for
one task: resample the seeds). The knee is the Pareto point (no other point better on both axes)
farthest from the chord between the two ends of the front (Kneedle, on axes scaled to [0, 1]):
past it, more add-on costs more basic return per unit than before it. The knee is geometry and
can land on a point that lost the task; the point to pick is ``best_kept``: the most add-on per
step among the points that kept the task in every seed (success and basic return within
rq customize's "kept the task?" thresholds of the prior's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rqcli.io_utils import atomic_output
from rqcli.task_kept import BASIC_DROP, SUCCESS_DROP

CONFIDENCE = 0.95
REPS = 2000


def mean_interval(values: Sequence[float], reps: int = REPS, seed: int = 0) -> dict[str, Any]:
    """Mean of per-seed values and its percentile-bootstrap CONFIDENCE interval."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return {"mean": None, "ci": [None, None], "n": 0}
    if x.size == 1:
        return {"mean": float(x[0]), "ci": [float(x[0]), float(x[0])], "n": 1}
    rng = np.random.default_rng(seed)
    means = rng.choice(x, size=(reps, x.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(means, [50 * (1 - CONFIDENCE), 100 - 50 * (1 - CONFIDENCE)])
    return {"mean": float(x.mean()), "ci": [float(lo), float(hi)], "n": int(x.size)}


def point_values(summary: Mapping[str, Any]) -> dict[str, float | None]:
    """One evaluation summary -> basic return, success, add-on return and add-on per step."""
    length = (summary.get("length") or {}).get("mean") or 0.0
    addon = (summary.get("addon_return") or {}).get("mean")
    return {
        "basic_return": (summary.get("basic_return") or {}).get("mean"),
        "success": summary.get("success_rate"),
        "addon_return": addon,
        "addon_per_step": addon / length if addon is not None and length else None,
    }


def knee_index(xs: Sequence[float], ys: Sequence[float]) -> int | None:
    """Kneedle: the index farthest above the chord from the first to the last point (axes
    scaled to [0, 1]); None for fewer than 3 points or a flat front."""
    if len(xs) < 3:
        return None
    x, y = np.asarray(xs, dtype=float), np.asarray(ys, dtype=float)
    span_x, span_y = np.ptp(x), np.ptp(y)
    if span_x == 0 or span_y == 0:
        return None
    xn, yn = (x - x.min()) / span_x, (y - y.min()) / span_y
    (x0, y0), (x1, y1) = (xn[0], yn[0]), (xn[-1], yn[-1])
    # signed distance to the chord; the knee bulges toward more add-on AND more basic return
    dist = ((x1 - x0) * (yn - y0) - (y1 - y0) * (xn - x0)) / math.hypot(x1 - x0, y1 - y0)
    inner = dist[1:-1]
    if not len(inner):
        return None
    best = int(np.argmax(np.abs(inner))) + 1
    return best if abs(dist[best]) > 1e-9 else None


def pareto_front(rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """The points no other point beats on both add-on per step and basic return (means),
    sorted by add-on per step: the front the knee is looked for on."""
    usable = [
        r
        for r in rows
        if r["addon_per_step"]["mean"] is not None and r["basic_return"]["mean"] is not None
    ]

    def xy(r):
        return r["addon_per_step"]["mean"], r["basic_return"]["mean"]

    kept = [
        r
        for r in usable
        if not any(xy(o)[0] >= xy(r)[0] and xy(o)[1] >= xy(r)[1] and xy(o) != xy(r) for o in usable)
    ]
    return sorted(kept, key=lambda r: xy(r)[0])


def kept_in_every_seed(row: Mapping[str, Any], prior: Mapping[str, Any]) -> bool:
    """The point's worst seed keeps the task: success at most SUCCESS_DROP below the prior's
    and basic return at most BASIC_DROP x |prior's| below it (rq customize's warning lines)."""
    worst = row.get("worst") or {}
    if worst.get("basic_return") is None:
        return False
    basic = prior["basic_return"]
    if basic is not None and worst["basic_return"] < basic - BASIC_DROP * abs(basic):
        return False
    if prior.get("success") is not None:
        return (
            worst.get("success") is not None and worst["success"] >= prior["success"] - SUCCESS_DROP
        )
    return True


def best_kept(rows: Sequence[Mapping[str, Any]], prior: Mapping[str, Any] | None) -> float | None:
    """omega' of the point with the most add-on per step (mean over seeds) among those that kept
    the task in every seed; None without a prior or when no point kept it."""
    if prior is None:
        return None
    kept = [
        r for r in rows if r["addon_per_step"]["mean"] is not None and kept_in_every_seed(r, prior)
    ]
    if not kept:
        return None
    return max(kept, key=lambda r: r["addon_per_step"]["mean"])["omega_prime"]


def build_front(
    points: Sequence[Mapping[str, Any]],
    prior: Mapping[str, Any] | None,
    full: Sequence[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """``points``: one dict per (omega', seed) with ``omega_prime``, ``alpha_hat``, ``seed`` and
    the evaluation ``summary``; ``prior``: the prior's summary; ``full``: RL-full summaries."""
    by_w: dict[float, list[Mapping[str, Any]]] = {}
    for p in points:
        by_w.setdefault(float(p["omega_prime"]), []).append(p)
    rows = []
    for w in sorted(by_w):
        runs = by_w[w]
        vals = [point_values(r["summary"]) for r in runs]
        row = {
            "omega_prime": w,
            "alpha_hat": runs[0].get("alpha_hat"),
            "label": runs[0].get("label"),
            "seeds": [r["seed"] for r in runs],
        }
        for key in ("basic_return", "success", "addon_return", "addon_per_step"):
            row[key] = mean_interval([v[key] for v in vals if v[key] is not None])
        row["worst"] = {  # the worst seed: what "kept the task in every seed" is judged on
            key: min((v[key] for v in vals if v[key] is not None), default=None)
            for key in ("basic_return", "success")
        }
        rows.append(row)
    out: dict[str, Any] = {"confidence": CONFIDENCE, "points": rows, "knee": None}
    if prior is not None:
        out["prior"] = point_values(prior)
    out["best_kept"] = best_kept(rows, out.get("prior"))
    front = pareto_front(rows)
    out["pareto"] = [r["omega_prime"] for r in front]
    k = knee_index(
        [r["addon_per_step"]["mean"] for r in front], [r["basic_return"]["mean"] for r in front]
    )
    if k is not None:
        out["knee"] = front[k]["omega_prime"]
    if full:
        vals = [point_values(s) for s in full]
        out["full"] = {
            key: mean_interval([v[key] for v in vals if v[key] is not None])
            for key in ("basic_return", "success", "addon_return", "addon_per_step")
        }
    return out


def _fmt(stat: Mapping[str, Any] | None, digits: int = 3, pct: bool = False) -> str:
    if not stat or stat.get("mean") is None:
        return "-"
    scale = 100.0 if pct else 1.0
    lo, hi = stat["ci"]
    unit = "%" if pct else ""
    return f"{scale * stat['mean']:.{digits}g}{unit} [{scale * lo:.{digits}g}, {scale * hi:.{digits}g}]"


def front_markdown(front: Mapping[str, Any], title: str, settings_lines: Sequence[str]) -> str:
    lines = [f"# {title}", "", *settings_lines, ""]
    lines += [
        "| omega' | alpha_hat | seeds | success | basic return | add-on per step | add-on return |",
        "|---|---|---|---|---|---|---|",
    ]
    prior = front.get("prior")
    if prior:
        success = "-" if prior["success"] is None else f"{100 * prior['success']:.1f}%"
        lines.append(
            f"| prior | - | - | {success} | "
            f"{prior['basic_return']:.4g} | {prior['addon_per_step']:.4g} | {prior['addon_return']:.4g} |"
        )
    for r in front["points"]:
        marks = " **(knee)**" if front.get("knee") == r["omega_prime"] else ""
        if front.get("best_kept") == r["omega_prime"]:
            marks += " **(best, task kept)**"
        label = f"{r['omega_prime']:.4g}" + (f" ({r['label']})" if r.get("label") else "") + marks
        lines.append(
            f"| {label} | {r['alpha_hat']} | {len(r['seeds'])} | {_fmt(r['success'], 3, pct=True)} | "
            f"{_fmt(r['basic_return'], 4)} | {_fmt(r['addon_per_step'])} | {_fmt(r['addon_return'], 4)} |"
        )
    full = front.get("full")
    if full:
        lines.append(
            f"| RL full (r + r_R) | - | {full['basic_return']['n']} | {_fmt(full['success'], 3, pct=True)} | "
            f"{_fmt(full['basic_return'], 4)} | {_fmt(full['addon_per_step'])} | {_fmt(full['addon_return'], 4)} |"
        )
    lines += [
        "",
        f"Mean over seeds [{int(100 * front['confidence'])} % percentile-bootstrap interval over "
        "seeds]. Add-on per step = add-on return / episode length. The knee: among the points no "
        "other point beats on both axes, the one farthest from the chord between the two ends "
        "(axes scaled to [0, 1]). Best, task kept: the most add-on per step among the points "
        f"whose every seed kept success within {100 * SUCCESS_DROP:.0f} points and basic return "
        f"within {100 * BASIC_DROP:.0f} % of the prior's"
        + ("" if front.get("best_kept") is not None else " (none did)")
        + ".",
    ]
    return "\n".join(lines) + "\n"


def front_plot(front: Mapping[str, Any], path: str | Path, title: str) -> Path:
    """Basic return against add-on per step: one point per omega' with 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in front["points"] if r["addon_per_step"]["mean"] is not None]
    fig, ax = plt.subplots(figsize=(7, 4.8), dpi=120)
    xs = [r["addon_per_step"]["mean"] for r in rows]
    ys = [r["basic_return"]["mean"] for r in rows]
    xerr = np.array(
        [
            [x - r["addon_per_step"]["ci"][0], r["addon_per_step"]["ci"][1] - x]
            for x, r in zip(xs, rows, strict=True)
        ]
    ).T
    yerr = np.array(
        [
            [y - r["basic_return"]["ci"][0], r["basic_return"]["ci"][1] - y]
            for y, r in zip(ys, rows, strict=True)
        ]
    ).T
    ax.plot(xs, ys, "-", color="#888888", lw=1, zorder=1)
    ax.errorbar(
        xs,
        ys,
        xerr=xerr,
        yerr=yerr,
        fmt="o",
        color="#1f77b4",
        capsize=3,
        zorder=2,
        label="residual, one point per omega'",
    )
    for x, y, r in zip(xs, ys, rows, strict=True):
        ax.annotate(
            f"ω'={r['omega_prime']:.3g}",
            (x, y),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
        )
    # (x, y, marker style, legend label) of each marked point; each drawn only when present
    marks = []
    for key, style, label in (
        ("knee", dict(s=260, facecolors="none", edgecolors="#d62728", lw=2), "knee"),
        (
            "best_kept",
            dict(marker="D", s=120, facecolors="none", edgecolors="#9467bd", lw=2),
            "best, task kept (every seed)",
        ),
    ):
        if front.get(key) is not None:
            r = next(r for r in rows if r["omega_prime"] == front[key])
            marks.append((r["addon_per_step"]["mean"], r["basic_return"]["mean"], style, label))
    prior = front.get("prior")
    if prior and prior.get("addon_per_step") is not None:
        style = dict(marker="*", s=180, color="black")
        marks.append((prior["addon_per_step"], prior["basic_return"], style, "prior"))
    full = front.get("full")
    if full and full["addon_per_step"]["mean"] is not None:
        style = dict(marker="s", s=70, color="#2ca02c")
        xy = (full["addon_per_step"]["mean"], full["basic_return"]["mean"])
        marks.append((*xy, style, "RL full (r + r_R)"))
    for x, y, style, label in marks:
        ax.scatter([x], [y], zorder=3, label=label, **style)
    ax.set_xlabel("add-on reward per step (higher: more customized)")
    ax.set_ylabel("basic return per episode")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return path
