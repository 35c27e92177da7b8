"""Every third-party import of the shipped code is declared in pyproject.toml.

A machine keeps what was installed on it by hand, so an import can work here and fail on a new
machine (numba did): this test reads the declaration, not what happens to be installed. It parses
every module of the packages that pyproject.toml ships (imports at module level and inside
functions), maps each third-party top-level name to the distribution that provides it, and names
the file and line of every import whose distribution is declared nowhere.
"""

from __future__ import annotations

import ast
import importlib.metadata as md
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# import name -> distribution, for names that are not installed here (and so cannot be looked up)
ALIASES = {
    "rerun": "rerun-sdk",
    "rerun_cli": "rerun-sdk",
    "pomdp_py": "pomdp-py",
    "yaml": "pyyaml",
    "PIL": "pillow",
    "sklearn": "scikit-learn",
}


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement_name(req: str) -> str:
    return _norm(re.split(r"[ ;<>=!~\[(@]", req.strip(), maxsplit=1)[0])


def _declared(project: dict) -> tuple[set[str], dict[str, set[str]]]:
    """(runtime distributions, {extra: distributions}); `dask[distributed]` also declares distributed."""

    def names(reqs):
        out = set()
        for r in reqs:
            out.add(_requirement_name(r))
            extras = re.search(r"\[([^\]]+)\]", r.split(";")[0])
            if extras and _requirement_name(r) == "dask" and "distributed" in extras.group(1):
                out.add("distributed")
        return out

    runtime = names(project.get("dependencies", []))
    extras = {k: names(v) for k, v in project.get("optional-dependencies", {}).items()}
    return runtime, extras


def _imports(path: Path):
    """(line, top-level name) of every absolute import in a module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module.split(".")[0]


def undeclared_imports(pyproject_text: str, root: Path = ROOT) -> list[str]:
    """'file:line: import X (distribution D) is not declared' for every undeclared import."""
    config = tomllib.loads(pyproject_text)
    runtime, extras = _declared(config["project"])
    declared = runtime.union(*extras.values())
    own = {p.split(".")[0] for p in config["tool"]["setuptools"]["packages"]}
    installed = md.packages_distributions()
    problems = []
    for package in sorted(own):
        for path in sorted((root / package).rglob("*.py")):
            for line, name in _imports(path):
                if name in own or name in sys.stdlib_module_names or name == "__future__":
                    continue
                dists = {_norm(d) for d in installed.get(name, [])} or {
                    _norm(ALIASES.get(name, name))
                }
                if not dists & declared:
                    problems.append(
                        f"{path.relative_to(root)}:{line}: import {name} "
                        f"(distribution {', '.join(sorted(dists))}) is not declared "
                        f"in pyproject.toml"
                    )
    return problems


def test_every_import_is_declared():
    problems = undeclared_imports((ROOT / "pyproject.toml").read_text())
    assert not problems, "\n".join(problems)


def test_the_check_fails_without_numba():
    """The check bites: with numba taken out of the declaration, it names numba's import sites."""
    text = (ROOT / "pyproject.toml").read_text()
    without = re.sub(r'^\s*"numba[^"]*",\n', "", text, flags=re.M)
    assert without != text, "numba is not declared in pyproject.toml"
    problems = undeclared_imports(without)
    assert problems and all("import numba" in p for p in problems)
    assert any(p.startswith(str(Path("planner", "pomdp.py")) + ":") for p in problems)


def test_numba_lower_bound_is_what_is_installed():
    """The declared lower bound is a version the tests run with (not older than the installed one)."""
    text = (ROOT / "pyproject.toml").read_text()
    m = re.search(r'"numba>=([0-9.]+)"', text)
    assert m, "numba has no lower bound in pyproject.toml"
    have = tuple(int(x) for x in md.version("numba").split(".")[:2])
    want = tuple(int(x) for x in m.group(1).split(".")[:2])
    assert have >= want


# The extras: without them, the command that needs one says which to install, in one line, exit 2.
# A child process hides the module (sys.modules[name] = None makes its import fail) and runs the CLI.
_HIDE_AND_RUN = """
import sys
sys.modules[{module!r}] = None
sys.argv = ['commplan-study'] + {argv!r}
from commplan_study.cli import main
sys.exit(main())
"""


@pytest.mark.parametrize(
    "module,argv,extra",
    [
        (
            "distributed",
            ["run", "quick", "--out", "{tmp}/S", "--dask", "tcp://127.0.0.1:1"],
            "dask",
        ),
        ("pomdp_py", ["bench", "planner", "--pomdp-py-people", "1", "--people", "1"], "bench"),
    ],
)
def test_missing_extra_names_it(tmp_path, module, argv, extra):
    argv = [a.format(tmp=tmp_path) for a in argv]
    r = subprocess.run(
        [sys.executable, "-c", _HIDE_AND_RUN.format(module=module, argv=argv)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"commplan-study[{extra}]" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "S").exists()  # nothing half-written
