"""`export STUDY --psych-ds DIR`: the dataset's description lists exactly the columns written."""

from __future__ import annotations

import json
import re
import shutil
import sqlite3

import pandas as pd

from commplan_study.cli import main
from commplan_study.design.protocol import builtin_path
from commplan_study.runner.manifest import AnswerStore
from test_analysis_questionnaire import simulated_answers
from test_analysis_trials import study_rows, write_study

#: Psych-DS: keyword-value pairs joined by "_", the last element "data", CSV
KEYWORD_NAME = re.compile(r"^([a-z]+-[A-Za-z0-9]+_)+data\.csv$")


def check_psych_ds(root) -> dict:
    """The checks a Psych-DS validator makes of what we write: the description's required
    JSON-LD fields, keyword file names under data/, and variableMeasured equal to the union of
    every CSV's columns (each described). Returns the description."""
    doc = json.loads((root / "dataset_description.json").read_text())
    assert doc["@context"] == "https://schema.org/" and doc["@type"] == "Dataset"
    assert doc["name"] and doc["description"]
    described = {v["name"]: v for v in doc["variableMeasured"]}
    assert all(v["@type"] == "PropertyValue" and v["description"] for v in described.values())
    assert len(described) == len(doc["variableMeasured"])  # no column twice
    columns = set()
    csvs = sorted((root / "data").iterdir())
    assert csvs
    for f in csvs:
        assert KEYWORD_NAME.match(f.name), f.name
        columns |= set(pd.read_csv(f, nrows=0).columns)
    assert columns == set(described)
    return doc


def test_export_of_a_study_with_people(tmp_path, capsys):
    study = write_study(tmp_path / "S", study_rows(4))
    shutil.copy(builtin_path("quick"), study / "protocol.toml")
    simulated_answers(study, 4)
    store = AnswerStore(study / "study.sqlite")
    store.store(
        "P01",
        "demographics",
        "",
        {"age_group": "25-34", "gender": "Woman", "robot_experience": "Never"},
    )
    store.close()
    out = tmp_path / "ds"
    assert main(["export", str(study), "--psych-ds", str(out)]) == 0
    doc = check_psych_ds(out)
    names = sorted(p.name for p in (out / "data").iterdir())
    assert names == [
        "study-quick_table-demographics_data.csv",
        "study-quick_table-questionnaire_data.csv",
        "study-quick_table-trials_data.csv",
    ]
    trials = pd.read_csv(out / "data" / "study-quick_table-trials_data.csv")
    assert len(trials) == 4 * 7 and trials["shared_reward"].notna().all()
    assert "stop_steps" not in trials  # a manifest made before the column: none written
    with sqlite3.connect(study / "study.sqlite") as c:  # one made since: its runner's counts
        c.execute("ALTER TABLE trials ADD COLUMN stop_steps INTEGER")
        c.execute("UPDATE trials SET stop_steps = position")
    assert main(["export", str(study), "--psych-ds", str(tmp_path / "ds2")]) == 0
    doc2 = check_psych_ds(tmp_path / "ds2")
    trials = pd.read_csv(tmp_path / "ds2" / "data" / "study-quick_table-trials_data.csv")
    assert list(trials["stop_steps"]) == list(trials["position"])
    assert "safety" in {v["name"]: v["description"] for v in doc2["variableMeasured"]}["stop_steps"]
    q = pd.read_csv(out / "data" / "study-quick_table-questionnaire_data.csv")
    assert len(q) == 4 * 3 and "fluency_4" in q.columns
    text = {v["name"]: v["description"] for v in doc["variableMeasured"]}
    assert "reverse-scored" in text["fluency_4"] and "(1-7, scale fluency" in text["fluency_1"]
    assert "Never / A few times / Regularly" in text["robot_experience"]


def test_the_check_bites(tmp_path, capsys):
    """A column written but not described (or described but not written) fails the check."""
    study = write_study(tmp_path / "S", study_rows(2))
    out = tmp_path / "ds"
    assert main(["export", str(study), "--psych-ds", str(out)]) == 0
    check_psych_ds(out)
    f = next((out / "data").iterdir())
    t = pd.read_csv(f)
    t["extra"] = 1
    t.to_csv(f, index=False)
    try:
        check_psych_ds(out)
    except AssertionError:
        pass
    else:
        raise AssertionError("an undescribed column passed the check")


def test_export_of_no_study_is_one_line(tmp_path, capsys):
    assert main(["export", str(tmp_path), "--psych-ds", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no study.sqlite" in err[0]
