"""Replay of trial logs in Rerun: the .rrd is read back with the rerun SDK and checked entity by
entity against the MCAP log it came from.

Reading: rerun 0.41 reads .rrd files through `rerun.chunk.RrdReader` (its dataframe reader,
`ChunkStore.reader`, needs the optional `datafusion` extra, which this project does not install),
so the tests gather each entity's chunks into one Arrow table with its `step` column.
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pyarrow as pa
import pytest

from commplan_study import cli, replay
from commplan_study.domains.kitchen import models
from commplan_study.domains.kitchen import replay as kitchen_replay
from commplan_study.cli.trial import one_trial
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.domains.kitchen.log_scene import (
    ASK_SHOWN_S,
    HUMAN_WORDS_SHOWN_S,
    ROBOT_MESSAGE_SHOWN_S,
)
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.trial.loop import run_trial, trial_metadata
from planner.kitchen import comm
from planner.kitchen.policies import Decision, GreedyNoComm
from planner.kitchen.task import WAIT

rr = pytest.importorskip("rerun")


@pytest.fixture(autouse=True)
def strict_rerun():
    """A RerunWarning (e.g. a column of the wrong length, which drops the entity) fails the test."""
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


# --- logs to replay ----------------------------------------------------------------------------


class TalkingPolicy:
    """The greedy robot plus what the CommPlan policy will add: a message every 12 steps
    (cycling through all six of Appendix D) and a belief over x_H every step. It idles for the
    first `idle` steps so that, with a step limit, the trial is truncated (not completed)."""

    name = "talking-test"

    def __init__(self, task, idle=0):
        self.inner, self.idle = GreedyNoComm(task), idle

    def reset(self, observation, rng):
        self.inner.reset(observation, rng)
        self.k = 0

    def update(self, observation):
        self.inner.update(observation)

    def act(self, observation):
        k, self.k = self.k, self.k + 1
        action = WAIT if k < self.idle else self.inner.act(observation).robot_action
        message = (k // 12) % len(comm.ROBOT_MESSAGES) if k % 12 == 0 else comm.NO_MESSAGE
        b = np.full(len(comm.SUBGOALS), 1.0)
        b[k % len(comm.SUBGOALS)] += 1.0 + (k % 7)  # varies with k, so a misplaced row shows
        return Decision(action, message, b / b.sum(), {"effort": 10 * k + 1})


def write_log(
    path,
    policy_factory,
    *,
    seed=3,
    participant="P03",
    condition="CommPlan",
    position=6,
    repetition=1,
    max_steps=1500,
    metadata_extra=None,
    flush_every_s=0.5,
):
    task, comm_model = models.default_task(), models.default_comm()
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 3), comm_model)
    meta = trial_metadata(
        condition=condition,
        seed=seed,
        task=task,
        comm_model=comm_model,
        human=human,
        participant=participant,
        position=position,
        repetition=repetition,
    )
    meta.update(metadata_extra or {})
    writer = TrialLogWriter(path, meta, flush_every_s=flush_every_s)
    run_trial(
        task, comm_model, policy_factory(task), human, seed, writer=writer, max_steps=max_steps
    )
    return Path(path)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay-logs")
    greedy = d / "greedy.mcap"
    one_trial("greedy", 3, greedy)  # what `commplan-study trial` writes
    talking = write_log(
        d / "talking.mcap", lambda task: TalkingPolicy(task, idle=270), max_steps=300
    )
    # flushed every step, as a live (paced) trial is: a fast `trial` is one zstd chunk, of which a
    # cut keeps nothing
    live = write_log(
        d / "live.mcap",
        GreedyNoComm,
        participant="P02",
        condition="Silent",
        position=3,
        repetition=2,
        flush_every_s=0.0,
    )
    return {"greedy": greedy, "talking": talking, "live": live, "dir": d}


# --- reading an .rrd back --------------------------------------------------------------------


def read_rrd(path) -> dict[str, dict]:
    """{recording name: {entity: pa.Table of its temporal rows, sorted by step}}, plus each
    recording's static entities under the key '__static__'."""
    reader = rr.chunk.RrdReader(path)
    out = {}
    for store in reader.recordings():
        temporal, static, name = defaultdict(list), {}, None
        for chunk in reader.stream(store=store).to_chunks():
            batch = chunk.to_record_batch()
            if chunk.entity_path == "/__properties" and "RecordingInfo:name" in batch.schema.names:
                name = batch.column("RecordingInfo:name").to_pylist()[0][0]
            elif chunk.is_static:
                static.setdefault(chunk.entity_path, []).append(pa.Table.from_batches([batch]))
            else:
                temporal[chunk.entity_path].append(pa.Table.from_batches([batch]))
        tables = {
            e: pa.concat_tables(ts, promote_options="permissive").sort_by("step")
            for e, ts in temporal.items()
        }
        tables["__static__"] = static
        out[name] = tables
    return out


def col(table: pa.Table, name: str) -> list:
    """A component column, one list (the row's instances) per row."""
    return table.column(name).to_pylist()


def only(recordings: dict) -> dict:
    assert len(recordings) == 1, list(recordings)
    return next(iter(recordings.values()))


