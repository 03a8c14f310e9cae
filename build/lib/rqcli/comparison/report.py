"""What a comparison writes: the ``results.json`` dict, ``results.md`` and the plots.

``results.md`` is shaped like appendix Table 6: one row per method, the basic-task columns
(success rate, basic return), the add-on columns (the task's metrics, add-on return) and the
total return; each cell is ``mean ± std`` rounded to two significant digits of the std, the
best value per column in bold. With >= 3 seeds an IQM section follows (:mod:`rqcli.comparison.stats`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rqcli.comparison.methods import METHOD_LABELS, method_kind
from rqcli.comparison.stats import aggregate, iqm_section
from rqcli.comparison.units import Unit, read_json
from rqcli.io_utils import atomic_write_json, atomic_write_text

LOWER_IS_BETTER = frozenset({"abs_x", "n_neg", "violations"})
NO_BEST = frozenset({"mean_x"})  # descriptive metrics: neither direction is better
PERCENT_KEYS = frozenset({"success_rate", "no_violation", "right_lane_share"})


# ---- results.json --------------------------------------------------------------------------
def metric_keys(task) -> list[str]:
    """Every summary key a comparison aggregates: the standard ones, then the task's metrics."""
    return [
        "success_rate",
        "basic_return",
        "addon_return",
        "total_return",
        "length",
        *(m.name for m in task.metrics),
    ]


def columns(task) -> list[dict[str, Any]]:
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


def _method_entry(
    method: str,
    settings: Mapping[str, Any],
    units: Sequence[Unit],
    done: Mapping[Unit, dict],
    keys: Sequence[str],
) -> dict[str, Any]:
    """results.json's ``results[method]``: label, kind, its finished units, their aggregate."""
    mine = [u for u in units if u.method == method and u in done]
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
    label = METHOD_LABELS.get(method, method)
    if method == "mcts" and (settings.get("mcts") or {}).get("max_steps"):
        label += f" (episodes cut at {settings['mcts']['max_steps']} steps)"
    return {
        "label": label,
        "kind": method_kind(method),
        "per_seed": per_seed,
        "aggregate": aggregate([p["summary"] for p in per_seed], keys) if per_seed else {},
    }


def build_results(
    task_obj,
    methods: Sequence[str],
    settings: Mapping[str, Any],
    units: Sequence[Unit],
    done: Mapping[Unit, dict],
    iqm: bool,
) -> dict[str, Any]:
    """The ``results.json`` dict from the finished units (``iqm``: add the IQM section)."""
    keys = metric_keys(task_obj)
    per = {m: _method_entry(m, settings, units, done, keys) for m in methods}
    return {
        "task": task_obj.name,
        "methods": list(methods),
        "settings": dict(settings),
        "metric_keys": keys,
        "columns": columns(task_obj),
        "lower_is_better": sorted(k for k in keys if k in LOWER_IS_BETTER),
        "results": per,
        "iqm": iqm_section(per, methods) if iqm else None,
    }


# ---- results.md ----------------------------------------------------------------------------
def _decimals(std: float | None) -> int | None:
    """Decimals that show two significant digits of ``std`` (None: no usable std)."""
    if std is None or not math.isfinite(std) or std <= 0:
        return None
    return int(min(6, max(0, 1 - math.floor(math.log10(std)))))


def _fmt(x: float | None, percent: bool = False, decimals: int | None = None) -> str:
    """``x`` with ``decimals`` decimals (None: 4 significant digits); a rate as a percentage."""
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
    """The methods with the best mean in ``col`` (none when fewer than two or all are equal)."""
    vals = {m: results[m]["aggregate"].get(col["key"], {}).get("mean") for m in methods}
    vals = {m: v for m, v in vals.items() if v is not None}
    if len(vals) < 2 or col["key"] in NO_BEST:
        return set()
    target = min(vals.values()) if col["lower_is_better"] else max(vals.values())
    best = {m for m, v in vals.items() if math.isclose(v, target, rel_tol=1e-9, abs_tol=1e-12)}
    return (
        set() if len(best) == len(vals) else best
    )  # all equal (e.g. 100 % success): nothing stands out


