"""The reporting appendix `analyze STUDY` writes (appendix.md) and analysis/reporting.py."""

from __future__ import annotations

import sqlite3

import pandas as pd

from analysis.reporting import choice_counts, ordered_median
from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol
from commplan_study.runner.manifest import AnswerStore
from test_analysis_trials import study_rows, write_study

AGES = ["18-24", "25-34", "35-44", "45-54", "55-64", "65 or older", "Prefer not to say"]


def test_ordered_median_and_counts():
    d = pd.DataFrame(
        {
            "age_group": ["18-24", "25-34", "25-34", "45-54", "Prefer not to say"],
            "gender": ["Woman", "Man", "Woman", None, "Woman"],
        }
    )
    # indices 0, 1, 1, 3 (the refusal left out): median 1 -> 25-34, range 18-24 to 45-54
    assert ordered_median(d, "age_group", AGES) == {
        "n": 4,
        "median": "25-34",
        "low": "18-24",
        "high": "45-54",
    }
    assert choice_counts(d, "gender", ["Woman", "Man", "Non-binary"]) == {
        "Woman": 3,
        "Man": 1,
        "Non-binary": 0,
        "no answer": 1,
    }


def test_appendix_of_a_study_with_people(tmp_path, capsys):
    """The paper's sample in the form's words: 15 people, 5 men and 10 women, 6 with prior
    experience with robots; recruitment and compensation from the protocol."""
    study = write_study(tmp_path / "S", study_rows(15))
    text = load_protocol("quick").raw.decode() + (
        '\n[reporting]\nrecruitment = "campus mailing lists"\ncompensation = "a $10 gift card"\n'
    )
    (study / "protocol.toml").write_text(text)
    store = AnswerStore(study / "study.sqlite")
    for p in range(15):
        store.store(
            f"P{p + 1:02d}",
            "demographics",
            "",
            {
                "age_group": "25-34" if p < 9 else "18-24" if p < 12 else "35-44",
                "gender": "Man" if p < 5 else "Woman",
                "robot_experience": "A few times" if p < 6 else "Never",
            },
        )
    store.close()
    with sqlite3.connect(study / "study.sqlite") as conn:
        conn.execute("ALTER TABLE trials ADD COLUMN started_utc TEXT")
        conn.execute("ALTER TABLE trials ADD COLUMN finished_utc TEXT")
        conn.execute(
            "UPDATE trials SET started_utc = '2026-01-05T10:00:00+00:00', "
            "finished_utc = '2026-01-05T10:4' || participant_digit || ':00+00:00'".replace(
                "participant_digit", "substr(participant, 3, 1)"
            )
        )
    assert main(["analyze", str(study)]) == 0
    capsys.readouterr()
    appendix = (study / "results" / "appendix.md").read_text()
    assert (
        "- 15 participants answered the demographic form; gender: Woman 10, Man 5; median age "
        "group 25-34 (range 18-24 to 35-44, n = 15); 6 with prior experience with robots."
    ) in appendix
    assert "- N: planned 3, enrolled 15, analysed 15." in appendix
    assert "- recruitment: campus mailing lists" in appendix
    assert "- compensation: a $10 gift card" in appendix
    # the last digit of P01..P09 ends them at 10:41..10:49, P10 at 10:40, P11..P15 at
    # 10:41..10:45: sorted 40 41 41 42 42 43 43 44 ..., the 8th of 15 is 44
    assert "15 participants: median 44.0 min (range 40.0 to 49.0)" in appendix
