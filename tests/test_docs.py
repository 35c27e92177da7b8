"""The documentation: a README that leads and stays short, links that resolve, and generated
blocks that stay generated wherever they live (README.md or a page of docs/)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from commplan_study.errors import BadInput
from commplan_study.files import block_home, publish_block

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
MARKER = re.compile(r"^<!-- (?P<name>[^:]+): begin \(written by `(?P<command>[^`]+)`\) -->$", re.M)
# a Markdown link or image: [text](target) or ![alt](target); the target up to a space or ')'
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _relative_links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    text = re.sub(r"`[^`\n]*`", "", text)  # code spans are not links
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:|#", t)]


def test_every_relative_link_in_the_readme_and_docs_points_to_a_file():
    missing = [
        f"{page.relative_to(REPO)}: {target}"
        for page in PAGES
        for target in _relative_links(page)
        if not (page.parent / target.split("#")[0]).exists()
    ]
    assert not missing, missing
    assert len([t for p in PAGES for t in _relative_links(p)]) > 20  # the check saw the links


def test_the_link_check_sees_a_broken_link(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("see [the model](docs/nowhere.md) and ![f](fig.png), `[not](a-link.md)`\n")
    (tmp_path / "fig.png").write_bytes(b"")
    assert _relative_links(page) == ["docs/nowhere.md", "fig.png"]


def test_the_readme_leads_and_is_short():
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(text.encode("utf-8")) < 15_000
    heads = re.findall(r"^## (.+)$", text, re.M)
    assert heads[:4] == ["Quick start", "A study, step by step", "Commands", "Results"], heads
    # the quick start says how long the test command takes
    quick = text.split("## Quick start")[1].split("\n## ")[0]
    assert "python -m pytest" in quick and re.search(r"\d+ minutes", quick)
    # one line per command in the commands table, each short
    table = [
        ln
        for ln in text.split("## Commands")[1].split("\n## ")[0].splitlines()
        if ln.startswith("| `")
    ]
    assert len(table) >= 15 and max(len(ln) for ln in table) < 200


def _blocks():
    for page in PAGES:
        for m in MARKER.finditer(page.read_text(encoding="utf-8")):
            yield page, m["name"], m.group(0), f"<!-- {m['name']}: end -->"


def test_every_generated_block_is_where_its_command_writes_it():
    """`block_home` (what `--update-readme` uses) finds each committed block in the file that
    holds it, and each block of the committed pages names the command that writes it."""
    from analysis.power import README_MARKERS
    from commplan_study.benchmarks.sweep import readme_markers
    from commplan_study.cli.learning import page_markers
    from commplan_study.benchmarks import heterogeneity
    from commplan_study.domains.kitchen import personalise
    from commplan_study.pipeline import beside, results

    markers = {"sweep": readme_markers, "learn": page_markers}
    found = list(_blocks())
    names = {name for _, name, _, _ in found}
    assert {
        "results",
        "power",
        "sweep intent_share",
        "sweep mirror",
        "sweep departures",
        "sweep listening",
        "sweep effort",
        "personalise",
        "beside",
        "heterogeneity",
    } <= names
    for page, name, begin, end in found:
        expected = (
            (results.BEGIN, results.END)
            if name == "results"
            else README_MARKERS
            if name == "power"
            else personalise.README_MARKERS
            if name == "personalise"
            else (beside.BEGIN, beside.END)
            if name == "beside"
            else (heterogeneity.BEGIN, heterogeneity.END)
            if name == "heterogeneity"
            else markers[name.split()[0]](name.split()[1])
        )
        assert (begin, end) == expected
        assert block_home(REPO / "README.md", begin, end, field="update_readme")[0] == page


@pytest.mark.parametrize(
    "name", ["intent_share", "mirror", "departures", "listening", "effort", "power"]
)
def test_a_block_in_docs_is_its_published_page_byte_for_byte(name):
    """The sweep and power blocks moved into docs/ are the pages their commands published
    (docs/NAME.md, which links its figure from docs/ as the block there does)."""
    from analysis.power import README_MARKERS
    from commplan_study.benchmarks.sweep import readme_markers

    begin, end = README_MARKERS if name == "power" else readme_markers(name)
    page, text = block_home(REPO / "README.md", begin, end, field="update_readme")
    block = text.split(begin + "\n")[1].split(end)[0]
    assert page.parent == REPO / "docs"
    assert block == (REPO / "docs" / f"{name}.md").read_text(encoding="utf-8").rstrip("\n") + "\n"


def test_publish_finds_the_block_in_docs_and_links_its_figure_from_there(tmp_path):
    begin, end = "<!-- x: begin (written by `x`) -->", "<!-- x: end -->"
    readme = tmp_path / "README.md"
    readme.write_text("# top\n\nno block here\n")
    (tmp_path / "docs").mkdir()
    notes = tmp_path / "docs" / "notes.md"
    notes.write_text(f"# notes\n\n{begin}\nold\n{end}\n\nprose\n")
    written = publish_block(
        readme,
        begin,
        end,
        lambda href: f"new ![f]({href})",
        "f.png",
        {"f.png": b"png", "x.md": b"page"},
        field="update_readme",
    )
    assert written == [tmp_path / "docs" / "f.png", tmp_path / "docs" / "x.md", notes]
    assert notes.read_text() == f"# notes\n\n{begin}\nnew ![f](f.png)\n{end}\n\nprose\n"
    assert readme.read_text() == "# top\n\nno block here\n"
    # in the README itself the figure is docs/f.png
    readme.write_text(f"{begin}\n{end}\n")
    notes.write_text("# notes\n")
    publish_block(readme, begin, end, lambda href: href, "f.png", {}, field="update_readme")
    assert readme.read_text() == f"{begin}\ndocs/f.png\n{end}\n"


def test_a_block_in_two_places_or_none_is_refused_before_anything_is_written(tmp_path):
    begin, end = "<!-- x: begin (written by `x`) -->", "<!-- x: end -->"
    readme = tmp_path / "README.md"
    (tmp_path / "docs").mkdir()
    readme.write_text(f"{begin}\n{end}\n")
    (tmp_path / "docs" / "a.md").write_text(f"{begin}\n{end}\n")
    with pytest.raises(BadInput, match="found in .*README.md, .*a.md"):
        publish_block(readme, begin, end, str, "f.png", {"f.png": b"x"}, field="update_readme")
    (tmp_path / "docs" / "a.md").write_text("nothing\n")
    readme.write_text("nothing\n")
    with pytest.raises(BadInput, match="found in none of them"):
        block_home(readme, begin, end, field="update_readme")
    assert not (tmp_path / "docs" / "f.png").exists()
