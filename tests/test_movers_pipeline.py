"""`demo` on Movers (issue 44): the pipeline through the Movers domain on a tiny protocol, its
demonstrations logged, the model learned from the logs into the file the study's robot reads,
the study, Table 1 recomputed from the logs, and the replay's recordings read back."""

from __future__ import annotations

import json
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from test_replay import col, read_rrd

from commplan_study import replay
from commplan_study.design.protocol import load_protocol
from commplan_study.domains.movers.demonstrations import (
    DEMONSTRATOR_SEED,
    demonstrations,
    fit,
    read_model_file,
)
from commplan_study.domains.movers.log_scene import HUMAN_OFFSET
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from commplan_study.pipeline.replicate import replicate
from planner.movers import comm
from planner.movers.task import MoversTask

ROOT = Path(__file__).resolve().parents[1]
TINY = """\
extends = "{base}"

[study]
name = "movers-tiny"
participants = 6
seed = 4407
repetitions = 1
training = false

[planner]
scenarios = 60
depth = 40

[planner.budget]
trials = 20
"""
DEMOS = {"people": 6, "seed": DEMONSTRATOR_SEED}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("movers-pipeline")
    (d / "tiny.toml").write_text(TINY.format(base=ROOT / "protocols" / "movers.toml"))
    doc = replicate(
        d / "tiny.toml", d / "out", workers=1, demonstrations=DEMOS, progress=False, command="demo"
    )
    return d / "out", doc


def test_the_model_is_learned_from_the_logged_demonstrations(run):
    out, doc = run
    logs = sorted((out / "demonstrations").glob("P*/*.mcap"))
    assert len(logs) == 6 and all(read_trial(p).completed for p in logs)
    assert all(
        r["robot"]["message"] is None for p in logs for r in read_trial(p).records
    )  # no communication
    task = MoversTask.build()
    learned = read_model_file(task, out / "model" / "interim_model.npz")
    # the same trials, run in memory: the file is their model
    again = fit(task, demonstrations(task, comm.CommModel(), n=6, seed=DEMONSTRATOR_SEED))
    for k in ("b_x", "pi_H", "T_X"):
        assert np.array_equal(getattr(learned, k), getattr(again, k))
    model = doc["results"]["model"]
    assert model["used_by_study"] and model["training"]["sequences"] == 6
    assert model["heldout"]["log_likelihood_per_step"]["model"] > np.log(1 / 6)


def test_table1_is_the_logs_per_participant_means(run):
    out, doc = run
    by = defaultdict(lambda: defaultdict(list))
    for p in sorted((out / "study" / "logs").glob("P*/*.mcap")):
        log = read_trial(p)
        assert log.metadata["task"]["domain"] == "movers" and log.completed
        by[log.metadata["condition"]][log.metadata["participant"]].append(log.summary)
    table1 = json.loads((out / "study" / "results" / "table1.json").read_text())
    assert set(table1) == {"Silent", "Hand-crafted", "CommPlan"}
    for c, people in by.items():
        assert len(people) == 6
        for m in ("shared_reward", "task_time_s", "n_robot_comm"):
            means = [np.mean([s[m] for s in trials]) for trials in people.values()]
            mean, se = table1[c][m]
            assert mean == pytest.approx(np.mean(means))
            assert se == pytest.approx(np.std(means, ddof=1) / np.sqrt(6))
    assert table1["Silent"]["n_robot_comm"][0] == 0
    page = (out / "results" / "results.md").read_text()
    assert "another task than the paper's" in page and "-292.2" not in page  # no kitchen figures
    assert not page.startswith("Simulated replication of the paper's study")  # its first line