def _settings_lines(s: Mapping[str, Any]) -> list[str]:
    """The bullet list of what was compared and how."""
    lines = [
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
    return lines


def _table_lines(
    per: Mapping[str, Any], methods: Sequence[str], cols: Sequence[Mapping]
) -> list[str]:
    """The Table-6 table and its footnotes; † marks a one-run row (std over episodes)."""
    header = ["Method", "Runs"] + [
        f"{c['group']}: {c['label']}{' ↓' if c['lower_is_better'] else ''}" for c in cols
    ]
    lines = [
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
    return lines


def _iqm_lines(per: Mapping[str, Any], iqm: Mapping[str, Any]) -> list[str]:
    """The IQM section: one row per eligible method, ``IQM [CI lo, CI hi]`` per return."""
    lines = [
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
    return lines


def results_markdown(results: Mapping[str, Any]) -> str:
    """``results.md``: settings, the Table-6-shaped table (best per column in bold), the IQM section."""
    per = results["results"]
    methods = [m for m in results["methods"] if per.get(m, {}).get("aggregate")]
    pending = [m for m in results["methods"] if m not in methods]
    lines = [f"# rq compare: {results['task']}", ""]
    lines += _settings_lines(results["settings"])
    lines.append("")
    lines += _table_lines(per, methods, results["columns"])
    if pending:
        lines.append(f"Not finished yet: {', '.join(METHOD_LABELS.get(m, m) for m in pending)}.")
    iqm = results.get("iqm")
    if iqm and iqm.get("methods"):
        lines += _iqm_lines(per, iqm)
    lines.append("")
    return "\n".join(lines)


# ---- files ---------------------------------------------------------------------------------
def write_tables(results: dict[str, Any], out: Path) -> dict[str, str]:
    """Write ``results.md`` and ``results.json`` (with ``files``); returns those two paths."""
    md = atomic_write_text(out / "results.md", results_markdown(results))
    files = {"results_json": str(out / "results.json"), "results_md": str(md)}
    atomic_write_json(out / "results.json", {**results, "files": files})
    return files


def _prior_on_curve_episodes(units: Sequence[Unit], done: Mapping[Unit, dict]) -> dict | None:
    """The prior's mean returns over the first n evaluation episodes, n being the curves'
    episodes per evaluation (the same seeds), or None when either is unknown."""
    import yaml

    trained = [u for u in units if u.trained and u in done]
    prior = [u for u in units if u.method == "prior" and u in done]
    if not trained or not prior or not (trained[0].dir / "config.yaml").exists():
        return None
    n = yaml.safe_load((trained[0].dir / "config.yaml").read_text()).get("eval_curve_episodes")
    episodes = (read_json(prior[0].dir / "eval.json") or {}).get("episodes") or []
    if not n or len(episodes) < n:
        return None
    first = sorted(episodes, key=lambda e: e["seed"])[:n]
    out = {k: sum(e[k] for e in first) / n for k in ("basic_return", "addon_return")}
    return {**out, "episodes": n}


def write_plots(
    results: dict[str, Any], units: Sequence[Unit], done: Mapping[Unit, dict], out: Path
) -> dict[str, str]:
    """``bars.png``, ``scatter.png`` and (when a trained run logged episodes) ``curves.png``."""
    from rqcli.comparison.plots import bars_plot, curves_plot, scatter_plot
    from rqcli.eval_curve import CURVE_FILE
    from rqcli.runs import read_curve

    files = {
        "bars": str(bars_plot(results, out / "bars.png")),
        "scatter": str(scatter_plot(results, out / "scatter.png")),
    }
    # periodic deterministic evaluations on the same episodes when the runs have them
    # (eval_curve.csv), else the training episodes (learning_curve.csv)
    curves: dict[str, list[list[dict]]] = {}
    evaluated = all((u.dir / CURVE_FILE).exists() for u in units if u.trained and u in done)
    for u in units:
        if u.trained and u in done:
            rows = read_curve(u.dir / (CURVE_FILE if evaluated else "learning_curve.csv"))
            if rows:
                curves.setdefault(u.method, []).append(rows)
    if curves:
        reference = None
        prior_agg = results["results"].get("prior", {}).get("aggregate")
        if prior_agg:
            reference = {
                "prior": {k: prior_agg[k]["mean"] for k in ("basic_return", "addon_return")}
            }
        n_eval = len(curves[next(iter(curves))][0]) if evaluated else 0
        same = _prior_on_curve_episodes(units, done) if evaluated else None
        if same is not None:  # the prior on the very episodes of the curves
            reference = {f"prior ({same.pop('episodes')} episodes)": same}
        title = (
            f"{results['task']}: deterministic evaluations during training ({n_eval} points)"
            if evaluated
            else f"{results['task']}: training episodes of each trained method"
        )
        files["curves"] = str(
            curves_plot(
                curves,
                out / "curves.png",
                labels=METHOD_LABELS,
                reference=reference,
                window=1 if evaluated else 20,
                per="evaluation" if evaluated else "training episode",
                title=title,
            )
        )
    return files