def replay_save(capsys, *args) -> tuple[int, str, str]:
    """`commplan-study replay ARGS` in this process: (exit status, stdout, stderr)."""
    status = cli.main(["replay", *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def display(cells) -> list[list[float]]:
    return [[float(x), -float(y)] for x, y in cells]


# --- Must show: a log from `trial` -> .rrd that verifies, every entity one row per step --------


def test_trial_log_saves_an_rrd_that_rerun_verifies(logs, tmp_path, capsys):
    out = tmp_path / "T.rrd"
    status, said, err = replay_save(capsys, logs["greedy"], "--save", out)
    assert status == 0, err
    assert out.is_file() and f"wrote {out}" in said and "1 recording" in said
    cli_exe = replay._rerun_cli()
    done = subprocess.run([cli_exe, "rrd", "verify", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "verified without error" in done.stdout + done.stderr


def test_every_entity_has_one_row_per_step_and_the_logged_values(logs, tmp_path, capsys):
    out = tmp_path / "T.rrd"
    assert replay_save(capsys, logs["greedy"], "--save", out)[0] == 0
    log = read_trial(logs["greedy"])
    n = len(log.records)
    rec = only(read_rrd(out))
    for entity in kitchen_replay.ENTITIES + ("/kitchen/human/subgoal", "/state/x_H"):
        assert entity in rec, entity
        steps = rec[entity].column("step").to_pylist()
        assert steps == list(range(n)), entity
        t = rec[entity].column("time").cast(pa.int64()).to_pylist()  # duration in ns
        assert t == [round(r["t_s"] * 1e9) for r in log.records], entity
    assert display([r["state"]["human_cell"] for r in log.records]) == [
        p[0] for p in col(rec["/kitchen/human/hand"], "Points2D:positions")
    ]
    assert display([r["state"]["robot"]["end_effector"] for r in log.records]) == [
        p[0] for p in col(rec["/kitchen/robot/end_effector"], "Points2D:positions")
    ]
    # the target: one box while the robot has one, an empty row while it has none
    # (and as many half-sizes as centres: a half-size alone is drawn, as a box at (0, 0))
    targets = [len(b or []) for b in col(rec["/kitchen/robot/target"], "Boxes2D:centers")]
    assert targets == [int(r["state"]["robot"]["target"] is not None) for r in log.records]
    assert [
        len(b or []) for b in col(rec["/kitchen/robot/target"], "Boxes2D:half_sizes")
    ] == targets
    assert "Boxes2D:half_sizes" not in static_components(rec, "/kitchen/robot/target")
    # cups: four per step, juice-coloured exactly where the log says filled
    colors = col(rec["/kitchen/cups"], "Points2D:colors")
    juice = (
        (kitchen_replay.JUICE[0] << 24)
        | (kitchen_replay.JUICE[1] << 16)
        | (kitchen_replay.JUICE[2] << 8)
        | 0xFF
    )
    assert [[c == juice for c in row] for row in colors] == [
        r["state"]["cups_filled"] for r in log.records
    ]
    assert [lbl[0] for lbl in col(rec["/kitchen/pitcher"], "Boxes2D:labels")] == [
        f"pitcher {r['state']['pitcher']}/2" for r in log.records
    ]
    cumulative = [v[0] for v in col(rec["/reward/cumulative"], "Scalars:scalars")]
    assert cumulative[-1] == pytest.approx(log.summary["shared_reward"])
    assert [v[0] for v in col(rec["/reward/step/total"], "Scalars:scalars")] == [
        r["reward"]["total"] for r in log.records
    ]
    assert [s[0] for s in col(rec["/state/x_H"], "StateChange:state")] == [
        r["human"]["subgoal"] for r in log.records
    ]
    # the kitchen itself: grid and the six labelled landmarks, at the task's cells
    # Rerun 0.41 draws one box per half-size: six centres need six half-sizes, or it draws L1 alone
    static = rec["__static__"]
    cells = display([c for _, c in sorted(models.default_task().params.landmarks)])
    assert col(static["/kitchen/landmarks"][0], "Boxes2D:centers")[0] == cells
    assert len(col(static["/kitchen/landmarks"][0], "Boxes2D:half_sizes")[0]) == 6
    labels = col(static["/kitchen/landmark_names"][0], "Points2D:labels")[0]
    assert [lbl.split()[0] for lbl in labels] == ["L1", "L2", "L3", "L4", "L5", "L6"]
    names_at = col(static["/kitchen/landmark_names"][0], "Points2D:positions")[0]
    assert all(
        x == cx and cy - 0.5 < y < cy for (x, y), (cx, cy) in zip(names_at, cells)
    )  # in the cell
    assert "/kitchen/grid" in static
    title = col(static["/kitchen/trial"][0], "Points2D:labels")[0][0]
    assert title == f"P01 01-greedy-r1: task completed, {n} steps"
    # a greedy robot keeps no belief and never talks: no belief entities, no robot dialogue
    assert not any(e.startswith("/belief") for e in rec)
    assert "/dialogue/robot" not in rec
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1] == f"{log.records[-1]['t_s']:5.1f} s  task complete: all four meals done"


def unpack_rgba(packed: int) -> tuple[int, int, int]:
    return (packed >> 24) & 0xFF, (packed >> 16) & 0xFF, (packed >> 8) & 0xFF


def contrast(a, b) -> float:
    """WCAG 2 contrast ratio of two sRGB colours (relative luminance, Rec. 709 weights)."""

    def luminance(c):
        lin = [
            (v / 255) / 12.92 if v / 255 <= 0.04045 else ((v / 255 + 0.055) / 1.055) ** 2.4
            for v in c
        ]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    hi, lo = sorted((luminance(a), luminance(b)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)


def test_contrast_reference_values():
    assert contrast((0, 0, 0), (255, 255, 255)) == pytest.approx(21.0)
    assert contrast((118, 118, 118), (255, 255, 255)) == pytest.approx(
        4.54, abs=0.01
    )  # WCAG's grey


def test_every_series_reads_on_the_dark_background(logs, tmp_path, capsys):
    """WCAG's non-text contrast (>= 3:1) against the viewer's background, for every line and marker
    (black ones were all but invisible) and for what the kitchen draws."""
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    static = only(read_rrd(out))["__static__"]
    colours = {}
    for entity, tables in static.items():
        for t in tables:
            for name in t.schema.names:
                if name.endswith(":colors") and not entity.startswith("/kitchen/grid"):
                    colours[entity] = [unpack_rgba(c) for row in col(t, name) for c in row]
    assert {"/reward/step/total", "/reward/cumulative", "/belief/true_x_H", "/belief/L1"} <= set(
        colours
    )
    for entity, cs in colours.items():
        for c in cs:
            assert contrast(c, replay.VIEWER_BACKGROUND) >= 3.0, (entity, c)
    # the hand and the robot stand out from every landmark (the red robot on red L1 did not)
    landmarks = colours["/kitchen/landmarks"]
    for entity in ("/kitchen/human/hand", "/kitchen/robot/end_effector", "/kitchen/robot/arm"):
        (c,) = set(colours[entity])
        assert min(math.dist(c, lm) for lm in landmarks) >= 100, entity


def test_labels_only_where_they_do_not_cover_each_other(logs, tmp_path, capsys):
    """Which entities carry labels: the target box, the x_H arrow, the cups and the end effector
    labelled the cells their labels covered (target over the pitcher, x_H under a cup, 'robot' on L1)."""
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    rec = only(read_rrd(out))
    labelled = {
        e
        for e, t in rec.items()
        if e != "__static__" and any(n.endswith(":labels") for n in t.schema.names)
    }
    labelled |= {
        e
        for e in rec["__static__"]
        if any(n.endswith(":labels") for n in static_components(rec, e))
    }
    assert labelled == {
        "/kitchen/landmark_names",
        "/kitchen/robot/base",
        "/kitchen/pitcher",
        "/kitchen/human/hand",
        "/kitchen/trial",
        "/kitchen/robot/says",
    }
    # in a landmark cell the name is at the top, the cup at the bottom right: no cup (radius 0.14)
    # within a line of label text (about 0.2 of a cell in the default view) of a name
    names_at = col(rec["__static__"]["/kitchen/landmark_names"][0], "Points2D:positions")[0]
    cups_at = col(rec["/kitchen/cups"], "Points2D:positions")[0]
    assert min(math.dist(a, b) for a in names_at for b in cups_at) > 0.14 + 0.2
    # ... and the hand or the end effector in the middle of the cell leaves half a line above it
    static = rec["__static__"]
    radius = max(
        col(static[e][0], "Points2D:radii")[0][0]
        for e in ("/kitchen/human/hand", "/kitchen/robot/end_effector")
    )
    cells = display([c for _, c in sorted(models.default_task().params.landmarks)])
    assert all(cy - y - radius >= 0.1 for (_, y), (_, cy) in zip(names_at, cells))


def static_components(rec: dict, entity: str) -> set[str]:
    return {name for t in rec["__static__"].get(entity, []) for name in t.schema.names}


def test_belief_messages_and_planner_stats_of_a_talking_policy(logs, tmp_path, capsys):
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    log = read_trial(logs["talking"])
    n = len(log.records)
    assert n == 300 and not log.records[-1]["terminated"]  # truncated at the step limit
    rec = only(read_rrd(out))
    for g in comm.SUBGOALS:
        table = rec[f"/belief/{g}"]
        assert table.column("step").to_pylist() == list(range(n))
        assert [v[0] for v in col(table, "Scalars:scalars")] == pytest.approx(
            [r["belief"][g] for r in log.records]
        )
    guess = [s[0] for s in col(rec["/state/x_H_most_likely"], "StateChange:state")]
    assert guess == [max(r["belief"], key=r["belief"].get) for r in log.records]
    # markers every 10 steps and where x_H changes: on every step they merge into one bar
    truth = rec["/belief/true_x_H"]
    subgoal = [r["human"]["subgoal"] for r in log.records]
    want = [
        (r["step"], r["belief"][g])
        for i, (r, g) in enumerate(zip(log.records, subgoal))
        if g and (r["step"] % 10 == 0 or i == 0 or subgoal[i - 1] != g)
    ]
    assert len(want) < n / 5 and any(k % 10 for k, _ in want)
    # (pytest >= 9.2's approx compares flat sequences only: steps exactly, values approximately)
    assert truth.column("step").to_pylist() == [k for k, _ in want]
    assert [v[0] for v in col(truth, "Scalars:scalars")] == pytest.approx([p for _, p in want])
    # dialogue: every robot message at its step, with the text the person saw
    sent = [(r["step"], r["robot"]["message"]) for r in log.records if r["robot"]["message"]]
    robot = rec["/dialogue/robot"]
    assert robot.column("step").to_pylist() == [k for k, _ in sent]
    t_s = {r["step"]: r["t_s"] for r in log.records}
    assert [t[0] for t in col(robot, "TextLog:text")] == [
        f"{t_s[k]:5.1f} s  robot: " + comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(m)]
        for k, m in sent
    ]
    assert len({m for _, m in sent}) == len(comm.ROBOT_MESSAGES)
    said = [(r["step"], r["human"]["utterance"]) for r in log.records if r["human"]["utterance"]]
    if said:  # the simulated human answers "ask" with p_r = 0.9: seed 3 does answer
        human = rec["/dialogue/human"]
        assert human.column("step").to_pylist() == [k for k, _ in said]
    assert [v[0] for v in col(rec["/planner/effort"], "Scalars:scalars")] == [
        10 * k + 1 for k in range(n)
    ]
    assert [v[0] for v in col(rec["/reward/step/comm"], "Scalars:scalars")] == [
        r["reward"]["comm"] for r in log.records
    ]
    assert any(v < 0 for v in (r["reward"]["comm"] for r in log.records))  # messages cost
    # no plotted series is another one again (/comm/cost was /reward/step/comm, in its colour)
    series = {
        e: tuple(v[0] for v in col(t, "Scalars:scalars"))
        for e, t in rec.items()
        if e.startswith(("/reward", "/comm"))
    }
    assert len(set(series.values())) == len(series), sorted(series)
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1].endswith("  step limit reached: task not completed")


def test_several_logs_become_one_rrd_each_named_by_trial(logs, tmp_path, capsys):
    """Rerun 0.41 opens ONE recording of a multi-recording .rrd (a different one each time), so
    several logs are saved one file per trial: `rerun DIR/*.rrd` lists them all, by recording id."""
    out = tmp_path / "P03"
    status, said, err = replay_save(
        capsys, logs["talking"], logs["greedy"], "--save", out, "--json"
    )
    assert status == 0, err
    doc = json.loads(said)
    files = sorted(out.iterdir())
    assert [f.name for f in files] == ["P01-01-G-r1.rrd", "P03-06-CP-r1.rrd"]
    assert sorted(doc["saved"]) == [str(f) for f in files]
    assert [
        (r["name"], r["recording_id"], r["complete"], r["steps"]) for r in doc["recordings"]
    ] == [
        ("P03 06-CommPlan-r1", "P03-06-CP-r1", True, 300),
        ("P01 01-greedy-r1", "P01-01-G-r1", True, len(read_trial(logs["greedy"]).records)),
    ]
    for f in files:
        reader = rr.chunk.RrdReader(f)
        assert [s.recording_id for s in reader.recordings()] == [f.stem]  # one recording each
        assert len(reader.blueprints()) == 1  # and the layout
        done = subprocess.run(
            [replay._rerun_cli(), "rrd", "verify", str(f)], capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
    assert len(only(read_rrd(out / "P03-06-CP-r1.rrd"))["/belief/L1"]) == 300


def test_several_logs_to_one_rrd_file_is_refused(logs, tmp_path, capsys):
    status, said, err = replay_save(
        capsys, logs["talking"], logs["greedy"], "--save", tmp_path / "P03.rrd"
    )
    assert status == 2 and said == "" and err.count("\n") == 1
    assert "--save takes a directory" in err and not list(tmp_path.iterdir())


def test_saving_over_an_existing_trial_file_is_refused(logs, tmp_path, capsys):
    out = tmp_path / "P03"
    assert replay_save(capsys, logs["talking"], logs["greedy"], "--save", out)[0] == 0
    before = {f: f.read_bytes() for f in out.iterdir()}
    status, _, err = replay_save(capsys, logs["talking"], logs["greedy"], "--save", out)
    assert status == 2 and "exists already" in err and err.count("\n") == 1
    assert {f: f.read_bytes() for f in out.iterdir()} == before


def test_same_trial_twice_gets_distinct_names(logs, tmp_path, capsys):
    copy = tmp_path / "again.mcap"
    copy.write_bytes(logs["greedy"].read_bytes())
    out = tmp_path / "twice"
    assert replay_save(capsys, logs["greedy"], copy, "--save", out)[0] == 0
    names = {next(iter(read_rrd(f))) for f in out.iterdir()}
    assert names == {"P01 01-G-r1 [greedy.mcap]", "P01 01-G-r1 [again.mcap]"}  # the list's labels


def test_blueprint_lays_out_kitchen_dialogue_belief_and_plots():
    bp = kitchen_replay.make_blueprint()
    views = []

    def walk(part):
        for child in getattr(part, "contents", []) or []:
            walk(child)
        if hasattr(part, "origin"):
            views.append((type(part).__name__, str(part.origin), getattr(part, "name", None)))

    walk(bp.root_container)
    kinds = [v[0] for v in views]
    assert kinds.count("Spatial2DView") == 1 and "TextLogView" in kinds
    assert "StateTimelineView" in kinds and kinds.count("TimeSeriesView") >= 5
    origins = {v[1] for v in views}
    assert {"/kitchen", "/belief", "/safety", "/reward/cumulative", "/planner/time_ms"} <= origins
    top, lanes = bp.root_container.contents  # the views, and the state lanes under them
    assert type(lanes).__name__ == "StateTimelineView"
    shares = top.column_shares
    assert shares[0] >= max(shares[1:])  # the kitchen column is the widest


def blueprint_views(bp) -> list:
    out = []

    def walk(part):
        for child in getattr(part, "contents", []) or []:
            if not isinstance(child, str):
                walk(child)
        if hasattr(part, "origin"):
            out.append(part)

    walk(bp.root_container)
    return out


def test_plot_time_axes_run_from_the_trial_start():
    """Without a view range the plots open on -20 s .. +30 s around the cursor at 0."""
    views = [
        v
        for v in blueprint_views(kitchen_replay.make_blueprint())
        if type(v).__name__ in ("TimeSeriesView", "StateTimelineView")
    ]
    assert len(views) == 8  # with the person type's, in a tab beside the belief
    for v in views:
        axis = v.properties["TimeAxis"].view_range.as_arrow_array().to_pylist()[0]
        assert axis["start"] == 0 and axis["end"] is None, (v.name, axis)  # absolute 0, open end


def test_dialogue_shows_the_text_with_its_time_and_nothing_else():
    """The viewer sizes a column to its header ('time' shows '+4…'), so the text carries its time
    and is the only column."""
    (view,) = [
        v
        for v in blueprint_views(kitchen_replay.make_blueprint())
        if type(v).__name__ == "TextLogView"
    ]
    cols = view.properties["TextLogColumns"]
    shown = [c["kind"] for c in cols.text_log_columns.as_arrow_array().to_pylist() if c["visible"]]
    assert shown == [3]  # TextLogColumnKind.Body
    assert not any(c["visible"] for c in cols.timeline_columns.as_arrow_array().to_pylist())
    assert replay.dialogue_time(7.8) == "  7.8 s" and replay.dialogue_time(112.5) == "112.5 s"


def test_the_trial_picker_is_open_and_the_state_lanes_fit():
    """Layout figures measured on a 1600 x 900 screenshot (Rerun 0.41, default font): a state
    lane takes 40 points, a view's title bar 30, the top bar and the collapsed time panel 32 each.
    Today's six lanes plus x_H and the robot's guess must fit the States view without scrolling,
    and the lanes span the window's width (beside the kitchen they cut "working" to "workin")."""
    bp = kitchen_replay.make_blueprint()
    assert bp.blueprint_panel.state == "expanded"  # its Sources list is where a trial is picked
    assert bp.time_panel.state == "collapsed"
    lanes = len(
        [
            e
            for e in kitchen_replay.ENTITIES
            + kitchen_replay.BELIEF_ENTITIES
            + kitchen_replay.TRUTH_ENTITIES
            if e.startswith("/state/")
        ]
    )
    assert lanes == 7
    kitchen_share, states_share = kitchen_replay.STATES_ROW_SHARES
    states_height = (900 - 2 * 32) * states_share / (kitchen_share + states_share)
    assert states_height >= 30 + 40 * lanes + 20, states_height
    assert type(bp.root_container).__name__ == "Vertical"
    assert type(bp.root_container.contents[1]).__name__ == "StateTimelineView"


def test_the_subgoals_are_the_planners():
    assert kitchen_replay.SUBGOALS is comm.SUBGOALS


def test_the_plots_have_no_legend_over_their_lines_and_counts_start_at_0(logs):
    """The viewer draws a legend inside the plot, over the lines (the reward legend covered
    them): legends are off and each title names its colours. The collisions axis runs 0..n
    for counts (it ran -1..1 when nothing happened)."""
    views = [
        v
        for v in blueprint_views(kitchen_replay.make_blueprint([read_trial(logs["talking"])]))
        if type(v).__name__ == "TimeSeriesView"
    ]
    for v in views:
        assert v.properties["PlotLegend"].visible.as_arrow_array().to_pylist() == [False], v.name
    (safety,) = [v for v in views if str(v.origin) == "/safety"]
    log = read_trial(logs["talking"])
    stops = sum(bool(r["safety_stop"]) for r in log.records)
    top = max(stops, sum(bool(r["collision"]) for r in log.records), 1)
    assert safety.properties["ScalarAxis"].range.as_arrow_array().to_pylist() == [[0.0, top]]
    assert "red" in safety.name and "orange" in safety.name
    assert kitchen_replay.safety_axis_top([]) == 1.0


def test_the_kitchen_shows_the_message_of_the_moment(logs, tmp_path, capsys):
    """Each robot message is written above the robot base from its step for as long as her page
    shows its banner (6 s; an ask 10 s) or until the next one; nothing between. Her words label
    her hand for 4 s."""
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    rec = only(read_rrd(out))
    log = read_trial(logs["talking"])
    n, dt = len(log.records), log.timestep_s
    says = rec["/kitchen/robot/says"]
    assert says.column("step").to_pylist() == list(range(n))
    labels = [(lbl or [None])[0] for lbl in col(says, "Points2D:labels")]
    sent = [
        (r["step"], comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(r["robot"]["message"])])
        for r in log.records
        if r["robot"]["message"]
    ]
    expected = [None] * n
    for j, (k, text) in enumerate(sent):
        hold = round((10.0 if text == "Where are you going?" else 6.0) / dt)
        end = min(k + hold, sent[j + 1][0] if j + 1 < len(sent) else n, n)
        expected[k:end] = [f"robot: \u201c{text}\u201d"] * (end - k)
    assert labels == expected and len(set(labels)) > 1
    # between two messages far enough apart the kitchen says nothing
    assert replay.shown([(0, "a"), (30, "b")], 60, 0.3, lambda t: 6.0) == (
        ["a"] * 20 + [None] * 10 + ["b"] * 20 + [None] * 10
    )
    hand = [lbl[0] for lbl in col(rec["/kitchen/human/hand"], "Points2D:labels")]
    said = {r["step"] for r in log.records if r["human"]["utterance"]}
    assert all(hand[k].startswith("hand: \u201cI am going to") for k in said)
    assert hand.count("hand") > n / 2


def test_the_kitchens_message_times_are_the_participant_pages():
    """The kitchen shows a message as long as her page did (web/static/participant.js)."""
    js = (Path(replay.__file__).parent / "web" / "static" / "participant.js").read_text()
    assert f"asking ? {ASK_SHOWN_S * 1000:.0f} : {ROBOT_MESSAGE_SHOWN_S * 1000:.0f}" in js
    assert f'$("said").hidden = true; }}, {HUMAN_WORDS_SHOWN_S * 1000:.0f})' in js


# --- Must show: a log whose writer was killed --------------------------------------------------


def test_truncated_log_replays_its_complete_steps_and_says_incomplete(logs, tmp_path, capsys):
    data = logs["live"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    partial = read_trial(cut, verify=False)
    assert not partial.complete and 0 < len(partial.records) < len(read_trial(logs["live"]).records)
    out = tmp_path / "cut.rrd"
    status, _, err = replay_save(capsys, cut, "--save", out)
    assert status == 0
    assert f"{cut}: incomplete log" in err and f"{len(partial.records)} complete steps" in err
    name, rec = next(iter(read_rrd(out).items()))
    # the mark leads: the viewer's recording list cuts a name after about ten characters
    assert name == "\u26a0 P02 03-S-r2"
    assert [s.recording_id for s in rr.chunk.RrdReader(out).recordings()] == [
        "P02-03-S-r2-incomplete"
    ]
    title = col(rec["__static__"]["/kitchen/trial"][0], "Points2D:labels")[0][0]
    # the title under the kitchen has the full name
    assert (
        title
        == f"\u26a0 P02 03-Silent-r2 (incomplete): the log ends after {len(partial.records)} steps"
    )
    for entity in kitchen_replay.ENTITIES:
        assert rec[entity].column("step").to_pylist() == list(range(len(partial.records))), entity
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1].split("  ", 1)[1].startswith("log ends here: the writer did not finish")


def test_a_live_trials_pauses_show_among_its_events(tmp_path, capsys):
    """A paced trial that stood still (her page reconnecting): the replay's events say where,
    why and for how long, though the step times (ideal, 0.3 s apart) cannot show it."""
    from test_trial_log import PausingHuman

    task, comm_model = models.default_task(), models.default_comm()
    human = PausingHuman(
        task, DEFAULT_POPULATION.participant(0, 1), comm_model, pause_at=5, pause_s=0.3
    )
    meta = trial_metadata(
        condition="greedy", seed=2, task=task, comm_model=comm_model, human=human, participant="P01"
    )
    path = tmp_path / "paused.mcap"

    def hook(log_event):
        human.log_event = log_event

    run_trial(
        task,
        comm_model,
        GreedyNoComm(task),
        human,
        2,
        writer=TrialLogWriter(path, meta),
        max_steps=12,
        pace_s=0.02,
        on_log_open=hook,
    )
    out = tmp_path / "paused.rrd"
    assert replay_save(capsys, path, "--save", out)[0] == 0
    rec = only(read_rrd(out))
    rows = list(
        zip(
            rec["/events"].column("step").to_pylist(),
            [t[0] for t in col(rec["/events"], "TextLog:text")],
        )
    )
    said = [text.strip().split("  ", 1)[1] for step, text in rows if step == 5]
    assert said[0].startswith("paused: her page was away (wall clock ")
    assert said[1].startswith("her page lost its connection") and said[2].startswith(
        "her page is back"
    )
    assert said[3].startswith("resumed after 0.3 s (wall clock ")


def test_sigkilled_realtime_trial_replays_up_to_its_last_step(tmp_path, capsys):
    log = tmp_path / "killed.mcap"
    # quick's planner keeps up with 0.3 s a step on a busy machine (hri2020's, 300 trials a
    # decision on its slower arm's larger model, need not)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "trial",
            "--realtime",
            "--protocol",
            "quick",
            "--seed",
            "3",
            "--out",
            str(log),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        # start-up (imports, the MMDP, the simulated human's first decision: seconds on a busy
        # machine) is not the trial: the 1.5 s count from the first step on disk. Until then the
        # file holds only header and metadata (the writer puts channels in the first chunk).
        deadline = time.monotonic() + 90
        while (
            time.monotonic() < deadline
            and proc.poll() is None
            and not (log.exists() and log.stat().st_size > 1500)
        ):
            time.sleep(0.05)
        assert log.exists() and log.stat().st_size > 1500, proc.stderr.read().decode()
        time.sleep(1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    partial = read_trial(log, verify=False)
    assert (
        not partial.complete and len(partial.records) >= 1
    )  # <= 5: 0.3 s per step, if planning keeps up
    out = tmp_path / "killed.rrd"
    status, _, err = replay_save(capsys, log, "--save", out)
    assert status == 0
    assert "incomplete log" in err
    rec = only(read_rrd(out))
    assert rec["/kitchen/human/hand"].column("step").to_pylist() == list(
        range(len(partial.records))
    )


# --- Must show: bad input is one line, exit 2, nothing written -----------------------------------


@pytest.fixture(scope="module")
def bad_logs(logs):
    d = logs["dir"]
    text = d / "notes.mcap"
    text.write_text("not a log\n")
    v2 = write_log(
        d / "v2.mcap",
        lambda task: TalkingPolicy(task),
        max_steps=5,
        metadata_extra={"schema_version": "2"},
    )
    return {
        "not-mcap": (text, "not an MCAP file"),
        "schema": (v2, "schema_version is '2'"),
        "missing": (d / "nope.mcap", "no such file"),
    }


@pytest.mark.parametrize("case", ["not-mcap", "schema", "missing"])
def test_bad_log_is_one_line_exit_2_and_nothing_written(bad_logs, logs, tmp_path, capsys, case):
    path, expect = bad_logs[case]
    out = tmp_path / "x"
    status, _, err = replay_save(capsys, logs["greedy"], path, "--save", out)  # a good log first
    assert status == 2
    assert err.count("\n") == 1 and str(path) in err and expect in err
    assert err.startswith("commplan-study replay: error: ")
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("case", ["not-mcap", "schema", "missing"])
def test_bad_log_in_a_subprocess(bad_logs, tmp_path, case):
    path, expect = bad_logs[case]
    done = subprocess.run(
        ["commplan-study", "replay", str(path), "--save", str(tmp_path / "x.rrd")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and expect in done.stderr and "Traceback" not in done.stderr
    assert done.stdout == ""


def test_bad_save_path(logs, tmp_path, capsys):
    status, _, err = replay_save(capsys, logs["greedy"], "--save", tmp_path / "no" / "x.rrd")
    assert status == 2 and "does not exist" in err and err.count("\n") == 1
    status, _, err = replay_save(capsys, logs["greedy"], "--save", tmp_path / "x.txt")
    assert status == 2 and "ending in .rrd" in err


# --- viewer, serve, import cost ------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_tree(root: int) -> set[int]:
    """`root` and its descendants (from /proc/*/stat: the parent pid follows the command name)."""
    parent = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parent[int(stat.parent.name)] = int(fields[1])
    tree, grew = {root}, True
    while grew:
        kids = {p for p, pp in parent.items() if pp in tree} - tree
        tree |= kids
        grew = bool(kids)
    return tree


def listening_sockets(root: int) -> set[tuple[str, int]]:
    """(address, port) of every TCP socket in LISTEN state held by `root` or a descendant, read
    from the kernel's socket tables /proc/net/tcp and tcp6 (addresses as little-endian words)."""
    inodes = set()
    for pid in process_tree(root):
        for fd in Path(f"/proc/{pid}/fd").glob("*"):
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            (hex_ip, hex_port), state, inode = fields[1].split(":"), fields[3], fields[9]
            if state != "0A" or inode not in inodes:
                continue
            raw = bytes.fromhex(hex_ip)
            words = b"".join(raw[k : k + 4][::-1] for k in range(0, len(raw), 4))
            found.add((str(ipaddress.ip_address(words)), int(hex_port, 16)))
    return found


def start_serve(log, *extra):
    """`replay LOG --serve` on free ports, once it says it is serving: (process, gRPC port, web
    port, what it printed)."""
    grpc_port, web_port = free_port(), free_port()
    # Ctrl-C as in a terminal: a test run started in the background (`pytest &`) ignores SIGINT,
    # and its children would inherit that
    proc = subprocess.Popen(
        [
            "commplan-study",
            "replay",
            str(log),
            "--serve",
            "--port",
            str(grpc_port),
            "--web-port",
            str(web_port),
            "--no-browser",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    said, deadline = b"", time.monotonic() + 90
    while b"Ctrl-C stops" not in said:  # unbuffered reads: a readline could sit on a buffered line
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([proc.stdout], [], [], left)[0]:
            proc.kill()
            raise AssertionError(f"replay --serve said nothing in 90 s: {proc.communicate()}")
        chunk = os.read(proc.stdout.fileno(), 65536)
        if not chunk:
            raise AssertionError(f"replay --serve exited early: {proc.communicate()}")
        said += chunk
    return proc, grpc_port, web_port, said.decode()


def stop_serve(proc, sig=signal.SIGINT) -> tuple[int, str]:
    """Stop `replay --serve` as a user would (Ctrl-C, or `kill`); nothing it started may be left."""
    tree = process_tree(proc.pid) - {proc.pid}
    assert tree, "replay --serve runs its server as a child process"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)  # it stops in about a second
    assert not tree & process_tree(1), "replay --serve left its server running"
    return proc.returncode, err.decode()


def test_serve_listens_on_loopback_only_by_default(logs):
    proc, grpc_port, web_port, said = start_serve(logs["greedy"])
    try:
        sockets = listening_sockets(proc.pid)
    finally:
        status, err = stop_serve(proc)
    assert {grpc_port, web_port} <= {port for _, port in sockets}, sockets
    assert all(ipaddress.ip_address(ip).is_loopback for ip, _ in sockets), sockets
    assert (
        f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        in said
    )
    assert f"rerun+http://127.0.0.1:{grpc_port}/proxy" in said
    assert status == 0 and "warning" not in err, err


def test_serve_on_all_interfaces_when_told_and_warns(logs):
    proc, grpc_port, web_port, said = start_serve(logs["greedy"], "--host", "0.0.0.0")
    try:
        sockets = listening_sockets(proc.pid)
    finally:
        status, err = stop_serve(proc, signal.SIGTERM)
    assert {("0.0.0.0", grpc_port), ("0.0.0.0", web_port)} <= sockets, sockets
    warnings = [line for line in err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "--host 0.0.0.0: listening beyond this machine" in warnings[0]
    # the URLs name this machine, as another one reaches it
    assert f"http://{socket.gethostname()}:{web_port}/" in said
    assert f"rerun+http://{socket.gethostname()}:{grpc_port}/proxy" in said
    assert status == 0


def test_host_must_be_an_ip_address(logs):
    done = subprocess.run(
        ["commplan-study", "replay", str(logs["greedy"]), "--serve", "--host", "lab-pc"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "--host: expected an IP address" in done.stderr
    assert "Traceback" not in done.stderr


def stop_detached(pid: int, grace_s: float = 15.0) -> None:
    """Ctrl-C to a process that is not our child (the viewer the command left running), waited
    for until it has gone (it saves what it received first), else SIGKILL: a viewer outliving
    the tests once kept running after a CI run."""
    try:
        os.kill(pid, signal.SIGINT)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(pid, signal.SIGKILL)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # `rerun --save` writes none
def test_default_spawns_a_viewer_on_loopback_and_streams_every_trial(logs, tmp_path):
    """`replay LOG` starts the wheel's `rerun` (RERUN_CLI_PATH overrides it) as a native viewer.
    The stand-in is the real rerun binary as a headless server that saves what it receives, so the
    test sees what a viewer would have been sent, and where it listens."""
    received, pidfile = tmp_path / "received.rrd", tmp_path / "viewer.pid"
    fake = tmp_path / "bin" / "rerun"
    fake.parent.mkdir()
    fake.write_text(
        f"#!/bin/sh\necho $$ > {pidfile}\n"
        f'exec {replay._rerun_cli()} "$@" --serve-grpc --save {received}\n'
    )
    fake.chmod(0o755)
    port = free_port()
    env = {**os.environ, "RERUN_CLI_PATH": str(fake)}
    try:
        # output to a file, not a pipe: the spawned viewer inherits it and outlives the command
        with open(tmp_path / "replay.out", "w+") as out:
            done = subprocess.run(
                [
                    "commplan-study",
                    "replay",
                    str(logs["greedy"]),
                    str(logs["talking"]),
                    "--port",
                    str(port),
                    "--json",
                ],
                stdout=out,
                stderr=out,
                env=env,
                timeout=120,
            )
            out.seek(0)
            said = out.read()
            assert done.returncode == 0, said
        assert json.loads(said)["viewer"] == f"rerun+http://127.0.0.1:{port}/proxy"
        sockets = listening_sockets(int(pidfile.read_text()))
        assert port in {p for _, p in sockets} and all(
            ipaddress.ip_address(ip).is_loopback for ip, _ in sockets
        ), sockets
        time.sleep(1.0)
    finally:
        if pidfile.exists():
            stop_detached(int(pidfile.read_text()))
    recs = read_rrd(received)
    assert set(recs) == {"P03 06-CP-r1", "P01 01-G-r1"}  # the recording list's labels
    assert len(recs["P03 06-CP-r1"]["/belief/L2"]) == 300


@pytest.mark.slow  # a live server and a viewer under Xvfb: a demonstration, not CI
def test_serve_hosts_grpc_and_a_web_viewer_until_interrupted(logs):
    proc, grpc_port, web_port, said = start_serve(logs["greedy"])
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
        with socket.create_connection(("127.0.0.1", grpc_port), timeout=5):
            pass
    finally:
        status, _ = stop_serve(proc)
    assert status == 0


@pytest.mark.slow  # a viewer under Xvfb with a software renderer: half a minute
@pytest.mark.skipif(
    not shutil.which("xvfb-run"), reason="needs xvfb-run (apt-get install xvfb mesa-vulkan-drivers)"
)
def test_a_screenshot_of_the_viewer_shows_all_six_landmarks(logs, tmp_path, capsys):
    """The viewer itself, rendering the saved file: each landmark's colour covers the outline of a
    box (a few hundred pixels at 1600 x 900), not just its name (Rerun drew L1's box alone)."""
    out, png = tmp_path / "T.rrd", tmp_path / "shot.png"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    done = subprocess.run(
        [
            "xvfb-run",
            "-a",
            "-s",
            "-screen 0 3400x2000x24",
            replay._rerun_cli(),
            "--bind",
            "127.0.0.1",
            "--port",
            str(free_port()),
            "--renderer",
            "vulkan",
            "--window-size",
            "1600x900",
            "--screenshot-to",
            str(png),
            str(out),
        ],
        capture_output=True,
        timeout=240,
    )
    assert done.returncode == 0 and png.is_file(), done.stderr[-2000:]
    image = plt.imread(png)[..., :3] * 255
    h, w = image.shape[:2]
    kitchen = image[
        int(0.05 * h) : int(0.52 * h), int(0.11 * w) : int(0.45 * w)
    ]  # where the layout puts it
    per_point = (w / 1600) ** 2  # the screenshot is in pixels, the window size in points
    for name, colour in kitchen_replay.LANDMARK_COLORS.items():
        n = (np.linalg.norm(kitchen - np.array(colour), axis=-1) < 30).sum() / per_point
        assert n > 200, (name, n)


def test_the_cli_does_not_import_rerun_until_replay_runs():
    code = (
        "import sys, commplan_study.cli as c; c.build_parser(); "
        "import json; print(json.dumps('rerun' in sys.modules))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) is False


@pytest.mark.slow  # a timed figure or a live server: a benchmark, not CI
def test_a_300_step_trial_converts_in_well_under_a_second(logs, tmp_path):
    log = read_trial(logs["talking"])
    assert len(log.records) == 300
    replay.save_rrd([log], tmp_path / "warm.rrd")  # first use pays rerun's one-off set-up
    t0 = time.perf_counter()
    replay.save_rrd([log], tmp_path / "timed.rrd")
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.5, f"{elapsed:.3f} s for 300 steps"


def test_the_recording_list_tells_every_trial_of_a_participant_apart_in_12_characters():
    """The viewer's recording list shows about 12 characters of a name (Rerun 0.41 cannot widen
    it): the labels of all 13 trials of an hri2020 participant fit and differ; an incomplete
    trial's label starts with the warning sign."""
    from commplan_study.design.protocol import load_protocol
    from commplan_study.design.schedule import make_schedule
    from commplan_study.replay import INCOMPLETE_MARK, picker_label, recording_id

    study = load_protocol("hri2020").study
    for session in make_schedule(study, 6):
        names = [f"{t.participant} {t.log_name.removesuffix('.mcap')}" for t in session]
        labels = [picker_label(n) for n in names]
        assert all(len(x) <= 12 for x in labels), labels
        assert len(set(labels)) == len(labels) == 1 + 3 * study.repetitions
    assert (
        picker_label(f"{INCOMPLETE_MARK} P03 02-CommPlan-r1 (incomplete)")
        == f"{INCOMPLETE_MARK} P03 02-CP-r1"
    )
    # an .rrd not loaded yet is listed by its recording id (about ten characters show)
    assert recording_id("P03 02-CommPlan-r1")[:10] == "P03-02-CP-"


class TypedTalkingPolicy(TalkingPolicy):
    """TalkingPolicy plus what a typed robot adds (planner.kitchen.typed_model): a posterior over
    the 3 x 3 person types every step, varying with the step."""

    name = "typed-talking-test"

    def act(self, observation):
        from planner.kitchen.typed_model import type_grid

        d = super().act(observation)
        types = type_grid()
        p = np.arange(1.0, 10.0) + (observation.step % 9) * np.eye(9)[observation.step % 9]
        theta = {
            "types": {n: [getattr(t, n) for t in types] for n in ("p_c1", "pref_l1")},
            "p": (p / p.sum()).tolist(),
        }
        return Decision(d.robot_action, d.message, d.belief, d.stats, theta_belief=theta)


def test_a_typed_robots_person_type_posterior_is_drawn_with_her_true_values(tmp_path, capsys):
    from planner.kitchen.typed_model import histogram_summary, parameter_marginals

    path = write_log(tmp_path / "typed.mcap", TypedTalkingPolicy, max_steps=60)
    out = tmp_path / "typed.rrd"
    assert replay_save(capsys, path, "--save", out)[0] == 0
    log = read_trial(path)
    rec = only(read_rrd(out))
    truth = log.metadata["human"]
    for name in ("p_c1", "pref_l1"):
        want = [
            histogram_summary(
                *parameter_marginals(r["theta_belief"]["types"], r["theta_belief"]["p"])[name]
            )
            for r in log.records
        ]
        for part in ("mean", "lo", "hi"):
            table = rec[f"/theta/{name}/{part}"]
            assert table.column("step").to_pylist() == list(range(len(log.records)))
            assert [v[0] for v in col(table, "Scalars:scalars")] == pytest.approx(
                [w[part] for w in want]
            )
        marks = rec[f"/theta/{name}/true"]
        assert marks.column("step").to_pylist() == list(range(0, len(log.records), 10))
        assert [v[0] for v in col(marks, "Scalars:scalars")] == pytest.approx(
            [truth[name]] * len(marks)
        )


def test_an_untyped_robots_log_has_no_person_type(logs, tmp_path, capsys):
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    assert not any(e.startswith("/theta") for e in only(read_rrd(out)))
