"""The house plan of ARCHITECTURE.md, checked on the source: the import graph of the package has no
cycle (counting imports at module level and inside functions), nothing outside `cli/` imports
`cli/`, and the planner knows nothing of the study around it."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "commplan_study", "analysis")


def _modules() -> dict[str, Path]:
    """Every module of the shipped packages, by dotted name (a package by its __init__)."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def import_graph(modules: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """module -> the package modules it imports anywhere in its source. `from a.b import c` is an
    import of a.b.c when that is a module, else of a.b."""
    modules = modules or _modules()
    graph = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules
                           else node.module for a in node.names]
            for t in targets:
                while t and t not in modules:  # `import a.b.c` of a name inside a.b
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_has_no_cycle():
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_imports_inside_functions(tmp_path):
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "a.py").write_text("def f():\n    from p import b\n")
    (tmp_path / "p" / "b.py").write_text("import p.a\n")
    graph = import_graph({"p.a": tmp_path / "p" / "a.py", "p.b": tmp_path / "p" / "b.py"})
    assert graph == {"p.a": {"p.b"}, "p.b": {"p.a"}} and cycles(graph) == [["p.a", "p.b"]]


def test_nothing_outside_cli_imports_cli():
    graph = import_graph()
    cli = {m for m in graph if m == "commplan_study.cli" or m.startswith("commplan_study.cli.")}
    assert cli, "no cli package found"
    offenders = {m: sorted(graph[m] & cli) for m in graph if m not in cli and graph[m] & cli}
    assert offenders == {}


@pytest.mark.parametrize("layer, above", [("planner", ("commplan_study", "analysis"))])
def test_the_planner_imports_nothing_above_it(layer, above):
    graph = import_graph()
    bad = {m: sorted(t for t in graph[m] if t.split(".")[0] in above)
           for m in graph if m.split(".")[0] == layer}
    assert {m: t for m, t in bad.items() if t} == {}


def test_no_file_names_the_old_design_notes():
    hits = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
            if p.is_file() and p.suffix in (".py", ".md", ".toml", ".txt", ".cfg")
            and not any(part.startswith(".") for part in p.relative_to(ROOT).parts)
            and "DESIGN" + ".md" in p.read_text(encoding="utf-8", errors="replace")]
    assert hits == []
    assert (ROOT / "ARCHITECTURE.md").is_file()


def _rooms_of_the_map() -> list[list[str]]:
    """The rooms of ARCHITECTURE.md's table, in its order, each as its module path prefixes."""
    import re

    text = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    section = text.split("## Rooms", 1)[1].split("\n## ", 1)[0]
    rooms = []
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        names = re.findall(r"`([^`]+)`", line.split("|")[1])
        base = names[0].rpartition("/")[0]
        paths = [n if "/" in n else f"{base}/{n}" for n in names]
        rooms.append([p.removesuffix(".py").rstrip("/").replace("/", ".") for p in paths])
    return rooms


def test_each_room_imports_only_rooms_above_it_in_the_map():
    rooms = _rooms_of_the_map()

    def rank(module: str) -> int | None:
        best = None
        for i, prefixes in enumerate(rooms):
            for p in prefixes:
                if module == p or module.startswith(p + "."):
                    if best is None or len(p) > len(best[1]):
                        best = (i, p)
        return None if best is None else best[0]

    graph = import_graph()
    unmapped = sorted(m for m in graph if rank(m) is None and m.count(".") > 0
                      and not m.endswith("__main__") and graph[m])  # an empty __init__ is no room
    assert unmapped == [], "modules in no room of ARCHITECTURE.md"
    upward = sorted((m, t) for m, ts in graph.items() for t in ts
                    if rank(m) is not None and rank(t) is not None and rank(t) > rank(m))
    assert upward == []
