"""Recorded humans: replay of a logged or CSV human, open-loop, behind the SimulatedHuman interface."""

from __future__ import annotations

import csv
import io
import sqlite3

import numpy as np
import pytest

from commplan_study.domains.kitchen import models
from commplan_study.errors import BadInput
from commplan_study.cli.args import human_spec
from commplan_study.domains.kitchen.recorded import RecordedHuman, load_recording
from commplan_study.assembly import assemble
from commplan_study.design.protocol import load_protocol
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.runner.session import run_session
from commplan_study.runner.study import run_study
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.trial.loop import run_trial, trial_metadata
from planner.kitchen.task import HUMAN_ACTIONS
from test_protocol import tiny_text

SEED = 11


def _trial(task, comm_model, human, path, seed=SEED):
    policy = make_policy("greedy", task, comm_model)
    meta = trial_metadata(
        condition="greedy",
        seed=seed,
        task=task,
        comm_model=comm_model,
        human=human,
        participant="P01",
    )
    summary = run_trial(task, comm_model, policy, human, seed, writer=TrialLogWriter(path, meta))
    return summary, read_trial(path)


@pytest.fixture(scope="module")
def simulated_log(tmp_path_factory):
    task, cm = models.default_task(), models.default_comm()
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 3), cm)
    path = tmp_path_factory.mktemp("sim") / "sim.mcap"
    summary, log = _trial(task, cm, human, path)
    return path, summary, log


def cells(log):
    return [tuple(r["state"]["human_cell"]) for r in log.records]


def test_replay_of_a_simulated_log_reproduces_the_human_step_for_step(simulated_log, tmp_path):
    path, summary, sim = simulated_log
    task, cm = models.default_task(), models.default_comm()
    human = RecordedHuman(task, load_recording(path))
    replay_summary, rep = _trial(task, cm, human, tmp_path / "rep.mcap")
    assert cells(rep) == cells(sim)
    assert [r["human"]["action"] for r in rep.records] == [
        r["human"]["action"] for r in sim.records
    ]
    assert [r["human"]["subgoal"] for r in rep.records] == [
        r["human"]["subgoal"] for r in sim.records
    ]
    assert [r["human"]["utterance"] for r in rep.records] == [
        r["human"]["utterance"] for r in sim.records
    ]
    assert replay_summary == summary
    assert rep.metadata["human_source"] == "recorded" and rep.metadata["human"]["recording"] == str(
        path
    )


def test_interface_matches_simulated_human(simulated_log):
    task = models.default_task()
    human = RecordedHuman(task, load_recording(simulated_log[0]))
    for name in ("source", "reset", "act", "true_subgoal", "describe"):
        assert hasattr(human, name) and hasattr(SimulatedHuman, name)
    assert human.can_be_influenced is False and SimulatedHuman.can_be_influenced is True
    assert human.source == "recorded"


def test_open_loop_whatever_the_robot_says(simulated_log):
    """Messages change nothing: the same recorded action and utterance for any a_RC."""
    task = models.default_task()
    rec = load_recording(simulated_log[0])
    outs = []
    for message in (-1, 0, 1, 2, 5):
        h = RecordedHuman(task, rec)
        h.reset(np.random.default_rng(0))
        outs.append(h.act(task.start, 0, message))
    assert len(set(outs)) == 1


def test_out_of_step_she_heads_for_the_recorded_cell_and_then_waits(tmp_path):
    task = models.default_task()
    f = tmp_path / "h.csv"
    f.write_text(
        "human_x,human_y,action,subgoal,utterance\n2,0,wait,L5,\n2,0,right,L2,L2\n3,0,wait,,\n"
    )
    rec = load_recording(f)
    assert list(rec.subgoals) == [4, 1, None] and list(rec.utterances) == [-1, 1, -1]
    h = RecordedHuman(task, rec)
    h.reset(np.random.default_rng(0))
    s = task.start
    assert tuple(int(v) for v in task.human_xy(s)) == (2, 0)
    assert h.true_subgoal() == 4
    assert h.act(s, 0, -1) == (HUMAN_ACTIONS.index("wait"), -1)
    assert h.act(s, 0, -1) == (HUMAN_ACTIONS.index("right"), 1)
    # at (2, 0) where the recording says (3, 0): step right towards it
    assert h.act(s, 0, -1) == (HUMAN_ACTIONS.index("right"), -1)
    assert h.act(s, 0, -1) == (HUMAN_ACTIONS.index("wait"), -1)  # the recording ran out


