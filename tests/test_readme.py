"""The README's demo table is the one `rq demo` wrote (benchmarks/results/demo/report.md), not
typed by hand: they cannot drift apart."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _table(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("|")]


def test_the_readme_demo_table_is_the_demos_own():
    readme = (REPO / "README.md").read_text()
    start, end = readme.index("<!-- demo-table -->"), readme.index("<!-- /demo-table -->")
    shown = _table(readme[start:end])
    report = (REPO / "benchmarks" / "results" / "demo" / "report.md").read_text()
    results = report[report.index("## Results") : report.index("## Learning curves")]
    assert shown and shown == _table(results)
