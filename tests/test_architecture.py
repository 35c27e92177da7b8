"""The house plan of ARCHITECTURE.md, checked on the source: the import graph has no cycle, neither
of modules (counting imports at module level and inside functions) nor of packages (each package
taken as one node), nothing outside `cli/` imports `cli/`, the planner knows nothing of the study
around it and the analysis nothing of either, and each room of the map imports only rooms above
it. `python tests/test_architecture.py` prints the counts (modules, packages, rooms, floors,
arrows between rooms, arrows up, cycles)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from commplan_study.registry import BUILTIN_DOMAINS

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
                targets = [
                    f"{node.module}.{a.name}"
                    if f"{node.module}.{a.name}" in modules
                    else node.module
                    for a in node.names
                ]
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


def collapse(
    graph: dict[str, set[str]], depth: int, packages: set[str] | None = None
) -> dict[str, set[str]]:
    """The graph with every package of `depth` dotted parts taken as one node (its modules and
    subpackages inside it): a cycle here that is none among modules runs through packages."""
    packages = _packages() if packages is None else packages

    def node(m: str) -> str:
        head = ".".join(m.split(".")[:depth])
        return head if head in packages and (m == head or m.startswith(head + ".")) else m

    out: dict[str, set[str]] = {}
    for m, ts in graph.items():
        out.setdefault(node(m), set()).update(node(t) for t in ts)
    for v, ts in out.items():
        ts.discard(v)
    for ts in list(out.values()):
        for t in ts:
            out.setdefault(t, set())
    return out


def _packages() -> set[str]:
    return {name for name, path in _modules().items() if path.name == "__init__.py"}


def package_cycles(graph: dict[str, set[str]], packages: set[str]) -> list[list[str]]:
    """The cycles of `collapse` at every depth of package."""
    depths = sorted({p.count(".") + 1 for p in packages})
    return [c for d in depths for c in cycles(collapse(graph, d, packages))]


def test_the_import_graph_has_no_cycle():
    assert cycles(import_graph()) == []


def test_the_package_graph_has_no_cycle():
    assert package_cycles(import_graph(), _packages()) == []


def test_a_package_cycle_fails_the_check(tmp_path):
    """p.a.x imports p.b.y and p.b.z imports p.a.w: no module cycle, a cycle of p.a and p.b."""
    files = {
        "p/__init__.py": "",
        "p/a/__init__.py": "",
        "p/b/__init__.py": "",
        "p/a/x.py": "import p.b.y\n",
        "p/a/w.py": "",
        "p/b/y.py": "",
        "p/b/z.py": "from p.a import w\n",
    }
    modules = {}
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        parts = rel.removesuffix(".py").split("/")
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = import_graph(modules)
    assert cycles(graph) == []
    assert package_cycles(graph, {"p", "p.a", "p.b"}) == [["p.a", "p.b"]]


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


@pytest.mark.parametrize(
    "layer, above",
    [("planner", ("commplan_study", "analysis")), ("analysis", ("commplan_study", "planner"))],
)
def test_the_planner_and_the_analysis_import_nothing_of_the_study(layer, above):
    graph = import_graph()
    bad = {
        m: sorted(t for t in graph[m] if t.split(".")[0] in above)
        for m in graph
        if m.split(".")[0] == layer
    }
    assert {m: t for m, t in bad.items() if t} == {}


def test_only_the_manifest_speaks_sql():
    """`runner/manifest.py` owns every table and query of study.sqlite: no other module of the
    package imports sqlite3 (a query written elsewhere would have to)."""
    import ast

    users = set()
    for name, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
                if isinstance(node, ast.ImportFrom)
                else []
            )
            if any(n.split(".")[0] == "sqlite3" for n in names):
                users.add(name)
    assert users == {"commplan_study.runner.manifest"}


def test_no_file_names_the_old_design_notes():
    hits = [
        str(p.relative_to(ROOT))
        for p in ROOT.rglob("*")
        if p.is_file()
        and p.suffix in (".py", ".md", ".toml", ".txt", ".cfg")
        and not any(part.startswith(".") for part in p.relative_to(ROOT).parts)
        and "DESIGN" + ".md" in p.read_text(encoding="utf-8", errors="replace")
    ]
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
    # a registered domain needs no row of its own: its two folders (planner/NAME and
    # commplan_study/domains/NAME) are a room below every other, where the map has none for them
    named = {p for room in rooms for p in room}
    for prefixes in OTHER_DOMAINS.values():
        rooms.append([p for p in prefixes if p not in named])
    return rooms


def test_each_room_imports_only_rooms_above_it_in_the_map():
    rooms = _rooms_of_the_map()

    rank = _rank_of(rooms)
    graph = import_graph()
    unmapped = sorted(
        m
        for m in graph
        if rank(m) is None and m.count(".") > 0 and not m.endswith("__main__") and graph[m]
    )  # an empty __init__ is no room
    assert unmapped == [], "modules in no room of ARCHITECTURE.md"
    upward = sorted(
        (m, t)
        for m, ts in graph.items()
        for t in ts
        if rank(m) is not None and rank(t) is not None and rank(t) > rank(m)
    )
    assert upward == []


def _rank_of(rooms: list[list[str]]):
    def rank(module: str) -> int | None:
        best = None
        for i, prefixes in enumerate(rooms):
            for p in prefixes:
                if (module == p or module.startswith(p + ".")) and (
                    best is None or len(p) > len(best[1])
                ):
                    best = (i, p)
        return None if best is None else best[0]

    return rank


# --- domains (issue 44) -----------------------------------------------------------------------

# what is the kitchen's: its two folders, as every domain's (its person, recorded and live
# readers, environment, default models, robots, drawing and learning of its human model moved
# into commplan_study/domains/kitchen/ with issue 44)
KITCHEN = ("planner.kitchen", "commplan_study.domains.kitchen")
# every other domain of this tree (`commplan_study.registry.BUILTIN_DOMAINS`): its two folders
OTHER_DOMAINS = {
    name: (f"planner.{name}", package)
    for name, package in BUILTIN_DOMAINS.items()
    if name != "kitchen"
}
# the generic modules that still import something of the kitchen: none since the move of issue
# 44 finished. This list may only shrink (a module that stops naming the kitchen leaves it); a
# generic module new to it fails the test.
STILL_NAMING_THE_KITCHEN: set[str] = set()  # empty: none is left


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_another_domain_imports_the_generic_modules_and_nothing_of_the_kitchen():
    graph = import_graph()
    for name, prefixes in OTHER_DOMAINS.items():
        modules = [m for m in graph if _within(m, prefixes)]
        assert modules, f"the {name} domain has no modules"
        wrong = {m: sorted(t for t in graph[m] if _within(t, KITCHEN)) for m in modules}
        assert {m: t for m, t in wrong.items() if t} == {}, f"{name} imports the kitchen"


def test_no_generic_module_newly_imports_a_domain():
    """No module outside the domains imports another domain's packages, and the generic
    modules that import the kitchen are those of the list, which only shrinks."""
    graph = import_graph()
    domains = [p for ps in OTHER_DOMAINS.values() for p in ps]
    generic = [
        m
        for m in graph
        if not _within(m, KITCHEN) and not _within(m, domains) and m != "commplan_study.domains"
    ]
    assert {m for m in generic if any(_within(t, domains) for t in graph[m])} == set()
    naming = {m for m in generic if any(_within(t, KITCHEN) for t in graph[m])}
    assert naming <= STILL_NAMING_THE_KITCHEN, f"new: {sorted(naming - STILL_NAMING_THE_KITCHEN)}"
    gone = STILL_NAMING_THE_KITCHEN - naming
    assert not gone, f"no longer naming the kitchen, take them off the list: {sorted(gone)}"


def test_the_budget_travels_in_the_protocols_words():
    """`[planner.budget]`'s `trials` and `time_s` are the words from the TOML to the search
    (`planner.solver.settings.Budget`): no module says T_max, and what a budget is (exactly one
    of them) is said once, in Budget."""
    sources = {m: p.read_text(encoding="utf-8") for m, p in _modules().items()}
    assert [m for m, text in sources.items() if "T_max" in text] == []
    rule = "exactly one of 'trials'"
    assert [m for m, text in sources.items() if rule in text] == ["planner.solver.settings"]


def counts() -> dict[str, int]:
    """The house in numbers: modules, packages, the map's rooms, the floors they stand on (a room
    is one floor above the highest room it imports), arrows between rooms, arrows to a room
    lower in the map (up), and module and package cycles."""
    graph, packages, rooms = import_graph(), _packages(), _rooms_of_the_map()
    rank = _rank_of(rooms)
    arrows = {
        (rank(m), rank(t))
        for m, ts in graph.items()
        for t in ts
        if rank(m) is not None and rank(t) is not None and rank(m) != rank(t)
    }
    floor: dict[int, int] = {}

    def level(r: int, seen=()) -> int:
        if r not in floor:
            below = [b for a, b in arrows if a == r and b not in seen]
            floor[r] = 1 + max((level(b, seen + (r,)) for b in below), default=-1)
        return floor[r]

    for r in range(len(rooms)):
        level(r)
    return {
        "modules": len(graph),
        "packages": len(packages),
        "rooms": len(rooms),
        "floors": 1 + max(floor.values(), default=-1),
        "arrows": len(arrows),
        "arrows up": sum(1 for a, b in arrows if b > a),
        "module cycles": len(cycles(graph)),
        "package cycles": len(package_cycles(graph, packages)),
    }


if __name__ == "__main__":
    for key, value in counts().items():
        print(f"{key}: {value}")


def test_every_package_is_shipped():
    """pyproject.toml's `packages` are every package of the tree: a wheel ships only those (a
    regular install had no `pipeline` and no domains while an editable one hid it)."""
    import tomllib

    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for pkg in PACKAGES
        for p in (ROOT / pkg).rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert found | {"commplan_study.protocols"} == listed
