"""analysis.trials: study manifest (sqlite, the issue-5 schema) and tidy CSV -> trial table.

Logs are not read here with a real MCAP reader: ``commplan_study.log`` is replaced by a fake that
serves steps and summaries, so these tests pin what analysis needs from that interface only.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import sys
import time
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import commplan_study
from analysis import report, trials
from commplan_study.runner import tables as study_tables
from commplan_study.errors import BadInput

CONDITIONS = ["Silent", "Hand-crafted", "CommPlan"]
SCHEMA = """CREATE TABLE trials (participant TEXT, position INTEGER, condition TEXT,
    repetition INTEGER, training INTEGER, seed INTEGER, log_path TEXT, status TEXT,
    sha256 TEXT, summary_json TEXT)"""


def summary(reward: float, time_s: float, comm: int = 0, completed: bool = True) -> dict:
    return {
        "completed": completed,
        "steps": int(round(time_s / 0.3)),
        "shared_reward": reward,
        "task_time_s": time_s,
        "n_robot_comm": comm,
        "collisions": 0,
    }


def fake_log_bytes(row: dict) -> bytes:
    """The bytes of a completed row's placeholder log (unique per log, so its sha256 is too)."""
    return f"fake log {row['log_path']}".encode()


def write_study(root: Path, rows: list[dict]) -> Path:
    """A study directory whose manifest has exactly ``rows`` (dicts of the manifest columns).
    A completed row with a sha256 gets its placeholder log on disk and that file's sha256, as
    the runner records it (so `analyze`'s check of the logs finds them as recorded)."""
    root.mkdir(parents=True, exist_ok=True)
    rows = [{"seed": 0, "sha256": None, "summary_json": None, **r} for r in rows]
    for r in rows:
        if r["status"] == "completed" and r["sha256"] is not None:
            path = root / r["log_path"]
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(fake_log_bytes(r))
            r["sha256"] = hashlib.sha256(fake_log_bytes(r)).hexdigest()
    with sqlite3.connect(root / "study.sqlite") as conn:
        conn.execute(SCHEMA)
        conn.executemany(
            "INSERT INTO trials VALUES (:participant, :position, :condition, :repetition, "
            ":training, :seed, :log_path, :status, :sha256, :summary_json)",
            rows,
        )
    return root


