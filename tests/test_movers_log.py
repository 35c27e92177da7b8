"""A Movers trial's log (issue 44): written through the generic writer with the domain's own
scene (`domains.movers.log_scene`), read back by `log.read_trial` (its summary recomputed from
the steps), its dialogue the Movers words, and its Foxglove channels decoded by a second reader
(google.protobuf from the schema bytes in the file) and checked against the step records."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from test_foxglove_log import decoded

from commplan_study.assembly import assemble
from commplan_study.design.protocol import load_protocol
from commplan_study.domains.movers.log_scene import METRICS_FIELDS, MoversGeometry
from commplan_study.log import TrialLogWriter, read_trial, summarize_steps
from planner.movers import comm

PROTOCOL = Path(__file__).resolve().parents[1] / "protocols" / "movers.toml"


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A Hand-crafted trial (it informs and asks: the dialogue has both speakers)."""
    a = assemble(load_protocol(PROTOCOL))
    human = a.simulated_human(a.person(a.protocol.settings.pilot.seed, 3))
    meta = a.metadata(condition="Hand-crafted", seed=11, human=human, participant="P01")
    path = tmp_path_factory.mktemp("movers-log") / "t.mcap"
    summary = a.run(a.robot("Hand-crafted"), human, 11, writer=TrialLogWriter(path, meta))
    return path, summary, read_trial(path)


def test_the_log_reads_back_with_its_summary_recomputed(logged):
    path, summary, log = logged
    assert log.complete and log.completed and not log.problems
    assert (
        log.metadata["task"]["domain"] == "movers" and log.metadata["condition"] == "Hand-crafted"
    )
    assert log.summary == summary == summarize_steps(log.records, log.timestep_s)
    assert summary["n_robot_comm"] > 0 and summary["collisions"] == 0
    # the dialogue is the Movers words: every robot message's text, at its step's time
    said = [(u["name"], u["message"]) for u in log.utterances]
    robot = [
        ("robot", comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(r["robot"]["message"])])
        for r in log.records
        if r["robot"]["message"]
    ]
    assert [s for s in said if s[0] == "robot"] == robot
    assert any(s[0] == "human" for s in said)  # her answer to an ask
    human = [r["human"]["utterance"] for r in log.records if r["human"]["utterance"]]
    assert sorted(m for n, m in said if n == "human") == sorted(human)
    # a step's next state is the next step's state (the record's MMDP index)
    assert all(r["next_state"] == n["state"]["index"] for r, n in zip(log.records, log.records[1:]))


def test_the_foxglove_scene_is_the_grid(logged):
    path, _, log = logged
    msgs, schemas = decoded(path)
    assert "/foxglove/kitchen" not in schemas
    assert schemas["/foxglove/movers"][0] == "foxglove.SceneUpdate"
    assert schemas["/commplan/metrics"][0] == "commplan.MoversMetrics"
    (static,) = [m for _, m in msgs["/foxglove/movers"]]
    ids = {e.id: e for e in static.entities}
    geo = MoversGeometry.from_metadata(log.metadata)
    assert len(ids["walls"].cubes) == len(geo.walls) == 11
    assert {"truck", "place/box-1", "place/box-2", "place/box-3"} <= set(ids)
    scene = [m for _, m in msgs["/foxglove/scene"]]
    assert len(scene) == len(log.records)
    for update, r in zip(scene, log.records):
        e = {x.id: x for x in update.entities}
        hx, hy = geo.xy(r["state"]["human_cell"])
        assert e["person"].spheres[0].pose.position.y == hy
        assert abs(e["person"].spheres[0].pose.position.x - hx) < 0.25
        assert len(e["boxes"].cubes) == 3
    # the metrics: cumulative reward and the belief, NaN where the robot has none
    metrics = [m for _, m in msgs["/commplan/metrics"]]
    assert [f.name for f in metrics[0].DESCRIPTOR.fields] == list(METRICS_FIELDS)
    assert metrics[-1].reward_cumulative == pytest.approx(log.summary["shared_reward"])
    belief = log.records[0]["belief"]
    assert (belief is None and math.isnan(metrics[0].belief_box_1)) or (
        metrics[0].belief_box_1 == pytest.approx(belief["box-1"])
    )
    logs = [m for _, m in msgs["/foxglove/log"]]
    assert [x.message for x in logs] == [u["message"] for u in log.utterances]
