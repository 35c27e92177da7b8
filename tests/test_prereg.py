"""`commplan-study prereg PROTOCOL` and the deviations report `analyze STUDY` writes."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from commplan_study.cli import main
from commplan_study.design.prereg import read_block
from commplan_study.design.protocol import builtin_path, load_protocol
from test_analysis_trials import study_rows, write_study

REPO = Path(__file__).resolve().parents[1]
#: the OSF Preregistration template's sections and the questions we answer under them
OSF_HEADINGS = [
    "## Study Information",
    "### Hypotheses",
    "## Design Plan",
    "### Study type",
    "### Blinding",
    "### Study design",
    "### Randomization",
    "## Sampling Plan",
    "### Existing data",
    "### Data collection procedures",
    "### Sample size",
    "### Sample size rationale",
    "### Stopping rule",
    "## Variables",
    "### Manipulated variables",
    "### Measured variables",
    "### Indices",
    "## Analysis Plan",
    "### Statistical models",
    "### Inference criteria",
    "### Data exclusion",
    "### Missing data",
    "### Exploratory analysis",
    "## Other",
]


def test_prereg_of_hri2020_with_power(tmp_path, capsys):
    out = tmp_path / "prereg.md"
    assert (
        main(["prereg", "hri2020", "--power", str(REPO / "docs" / "power.json"), "--out", str(out)])
        == 0
    )
    text = out.read_text()
    positions = [text.index(h + "\n") for h in OSF_HEADINGS]
    assert positions == sorted(positions)  # every heading, in the template's order
    proto = load_protocol("hri2020")
    assert f"sha256 `{proto.sha256[:12]}`" in text
    assert "N = 15 participants (105 trials)" in text  # 15 x (3 x 2 + training)
    assert "**H1**" in text and "(Silent)" in text and "**H2**" in text
    power = json.loads((REPO / "docs" / "power.json").read_text())
    at15 = next(r for r in power["power"] if r["n"] == 15)["tests"]
    row = next(line for line in text.splitlines() if line.startswith("| 15 (planned) |"))
    assert row == "| 15 (planned) | " + " | ".join(f"{t['power']:.3f}" for t in at15) + " |"
    assert f"alpha = {power['alpha']}" in text
    assert "reached max_steps (1500)" in text
    block = read_block(text, "prereg.md")
    assert block["protocol_sha256"] == proto.sha256 and block["participants"] == 15


@pytest.mark.parametrize(
    "content, expected", [("not json", "not JSON"), ('{"power": 3}', "field 'power'")]
)
def test_prereg_bad_power_file(tmp_path, capsys, content, expected):
    bad = tmp_path / "p.json"
    bad.write_text(content)
    assert main(["prereg", "quick", "--power", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and str(bad) in err[0]


def _study_with_history(tmp_path) -> Path:
    """A 4-person study whose P02 #3 was started twice (a rerun), P03 #4 failed, and whose
    protocol is quick's with max_steps changed."""
    study = write_study(tmp_path / "S", study_rows(4))
    with sqlite3.connect(study / "study.sqlite") as conn:
        conn.execute("ALTER TABLE trials ADD COLUMN attempts INTEGER NOT NULL DEFAULT 1")
        conn.execute("ALTER TABLE trials ADD COLUMN error TEXT")
        conn.execute("UPDATE trials SET attempts = 2 WHERE participant = 'P02' AND position = 3")
        conn.execute(
            "UPDATE trials SET status = 'failed', summary_json = NULL, "
            "error = 'worker died' WHERE participant = 'P03' AND position = 4"
        )
    text = load_protocol("quick").raw.decode().replace("max_steps = 600", "max_steps = 700")
    assert "max_steps = 700" in text
    (study / "protocol.toml").write_text(text)
    (study / "logs" / "P02" / ".partial").mkdir(parents=True)
    (study / "logs" / "P02" / ".partial" / "03-x.mcap.a1").write_bytes(b"")
    return study