def study_rows(n_participants: int = 4, seed: int = 0) -> list[dict]:
    """Every participant: a training trial, then two repetitions of each condition."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(1, n_participants + 1):
        pid = f"P{p:02d}"
        order = [CONDITIONS[(p + i) % 3] for i in range(3)]
        plan = [("CommPlan", 0, True)] + [(c, r, False) for c in order for r in (1, 2)]
        for position, (condition, rep, training) in enumerate(plan, start=1):
            effect = CONDITIONS.index(condition)
            s = summary(
                float(-300 + 25 * effect + rng.integers(-20, 20)),
                round(95 - 3 * effect + float(rng.normal(0, 2)), 1),
                comm=[0, 4, 5][effect],
            )
            rows.append(
                {
                    "participant": pid,
                    "position": position,
                    "condition": condition,
                    "repetition": rep,
                    "training": int(training),
                    "log_path": f"logs/{pid}/{position:02d}-{condition}-r{rep}.mcap",
                    "status": "completed",
                    "sha256": f"{pid}-{position}",
                    "summary_json": json.dumps(s),
                }
            )
    return rows


def test_from_study_reads_manifest_summaries_and_lists_exclusions(tmp_path):
    rows = study_rows()
    rows[1]["status"] = "failed"
    rows[1]["summary_json"] = None
    rows[2]["summary_json"] = json.dumps(summary(-500, 200.0, completed=False))
    t = study_tables.from_study(write_study(tmp_path / "S", rows))
    assert len(t.table) == 4 * 6 - 2
    assert {
        "participant",
        "condition",
        "repetition",
        "position",
        "training",
        "completed",
        "shared_reward",
        "task_time_s",
        "n_robot_comm",
        "collisions",
    } <= set(t.table.columns)
    assert not t.table["training"].any() and t.table["completed"].all()
    reasons = t.excluded["reason"].tolist()
    assert reasons.count("training") == 4
    # the failed row and the row whose summary says not completed
    assert sorted(reasons) == sorted(["training"] * 4 + ["status failed", "reached max_steps"])
    stored = {
        (r["participant"], r["position"]): json.loads(r["summary_json"])
        for r in rows[3:]
        if r["summary_json"]
    }
    for r in t.table.itertuples():
        assert r.shared_reward == stored[(r.participant, r.position)]["shared_reward"]
    assert t.conditions == CONDITIONS


def test_participant_missing_a_condition_is_excluded_with_reason(tmp_path):
    rows = study_rows()
    for r in rows:
        if r["participant"] == "P02" and r["condition"] == "Silent":
            r["status"] = "failed"
    analysis = report.analyze(study_tables.from_study(write_study(tmp_path / "S", rows)))
    assert analysis.n_participants == 3
    assert analysis.excluded == [
        {"participant": "P02", "reason": "no usable trial of condition Silent (status failed)"}
    ]
    assert all(r.friedman.at[0, "n"] == 3 for r in analysis.measures.values())


def test_study_without_completed_trials_is_bad_input(tmp_path):
    rows = study_rows(2)
    for r in rows:
        r["status"] = "planned"
        r["summary_json"] = None
    with pytest.raises(BadInput, match=r"study\.sqlite: field 'status': no completed"):
        study_tables.from_study(write_study(tmp_path / "S", rows))


def test_missing_manifest_is_bad_input(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BadInput, match="no study.sqlite"):
        study_tables.load(tmp_path / "empty")


@pytest.mark.slow  # a timed figure or a live server: a benchmark, not CI
def test_reading_10000_summaries_is_fast(tmp_path):
    rows = []
    for i in range(10_000):
        rows.append(
            {
                "participant": f"P{i // 7:04d}",
                "position": i % 7 + 1,
                "condition": CONDITIONS[i % 3],
                "repetition": 1 + (i // 3) % 2,
                "training": int(i % 7 == 0),
                "log_path": f"logs/{i}.mcap",
                "status": "completed",
                "sha256": str(i),
                "summary_json": json.dumps(summary(-300.0 + i % 50, 90.0)),
            }
        )
    study = write_study(tmp_path / "big", rows)
    start = time.perf_counter()
    t = study_tables.from_study(study)
    elapsed = time.perf_counter() - start
    assert len(t.table) + len(t.excluded) == 10_000
    assert elapsed < 60, elapsed  # the bar; in practice well under a second


# --------------------------------------------------------------------------- logs (fake reader)


def fake_steps(n: int = 10) -> pd.DataFrame:
    human = [
        "idle",
        "moving",
        "moving",
        "working",
        "idle",
        "idle",
        "moving",
        "working",
        "idle",
        "idle",
    ][:n]
    robot = [
        "idle",
        "idle",
        "moving",
        "pouring",
        "pouring",
        "idle",
        "idle",
        "refilling",
        "idle",
        "idle",
    ][:n]
    return pd.DataFrame(
        {
            "step": range(n),
            "t_s": np.arange(n) * 0.3,
            "reward.task": -1.0,
            "reward.comm": 0.0,
            "reward.total": -1.0,
            "human.activity": human,
            "robot.activity": robot,
            "robot.message": [None, "inform going-to-L3"] + [None] * (n - 2),
            "collision": False,
            "safety_stop": False,
        }
    )


@pytest.fixture
def fake_log(monkeypatch):
    """Install a fake ``commplan_study.log`` and count the logs it reads."""
    calls = {"read_trial": 0, "read_summary": 0}
    steps = fake_steps()
    stored = {
        "completed": True,
        "steps": 10,
        "shared_reward": -10.0,
        "task_time_s": 3.0,
        "n_robot_comm": 1,
        "collisions": 0,
    }

    def read_trial(path):
        calls["read_trial"] += 1
        assert Path(path).is_file()
        return types.SimpleNamespace(
            metadata={}, steps=steps.copy(), summary=dict(stored), complete=True
        )

    def read_summary(path):
        calls["read_summary"] += 1
        return {}, dict(stored)

    module = types.ModuleType("commplan_study.log")
    module.read_trial, module.read_summary = read_trial, read_summary
    monkeypatch.setitem(sys.modules, "commplan_study.log", module)
    monkeypatch.setattr(commplan_study, "log", module, raising=False)
    return types.SimpleNamespace(calls=calls, stored=stored, steps=steps)


def touch_logs(study: Path, rows: list[dict]) -> None:
    for r in rows:
        path = study / r["log_path"]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(fake_log_bytes(r))


def logged_study(root: Path, fake_log, n_participants: int = 2) -> Path:
    """A study whose every log is the fake's, its stored summary agreeing with the steps."""
    rows = study_rows(n_participants)
    for r in rows:
        r["summary_json"] = json.dumps(fake_log.stored)
    study = write_study(root, rows)
    touch_logs(study, rows)
    return study