@pytest.mark.parametrize(
    "content,message",
    [
        ("x,y\n1,2\n", "missing column(s) human_x, human_y, action"),
        ("human_x,human_y,action\n1,a,wait\n", "line 2: human_x/human_y must be integers"),
        (
            "human_x,human_y,action\n1,1,jump\n",
            "line 2: unknown action 'jump'; expected one of wait",
        ),
        ("human_x,human_y,action,subgoal\n1,1,wait,L9\n", "unknown subgoal 'L9'"),
        ("", "no rows"),
    ],
)
def test_bad_csv_is_one_line(tmp_path, content, message):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    with pytest.raises(BadInput, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
        load_recording(f)
    assert "\n" not in str(e.value) and str(f) in str(e.value)


def test_csv_equals_the_log_it_was_exported_from(simulated_log, tmp_path):
    path, _, log = simulated_log
    f = tmp_path / "h.csv"
    with open(f, "w", newline="") as out:
        w = csv.writer(out)
        w.writerow(["step", "human_x", "human_y", "action", "subgoal", "utterance"])
        for r in log.records:
            w.writerow(
                [
                    r["step"],
                    *r["state"]["human_cell"],
                    r["human"]["action"],
                    r["human"]["subgoal"] or "",
                    r["human"]["utterance"] or "",
                ]
            )
    a, b = load_recording(path), load_recording(f)
    assert np.array_equal(a.cells, b.cells) and np.array_equal(a.actions, b.actions)
    assert a.subgoals == b.subgoals and np.array_equal(a.utterances, b.utterances)


def test_human_specs(tmp_path):
    assert human_spec("simulated") == ("simulated", None)
    assert human_spec("browser") == ("browser", None)
    with pytest.raises(BadInput, match="expected one of simulated, recorded:PATH, browser"):
        human_spec("keyboard")
    with pytest.raises(BadInput, match="no such file or directory"):
        human_spec(f"recorded:{tmp_path / 'nope.mcap'}")
    with pytest.raises(BadInput, match="no recording 02-x.mcap in that directory"):
        assemble(load_protocol("hri2020")).human(
            "recorded", str(tmp_path), study_seed=0, k=1, log_name="02-x.mcap"
        )


def test_session_with_recorded_humans_of_another_study(tmp_path):
    """Replay P01 of study A, trial by trial, as P01 of study B: same cells, source recorded."""
    proto = tmp_path / "p.toml"
    proto.write_text(tiny_text(participants=1, repetitions=1))
    run_study(proto, tmp_path / "A", workers=1, progress=False)
    kind, path = human_spec(f"recorded:{tmp_path / 'A' / 'logs' / 'P01'}")
    r = run_session(proto, tmp_path / "B", "P01", (kind, path), wait=False, stderr=io.StringIO())
    assert r["completed"] == 2
    for name in ("01-training.mcap", "02-greedy-r1.mcap"):
        a = read_trial(tmp_path / "A" / "logs" / "P01" / name)
        b = read_trial(tmp_path / "B" / "logs" / "P01" / name)
        assert cells(a) == cells(b) and b.metadata["human_source"] == "recorded"
    with sqlite3.connect(tmp_path / "B" / "study.sqlite") as c:
        assert {row[0] for row in c.execute("SELECT human_source FROM trials")} == {"recorded"}
