"""The recorded mover (issue 44): a Movers trial log's human replayed open-loop, through the
generic assembly (`Assembly.human("recorded", ...)`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from commplan_study.assembly import assemble
from commplan_study.design.protocol import load_protocol, with_overrides
from commplan_study.domains.movers.recorded import RecordedMover, load_recording
from commplan_study.errors import BadInput
from commplan_study.log import TrialLogWriter, read_trial

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"planner.scenarios": 60, "planner.depth": 40, "planner.budget.trials": 20}


@pytest.fixture(scope="module")
def a():
    return assemble(with_overrides(load_protocol(ROOT / "protocols" / "movers.toml"), SMALL))


def logged(a, condition, human, seed, path):
    meta = a.metadata(condition=condition, seed=seed, human=human, participant="P01")
    a.run(a.robot(condition), human, seed, writer=TrialLogWriter(path, meta))
    return read_trial(path)


def strip(records):
    """A step record without its planner's timing (the one thing a rerun may change)."""
    return [{k: v for k, v in r.items() if k != "planner"} for r in records]


@pytest.fixture(scope="module")
def original(a, tmp_path_factory):
    """A Hand-crafted trial of a simulated mover (it informs: she is told things)."""
    d = tmp_path_factory.mktemp("movers-recorded")
    person = a.simulated_human(a.person(a.protocol.settings.pilot.seed, 2))
    return d, logged(a, "Hand-crafted", person, 17, d / "original.mcap")


def test_the_same_robot_and_seed_reproduce_the_trial_step_for_step(a, original):
    d, log = original
    human = a.human(
        "recorded", str(d / "original.mcap"), study_seed=0, k=1, log_name="original.mcap"
    )
    assert isinstance(human, RecordedMover) and not human.can_be_influenced
    again = logged(a, "Hand-crafted", human, 17, d / "again.mcap")
    assert again.metadata["human_source"] == "recorded"
    assert strip(again.records) == strip(log.records)
    said = [(u["name"], u["message"], u["timestamp"]) for u in log.utterances]
    assert [(u["name"], u["message"], u["timestamp"]) for u in again.utterances] == said
    assert any(name == "robot" for name, _, _ in said)
    assert human.ran_out_at is None


def test_another_robot_does_not_move_her_off_her_recording(a, original):
    """Against CommPlan (other messages, other moves) she keeps to her recorded track: while in
    step her actions are the recorded ones, whatever she is told, and the team still finishes."""
    d, log = original
    rec = load_recording(d / "original.mcap")
    human = a.recorded_human(d / "original.mcap")
    other = logged(a, "CommPlan", human, 17, d / "other.mcap")
    assert other.completed
    for k, r in enumerate(other.records[: len(rec)]):
        if r["state"]["human_cell"] == list(rec.cells[k]):
            assert r["human"]["action"] == log.records[k]["human"]["action"], k


def test_a_kitchen_log_or_a_damaged_one_is_refused_in_one_line(tmp_path, a):
    from test_trial_log import logged_trial

    from commplan_study.domains.kitchen import models

    path = tmp_path / "kitchen.mcap"
    logged_trial(models.default_task(), models.default_comm(), path, seed=1)
    with pytest.raises(BadInput, match="field task.domain is .kitchen.: not a movers trial log"):
        a.recorded_human(path)
    with pytest.raises(BadInput):
        a.recorded_human(tmp_path / "missing.mcap")


def test_the_kitchen_reader_refuses_a_movers_log_in_one_line(original):
    """Each domain's reader reads its own logs (`humans.recording.from_log` checks the log's
    task.domain): the kitchen's reader of a Movers log names the field."""
    from commplan_study.domains.kitchen.recorded import load_recording as kitchen_recording

    d, _ = original
    with pytest.raises(BadInput, match="field task.domain is 'movers': not a kitchen trial log"):
        kitchen_recording(d / "original.mcap")