def test_the_replay_is_the_grid_of_each_trial(run):
    out, doc = run
    files = sorted((out / "replay" / "P01").glob("*.rrd"))
    assert len(files) == 3 and Path(doc["files"]["replay"]) in files
    done = subprocess.run(
        [replay._rerun_cli(), "rrd", "verify", *map(str, files)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    log = read_trial(next((out / "study" / "logs" / "P01").glob("*CommPlan*.mcap")))
    (rec,) = read_rrd(next(f for f in files if "-CP-" in f.name)).values()
    static = rec["__static__"]
    assert {"/movers/walls", "/movers/truck", "/movers/places", "/movers/grid"} <= set(static)
    for entity in ("/movers/human", "/movers/robot", "/movers/boxes", "/reward/cumulative"):
        assert len(rec[entity]) == len(log.records), entity
    # the boxes of the first step at their places, her position each step her cell
    boxes = col(rec["/movers/boxes"], "Boxes2D:centers")
    assert boxes[0] == [[0.0, 0.0], [2.0, 6.0], [6.0, 6.0]]
    human = [p[0] for p in col(rec["/movers/human"], "Points2D:positions")]
    cells = [r["state"]["human_cell"] for r in log.records]
    assert np.allclose(np.array(human) - [HUMAN_OFFSET, 0], cells)


def test_a_kitchen_model_file_is_refused_in_one_line(tmp_path):
    from planner.kitchen.model_file import DEFAULT_MODEL_PATH

    text = (
        (ROOT / "protocols" / "movers.toml")
        .read_text()
        .replace("[human_model]", f'[human_model]\nmodel = "{DEFAULT_MODEL_PATH}"', 1)
    )
    (tmp_path / "m.toml").write_text(text)
    protocol = load_protocol(tmp_path / "m.toml")
    a = protocol.domain
    task, cm = a.task(protocol), a.comm(protocol)
    with pytest.raises(BadInput, match="not a Movers model"):
        a.robot("CommPlan", task, cm, a.robot_settings(protocol), model_path=protocol.model_path())


def test_a_sweep_runs_on_movers_pilot_people():
    """`sweep movers`: paired trials of the three robots on Movers pilot people, their paired
    differences, messages by Movers' kinds, and no headroom (a Movers box needs both movers)."""
    from commplan_study.benchmarks.sweep import run_sweep
    from commplan_study.design.protocol import with_overrides

    protocol = with_overrides(
        load_protocol(ROOT / "protocols" / "movers.toml"),
        {"planner.scenarios": 60, "planner.depth": 40},
    )
    result = run_sweep(
        protocol, [("planner.budget.trials", [20])], trials=3, workers=1, progress=False
    )
    (point,) = result["points"]
    assert "headroom" not in point and result["pilot_seed"] == 4417
    r = {c: np.array(v) for c, v in point["rewards"].items()}
    assert point["contrasts"]["CommPlan - Silent"]["mean"] == pytest.approx(
        (r["CommPlan"] - r["Silent"]).mean()
    )
    kinds = point["conditions"]["Hand-crafted"]["messages_by_type"]
    assert set(kinds) == {"command", "inform", "ask"}
    assert sum(kinds.values()) == pytest.approx(
        point["conditions"]["Hand-crafted"]["messages_per_trial"]
    )


def test_the_robot_plans_with_the_model_file_its_protocol_names(run, tmp_path):
    """`[human_model] model`: the study's CommPlan plans with the learned file's AMM, and a file
    rewritten in place (another AMM) is read again, not the cached one."""
    import shutil

    from commplan_study.domains.movers.demonstrations import learn_model_file

    out, _ = run
    protocol = load_protocol(out / "study" / "protocol.toml")
    d = protocol.domain
    task, cm, settings = d.task(protocol), d.comm(protocol), d.robot_settings(protocol)
    path = protocol.model_path()
    assert path.samefile(out / "model" / "interim_model.npz")
    robot = d.robot("CommPlan", task, cm, settings, model_path=path)
    assert np.array_equal(robot.pomdp.human_model.interim.pi_H, read_model_file(task, path).pi_H)
    copy = tmp_path / "model.npz"
    shutil.copy(path, copy)
    first = d.robot("CommPlan", task, cm, settings, model_path=copy).pomdp.human_model
    # one model object per file and contents (its bound tables are computed once)
    assert d.robot("CommPlan", task, cm, settings, model_path=copy).pomdp.human_model is first
    (tmp_path / "three").mkdir()
    for p in sorted((out / "demonstrations").glob("P*"))[:3]:
        (tmp_path / "three" / p.name).symlink_to(p)
    learn_model_file(tmp_path / "three", copy, {"people": 3, "seed": DEMONSTRATOR_SEED})
    other = d.robot("CommPlan", task, cm, settings, model_path=copy).pomdp.human_model
    assert other is not first and not np.array_equal(other.interim.pi_H, first.interim.pi_H)
