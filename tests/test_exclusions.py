"""Attention checks and the protocol's exclusion rules (issue 43, item 3): a questionnaire item
with `expect` is an attention check (in no scale, its answer never sent to her page); the
protocol's `[exclusions]` leave out of every test who failed k checks, whose session is
incomplete, who returned; `analyze` applies them and says who and why, and so does
deviations.md."""

from __future__ import annotations

import json
import sqlite3

import pytest

from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.design.questionnaire import (
    QuestionnaireSection,
    attention_failures,
    scale_scores,
    validate,
)
from commplan_study.errors import BadInput
from commplan_study.runner import tables
from commplan_study.runner.manifest import AnswerStore
from test_analysis_trials import CONDITIONS, study_rows, write_study

CHECK = {"id": "check_1", "text": "To show you are reading, choose 5 here.", "expect": 5}


def items_toml(extra: list[dict]) -> str:
    """The default items and `extra` as [[questionnaire.items]] tables."""
    out = []
    for item in [i.model_dump(exclude_defaults=True) for i in QuestionnaireSection().items] + extra:
        out.append("[[questionnaire.items]]")
        out += [f"{k} = {json.dumps(v)}" for k, v in item.items()]
    return "\n".join(out) + "\n"


def protocol_text(exclusions: str = "", extra=(CHECK,)) -> str:
    return (
        load_protocol("quick").raw.decode()
        + "\n"
        + items_toml(list(extra))
        + (f"\n[exclusions]\n{exclusions}\n" if exclusions else "")
    )


@pytest.mark.parametrize(
    "exclusions, extra, says",
    [
        (
            "attention_failed = 4",
            (CHECK,),
            "exclusions.attention_failed = 4, but a participant answers 3 attention check(s)",
        ),
        ("attention_failed = 0", (CHECK,), "field exclusions.attention_failed: must be >= 1"),
        ("returned = 1", (CHECK,), "field exclusions.returned: expected true or false, got 1"),
        ("excluded = true", (CHECK,), "field exclusions: unknown field 'excluded'"),
        ("", ({**CHECK, "expect": 9},), "item 'check_1': expect = 9, expected an answer 1..7"),
        ("", ({**CHECK, "scale": "trust"},), "an attention check (expect) belongs to no scale"),
        ("", ({"id": "check_1", "text": "x"},), "item 'check_1': expected a scale (or, for"),
    ],
)
def test_a_bad_rule_or_check_is_one_line_naming_it(exclusions, extra, says):
    with pytest.raises(BadInput) as e:
        parse_protocol(protocol_text(exclusions, extra).encode(), "online.toml")
    text = str(e.value)
    assert text.startswith("online.toml: ") and says in text and "\n" not in text


def test_an_attention_check_is_in_no_scale_and_its_answer_is_not_on_her_page():
    q = parse_protocol(protocol_text("attention_failed = 1").encode(), "p.toml").questionnaire
    assert [i.id for i in q.attention_checks()] == ["check_1"]
    assert "check_1" not in {i.id for its in q.scales().values() for i in its}
    page = q.as_page()
    assert [i["id"] for i in page["items"]][-1] == "check_1"  # asked among the items
    assert all("expect" not in i for i in page["items"])  # never told her
    answers = {i.id: 4 for i in q.items}
    with pytest.raises(BadInput, match="field 'check_1' is required"):
        validate(q, "questionnaire", {k: v for k, v in answers.items() if k != "check_1"})
    rows = [
        {"participant": "P01", "condition": c, "form": "questionnaire", "answers": answers}
        for c in CONDITIONS
    ]
    rows[0] = {**rows[0], "answers": {**answers, "check_1": 5}}
    scores, items = scale_scores(q, rows)
    assert "check_1" not in items.columns
    assert scores.drop(columns=["participant", "condition"]).to_numpy().tolist() == [[4.0] * 4] * 3
    assert attention_failures(q, rows) == {"P01": (2, 3)}  # answered 4, not 5, twice


def _answer(store, pid, check_answers):
    items = {i.id: 4 for i in QuestionnaireSection().items}
    for condition, check in zip(CONDITIONS, check_answers):
        store.store(pid, "questionnaire", condition, {**items, "check_1": check})


def test_analyze_leaves_out_whom_the_rules_exclude_and_says_who_and_why(tmp_path, capsys):
    """Six participants: P02 failed 2 of 3 checks (rule: 2 or more), P03 returned (her page's
    quit), P04's session is incomplete (a trial not run); P05 failed 1 only and is analysed.
    Every test leaves the three out (the trials' and the scales'), deviations.md says who and
    why, and the rules."""
    rows = study_rows(6)
    for r in rows:
        if r["participant"] == "P04" and r["position"] == 7:
            r.update(status="planned", sha256=None, summary_json=None)
    study = write_study(tmp_path / "S", rows)
    (study / "protocol.toml").write_text(protocol_text("attention_failed = 2\nincomplete = true"))
    store = AnswerStore(study / "study.sqlite")
    for pid, checks in {
        "P01": (5, 5, 5),
        "P02": (1, 5, 7),
        "P03": (5, 5, 5),
        "P04": (5, 5, 5),
        "P05": (5, 3, 5),
        "P06": (5, 5, 5),
    }.items():
        _answer(store, pid, checks)
    store.close()
    with sqlite3.connect(study / "study.sqlite") as c:
        c.execute("INSERT INTO returns VALUES ('P03', 'page', '2026-12-24T09:00:00+00:00', NULL)")

    trials = tables.load(study)
    assert [e["participant"] for e in trials.excluded_participants] == ["P02", "P03", "P04"]
    assert set(trials.table["participant"]) == {"P01", "P05", "P06"}
    assert main(["analyze", str(study)]) == 0
    capsys.readouterr()
    doc = json.loads((study / "results" / "stats.json").read_text())
    assert doc["n_participants"] == 3
    why = {e["participant"]: e["reason"] for e in doc["excluded"] if "measure" not in e}
    assert why == {
        "P02": "failed 2 of 3 attention checks (exclusions.attention_failed = 2)",
        "P03": "returned (quit the study on her page, 2026-12-24T09:00:00+00:00; "
        "exclusions.returned)",
        "P04": "incomplete session (1 of 7 trials not completed; exclusions.incomplete)",
    }
    scales = doc["questionnaire"]["n_participants"]
    assert scales == 3  # the scales' tests leave them out too
    text = (study / "results" / "deviations.md").read_text()
    assert (
        "- the protocol's rules (`[exclusions]`) leave out of every test: 2 or more failed "
        "attention checks; an incomplete session; a participant who returned"
    ) in text
    for p, reason in why.items():
        assert f"- participant {p}: {reason}" in text
    assert (
        "- P03 quit the study on her page (2026-12-24T09:00:00+00:00) with 7 of 7 trials "
        "completed, kept in the study"
    ) in text


def test_every_participant_excluded_is_one_line(tmp_path):
    study = write_study(tmp_path / "S", study_rows(2))
    (study / "protocol.toml").write_text(protocol_text("attention_failed = 1"))
    store = AnswerStore(study / "study.sqlite")
    _answer(store, "P01", (1, 5, 5))
    _answer(store, "P02", (5, 5, 1))
    store.close()
    with pytest.raises(BadInput, match=r"field exclusions: every participant with a completed"):
        tables.load(study)
