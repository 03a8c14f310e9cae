"""Shared helpers of the benchmark scripts: resumable stages and markdown tables."""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

# Small MLPs train fastest on one thread, and benchmark jobs share a 2-core machine:
# without this, each process spawns a thread per core and they oversubscribe the CPU.
torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
RUNS = ROOT / "runs"  # git-ignored: models and logs of benchmark runs


def repo_relative(path) -> str:
    """``path`` relative to the repository when it lies inside it, as reports show it."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT.parent)) if p.is_relative_to(ROOT.parent) else str(path)


def repo_relative_text(text: str) -> str:
    """``text`` with this checkout's absolute prefix dropped (a report written by the library)."""
    return text.replace(str(ROOT.parent) + "/", "")


def stage(name: str, path: Path, fn):
    """Run ``fn()`` unless ``path`` (its output) exists; a finished stage is never redone."""
    if Path(path).exists():
        print(f"[skip] {name}: {path} exists")
        return None
    print(f"[run ] {name}")
    t0 = time.time()
    out = fn()
    print(f"[done] {name} in {time.time() - t0:.0f} s")
    return out


def load_json(path: Path, default=None):
    return json.loads(Path(path).read_text()) if Path(path).exists() else default


def fmt(stat: dict | None, digits: int = 2) -> str:
    if not stat or stat.get("mean") is None:
        return "-"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}%"
