"""The shape of the package: no import cycle, no module too big, a thin CLI, the public API.

Imports are read from the source (AST), module level and inside functions alike: an import
inside a function still ties two modules together. Importing ``rqcli.a.b`` also runs
``rqcli/a/__init__.py``, so it counts as an edge to both. ``rqcli/__init__.py`` is a lazy
facade (PEP 562 ``__getattr__``) and is left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "rqcli"
MAX_LINES = 450


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in ROOT.rglob("*.py")}


def _ancestors(name: str) -> set[str]:
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def import_graph() -> dict[str, set[str]]:
    """module -> the rqcli modules importing it runs (explicitly named, plus their packages'
    ``__init__``, except packages the importer is already inside)."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        if name == "rqcli":
            continue
        named: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                named |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                named.add(node.module)  # ``from pkg import sub`` runs pkg too (a lazy one as well)
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    if sub in mods:
                        named.add(sub)
        inside = _ancestors(name) | ({name} if path.name == "__init__.py" else set())
        edges: set[str] = set()
        for target in named:
            if target not in mods:
                continue
            edges.add(target)
            edges |= {a for a in _ancestors(target) if a in mods and a not in inside}
        edges.discard(name)
        edges.discard("rqcli")
        graph[name] = edges
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_checker_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    assert _cycles(import_graph()) == []


def test_no_submodule_imports_its_own_package_facade():
    back_up = [
        (name, target)
        for name, edges in import_graph().items()
        for target in edges
        if target in _ancestors(name)
    ]
    assert back_up == []


@pytest.mark.parametrize("name", sorted(_modules()))
def test_module_size(name):
    lines = len(_modules()[name].read_text().splitlines())
    assert lines <= MAX_LINES, f"{name} has {lines} lines (> {MAX_LINES}): split it by concept"


def test_public_api_imports():
    import rqcli

    for name in (
        "train_prior",
        "customize",
        "evaluate",
        "compare",
        "plan_episodes",
        "load_model",
        "load_prior",
        "load_addon",
        "get_task",
    ):
        assert callable(getattr(rqcli, name)), name
    with pytest.raises(AttributeError):
        rqcli.no_such_entry_point  # noqa: B018