def test_deviations_report_against_the_prereg(tmp_path, capsys):
    study = _study_with_history(tmp_path)
    prereg = tmp_path / "prereg.md"
    assert main(["prereg", str(builtin_path("quick")), "--out", str(prereg)]) == 0
    assert main(["analyze", str(study), "--prereg", str(prereg)]) == 0
    capsys.readouterr()
    text = (study / "results" / "deviations.md").read_text()
    # P03 keeps the other repetition of the failed trial's condition: analysed
    assert "- planned N: 3; enrolled: 4; analysed: 4." in text
    assert "- trial P03 #4 Hand-crafted: status failed" in text
    assert "- rerun: trial P02 #3 CommPlan started 2 times, now completed\n" in text
    assert "- not completed: trial P03 #4" in text and "failed (worker died)" in text
    assert "`logs/P02/.partial/03-x.mcap.a1`" in text
    assert "1 setting(s) changed" in text
    assert "- `study.max_steps`: preregistered 600, ran 700" in text


def test_deviations_without_prereg_and_bad_prereg(tmp_path, capsys):
    study = _study_with_history(tmp_path)
    assert main(["analyze", str(study)]) == 0
    text = (study / "results" / "deviations.md").read_text()
    assert "no preregistration given" in text
    capsys.readouterr()
    wrong = tmp_path / "wrong.md"
    wrong.write_text("# not a prereg\n")
    assert main(["analyze", str(study), "--prereg", str(wrong)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"commplan-study analyze: error: {wrong}: no 'commplan-prereg' block: "
        "expected a file written by `commplan-study prereg`"
    ]


def test_prereg_with_a_csv_is_one_line(tmp_path, capsys):
    csv = tmp_path / "t.csv"
    csv.write_text("participant,condition,shared_reward\nP1,Silent,1\n")
    assert main(["analyze", str(csv), "--prereg", str(tmp_path / "p.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--prereg needs a study directory" in err[0]


def test_deviations_of_a_confirmation_tell_its_planned_differences_apart(tmp_path, capsys):
    """A confirmation differs from its preregistered protocol in its seed, name, N and
    `confirmation.of` by design (replicate --confirm): listed as planned, not as changed; a
    real change (max_steps) is still one."""
    study = _study_with_history(tmp_path)
    planned = load_protocol("quick")  # inherits hri2020's [confirmation] seed
    seed = planned.settings.confirmation.seed
    prereg = tmp_path / "prereg.md"
    assert main(["prereg", "quick", "--out", str(prereg)]) == 0
    text = (study / "protocol.toml").read_text()  # quick's, with max_steps 700
    text = text.replace('name = "quick"', 'name = "quick-confirmation"')
    text = text.replace("seed = 3003", f"seed = {seed}")
    sealed = f"[confirmation]\nseed = {seed}\n"
    assert sealed in text
    text = text.replace(sealed, sealed + f'of = "{planned.sha256}"\n')
    (study / "protocol.toml").write_text(text)
    assert main(["analyze", str(study), "--prereg", str(prereg)]) == 0
    capsys.readouterr()
    report = (study / "results" / "deviations.md").read_text()
    settings = report[report.index("## Settings") :]
    assert "1 setting(s) changed" in settings, settings
    assert "- `study.max_steps`: preregistered 600, ran 700" in settings
    for key, then, now in [
        ("study.seed", 3003, seed),
        ("study.name", "'quick'", "'quick-confirmation'"),
        ("confirmation.of", "''", f"'{planned.sha256}'"),
    ]:
        line = f"`{key}`: preregistered {then}, ran {now} (planned for a confirmation)"
        assert line in settings, settings
    # everything in the section is one of the two: no planned difference listed as changed
    items = [line for line in settings.splitlines() if line.startswith("  - ")]
    assert len(items) == 4 and items[0].startswith("  - `study.max_steps`")  # changed first