def test_fluency_from_steps_is_cached_by_sha256(tmp_path, fake_log):
    study = logged_study(tmp_path / "S", fake_log)
    t = study_tables.from_study(study, fluency=True)
    expected = trials.fluency(fake_log.steps)
    # the fake steps by hand: human idle 5/10, robot idle 6/10, both active 3/10 (steps 2, 3, 7),
    # both idle between first and last activity 1/10 (step 5)
    assert expected == {
        "human_idle": 0.5,
        "robot_idle": 0.6,
        "concurrent_activity": 0.3,
        "functional_delay": 0.1,
    }
    for name, value in expected.items():
        assert (t.table[name] == value).all()
    read = fake_log.calls["read_trial"]
    assert read == len(t.table)  # training trials are not read
    assert (study / "results" / study_tables.FLUENCY_CACHE).is_file()
    study_tables.from_study(study, fluency=True)
    assert fake_log.calls["read_trial"] == read  # second time: all from the cache


def test_summary_that_disagrees_with_steps_is_refused(tmp_path, fake_log):
    rows = study_rows(2)
    fake_log.stored["shared_reward"] = -11.0  # the steps sum to -10
    study = write_study(tmp_path / "S", rows)
    touch_logs(study, rows)
    with pytest.raises(BadInput, match=r"\.mcap: field 'summary\.shared_reward' is -11\.0"):
        study_tables.from_study(study, fluency=True)


def test_completed_row_without_stored_summary_reads_the_log_summary(tmp_path, fake_log):
    rows = study_rows(2)
    rows[3]["summary_json"] = None
    study = write_study(tmp_path / "S", rows)
    touch_logs(study, rows)
    t = study_tables.from_study(study)
    assert fake_log.calls["read_summary"] == 1 and fake_log.calls["read_trial"] == 0
    row = t.table[
        (t.table["participant"] == rows[3]["participant"])
        & (t.table["position"] == rows[3]["position"])
    ]
    assert row["shared_reward"].item() == fake_log.stored["shared_reward"]


# --------------------------------------------------------------------------- CSV


def test_from_csv_excludes_training_and_incomplete_and_numbers_repetitions(tmp_path):
    csv = tmp_path / "t.csv"
    csv.write_text(
        "participant,condition,training,completed,score\n"
        "A,x,1,1,5\nA,x,0,1,1\nA,x,0,1,3\nA,y,0,0,9\nA,y,false,true,4\nB,x,0,1,2\n"
    )
    t = trials.from_csv(csv)
    assert t.table["score"].tolist() == [1.0, 3.0, 4.0, 2.0]
    assert t.excluded["reason"].tolist() == ["training", "reached max_steps"]
    assert t.measures == ["score"]
    assert t.table["repetition"].tolist() == [2, 3, 2, 1]  # in order of appearance per cell


@pytest.mark.parametrize(
    "text, match",
    [
        ("condition,score\nx,1\n", r"missing column 'participant'"),
        ("participant,score\nA,1\n", r"missing column 'condition'"),
        (
            "participant,condition,score\nA,x,1\nB,x,fast\n",
            r"column 'score' must be numeric, line 3",
        ),
        ("participant,condition,training,score\nA,x,maybe,1\n", r"column 'training' must be"),
    ],
)
def test_bad_csv_names_file_and_field(tmp_path, text, match):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    with pytest.raises(BadInput, match=match) as err:
        trials.from_csv(csv)
    assert str(csv) in str(err.value) and "\n" not in str(err.value)


def test_fluency_docstring_example_holds():
    import doctest

    failures, tried = doctest.testmod(trials)
    assert tried >= 1 and failures == 0
