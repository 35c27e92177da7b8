"""The registry of domains (`commplan_study.registry`): the built-in ones, and a domain of a
package of one's own, found by its distribution's entry point with no change to this tree."""

import importlib.metadata
import sys

import pytest

from commplan_study import registry
from commplan_study.design.protocol import builtin_path, load_protocol
from commplan_study.errors import BadInput

MOVERS = "commplan_study.domains.movers"


def _install(tmp_path, entry_points: str, package: str | None = "lab_task"):
    """A distribution `lab-task` on sys.path, as pip leaves one: its dist-info with the entry
    points, and (unless None) its package, a domain of Movers' tables under a name of its own."""
    info = tmp_path / "lab_task-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-task\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(entry_points)
    if package:
        pkg = tmp_path / package
        pkg.mkdir()
        (pkg / "__init__.py").write_text("")
        (pkg / "schema.py").write_text(
            f"from {MOVERS}.schema import HumanModelSection, PopulationSection, TaskSection\n"
        )
        (pkg / "domain.py").write_text(f"from {MOVERS}.domain import DOMAIN\n")


@pytest.fixture
def fresh_registry(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.domains.cache_clear()
    importlib.invalidate_caches()
    yield tmp_path
    registry.domains.cache_clear()
    for name in [m for m in sys.modules if m == "lab_task" or m.startswith("lab_task.")]:
        del sys.modules[name]


def test_the_built_in_domains_are_registered():
    assert registry.domains()["kitchen"] == "commplan_study.domains.kitchen"
    assert registry.domains()["movers"] == MOVERS
    assert registry.get("movers").name == "movers"


def test_a_domain_of_ones_own_package_is_found_by_its_entry_point(fresh_registry):
    _install(fresh_registry, "[commplan_study.domains]\nlab-movers = lab_task\n")
    assert registry.domains()["lab-movers"] == "lab_task"
    movers = importlib.import_module(f"{MOVERS}.domain").DOMAIN
    assert registry.get("lab-movers") is movers
    # a protocol of hers names it, and reads through its tables and population
    text = builtin_path("movers").read_text(encoding="utf-8")
    assert 'domain = "movers"' in text
    path = fresh_registry / "lab.toml"
    path.write_text(text.replace('domain = "movers"', 'domain = "lab-movers"', 1))
    proto = load_protocol(path)
    assert proto.settings.task.domain == "lab-movers"
    assert proto.domain is movers
    person = proto.population().participant(proto.settings.study.seed, 1)
    assert person == load_protocol("movers").population().participant(4420, 1)


def test_a_taken_name_and_a_package_without_a_domain_are_one_clear_line(fresh_registry):
    _install(fresh_registry, "[commplan_study.domains]\nkitchen = lab_task\n")
    with pytest.raises(BadInput, match="'kitchen' is taken"):
        registry.domains()
    registry.domains.cache_clear()
    (fresh_registry / "lab_task-1.0.dist-info" / "entry_points.txt").write_text(
        "[commplan_study.domains]\nempty = lab_task_missing\n"
    )
    importlib.invalidate_caches()
    assert [ep.name for ep in importlib.metadata.entry_points(group=registry.ENTRY_POINTS)] == [
        "empty"
    ]
    with pytest.raises(BadInput, match="no module lab_task_missing.domain"):
        registry.get("empty")
    with pytest.raises(BadInput, match="unknown domain 'nowhere'; expected one of kitchen, movers"):
        registry.check("nowhere")
