"""Replay of trial logs in Rerun: the .rrd is read back with the rerun SDK and checked entity by
entity against the MCAP log it came from.

Reading: rerun 0.41 reads .rrd files through `rerun.chunk.RrdReader` (its dataframe reader,
`ChunkStore.reader`, needs the optional `datafusion` extra, which this project does not install),
so the tests gather each entity's chunks into one Arrow table with its `step` column.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from commplan_study import cli, models, replay
from commplan_study.commands import one_trial
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.trial import run_trial, trial_metadata
from planner import comm
from planner.policies import Decision, GreedyNoComm
from planner.task import WAIT

rr = pytest.importorskip("rerun")


@pytest.fixture(autouse=True)
def strict_rerun():
    """A RerunWarning (e.g. a column of the wrong length, which drops the entity) fails the test."""
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


# --- logs to replay ----------------------------------------------------------------------------


class TalkingPolicy:
    """The greedy placeholder plus what the CommPlan policy will add: a message every 12 steps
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
        b[k % len(comm.SUBGOALS)] += 1.0 + (k % 7)   # varies with k, so a misplaced row shows
        return Decision(action, message, b / b.sum(), {"effort": 10 * k + 1})


def write_log(path, policy_factory, *, seed=3, participant="P03", condition="CommPlan", position=6,
              repetition=1, max_steps=1500, metadata_extra=None, flush_every_s=0.5):
    task, comm_model = models.default_task(), models.default_comm()
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 3), comm_model)
    meta = trial_metadata(condition=condition, seed=seed, task=task, comm_model=comm_model,
                          human=human, participant=participant, position=position,
                          repetition=repetition)
    meta.update(metadata_extra or {})
    writer = TrialLogWriter(path, meta, flush_every_s=flush_every_s)
    run_trial(task, comm_model, policy_factory(task), human, seed, writer=writer, max_steps=max_steps)
    return Path(path)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay-logs")
    greedy = d / "greedy.mcap"
    one_trial("greedy", 3, greedy)                      # what `commplan-study trial` writes
    talking = write_log(d / "talking.mcap", lambda task: TalkingPolicy(task, idle=270), max_steps=300)
    # flushed every step, as a live (paced) trial is: a fast `trial` is one zstd chunk, of which a
    # cut keeps nothing
    live = write_log(d / "live.mcap", GreedyNoComm, participant="P02", condition="Silent", position=3,
                     repetition=2, flush_every_s=0.0)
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
        tables = {e: pa.concat_tables(ts, promote_options="permissive").sort_by("step")
                  for e, ts in temporal.items()}
        tables["__static__"] = static
        out[name] = tables
    return out


def col(table: pa.Table, name: str) -> list:
    """A component column, one list (the row's instances) per row."""
    return table.column(name).to_pylist()


def only(recordings: dict) -> dict:
    assert len(recordings) == 1, list(recordings)
    return next(iter(recordings.values()))


def replay_save(capsys, *args) -> tuple[int, str]:
    status = cli.main(["replay", *map(str, args)])
    return status, capsys.readouterr().err


def display(cells) -> list[list[float]]:
    return [[float(x), -float(y)] for x, y in cells]


# --- Must show: a log from `trial` -> .rrd that verifies, every entity one row per step --------


def test_trial_log_saves_an_rrd_that_rerun_verifies(logs, tmp_path, capsys):
    out = tmp_path / "T.rrd"
    status, err = replay_save(capsys, logs["greedy"], "--save", out)
    assert status == 0, err
    assert out.is_file() and "1 recording" in err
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
    for entity in replay.ENTITIES + ("/kitchen/human/subgoal", "/state/x_H"):
        assert entity in rec, entity
        steps = rec[entity].column("step").to_pylist()
        assert steps == list(range(n)), entity
        t = rec[entity].column("time").cast(pa.int64()).to_pylist()   # duration in ns
        assert t == [round(r["t_s"] * 1e9) for r in log.records], entity
    assert display([r["state"]["human_cell"] for r in log.records]) == [
        p[0] for p in col(rec["/kitchen/human/hand"], "Points2D:positions")]
    assert display([r["state"]["robot"]["end_effector"] for r in log.records]) == [
        p[0] for p in col(rec["/kitchen/robot/end_effector"], "Points2D:positions")]
    # the target: one box while the robot has one, an empty row while it has none
    targets = [len(b or []) for b in col(rec["/kitchen/robot/target"], "Boxes2D:centers")]
    assert targets == [int(r["state"]["robot"]["target"] is not None) for r in log.records]
    # cups: four per step, juice-coloured exactly where the log says filled
    colors = col(rec["/kitchen/cups"], "Points2D:colors")
    juice = (replay.JUICE[0] << 24) | (replay.JUICE[1] << 16) | (replay.JUICE[2] << 8) | 0xFF
    assert [[c == juice for c in row] for row in colors] == [r["state"]["cups_filled"] for r in log.records]
    assert [lbl[0] for lbl in col(rec["/kitchen/pitcher"], "Boxes2D:labels")] == [
        f"pitcher {r['state']['pitcher']}/2" for r in log.records]
    cumulative = [v[0] for v in col(rec["/reward/cumulative"], "Scalars:scalars")]
    assert cumulative[-1] == pytest.approx(log.summary["shared_reward"])
    assert [v[0] for v in col(rec["/reward/step/total"], "Scalars:scalars")] == [
        r["reward"]["total"] for r in log.records]
    assert [s[0] for s in col(rec["/state/x_H"], "StateChange:state")] == [
        r["human"]["subgoal"] for r in log.records]
    # the kitchen itself: grid and the six labelled landmarks, at the task's cells
    static = rec["__static__"]
    labels = col(static["/kitchen/landmarks"][0], "Boxes2D:labels")[0]
    assert [lbl.split()[0] for lbl in labels] == ["L1", "L2", "L3", "L4", "L5", "L6"]
    centers = col(static["/kitchen/landmarks"][0], "Boxes2D:centers")[0]
    assert centers == display([c for _, c in sorted(models.default_task().params.landmarks)])
    assert "/kitchen/grid" in static
    # a greedy robot keeps no belief and never talks: no belief entities, no robot dialogue
    assert not any(e.startswith("/belief") for e in rec)
    assert "/dialogue/robot" not in rec
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1] == "task complete: all four meals done"


def test_belief_messages_and_planner_stats_of_a_talking_policy(logs, tmp_path, capsys):
    out = tmp_path / "talk.rrd"
    assert replay_save(capsys, logs["talking"], "--save", out)[0] == 0
    log = read_trial(logs["talking"])
    n = len(log.records)
    assert n == 300 and not log.records[-1]["terminated"]   # truncated at the step limit
    rec = only(read_rrd(out))
    for g in comm.SUBGOALS:
        table = rec[f"/belief/{g}"]
        assert table.column("step").to_pylist() == list(range(n))
        assert [v[0] for v in col(table, "Scalars:scalars")] == pytest.approx(
            [r["belief"][g] for r in log.records])
    guess = [s[0] for s in col(rec["/state/x_H_most_likely"], "StateChange:state")]
    assert guess == [max(r["belief"], key=r["belief"].get) for r in log.records]
    truth = rec["/belief/true_x_H"]
    want = [(r["step"], r["belief"][r["human"]["subgoal"]]) for r in log.records if r["human"]["subgoal"]]
    # (pytest >= 9.2's approx compares flat sequences only: steps exactly, values approximately)
    assert truth.column("step").to_pylist() == [k for k, _ in want]
    assert [v[0] for v in col(truth, "Scalars:scalars")] == pytest.approx([p for _, p in want])
    # dialogue: every robot message at its step, with the text the person saw
    sent = [(r["step"], r["robot"]["message"]) for r in log.records if r["robot"]["message"]]
    robot = rec["/dialogue/robot"]
    assert robot.column("step").to_pylist() == [k for k, _ in sent]
    assert [t[0] for t in col(robot, "TextLog:text")] == [
        "robot: " + comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(m)] for _, m in sent]
    assert len({m for _, m in sent}) == len(comm.ROBOT_MESSAGES)
    said = [(r["step"], r["human"]["utterance"]) for r in log.records if r["human"]["utterance"]]
    if said:   # the simulated human answers "ask" with p_r = 0.9: seed 3 does answer
        human = rec["/dialogue/human"]
        assert human.column("step").to_pylist() == [k for k, _ in said]
    assert [v[0] for v in col(rec["/planner/effort"], "Scalars:scalars")] == [10 * k + 1 for k in range(n)]
    assert [v[0] for v in col(rec["/comm/cost"], "Scalars:scalars")] == [r["reward"]["comm"] for r in log.records]
    assert any(v < 0 for v in (r["reward"]["comm"] for r in log.records))  # messages cost
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1] == "step limit reached: task not completed"


def test_several_logs_become_one_recording_each_in_one_rrd(logs, tmp_path, capsys):
    out = tmp_path / "P03.rrd"
    status, err = replay_save(capsys, logs["talking"], logs["greedy"], "--save", out)
    assert status == 0, err
    recs = read_rrd(out)
    assert set(recs) == {"P03 06-CommPlan-r1", "P01 01-greedy-r1"}
    assert len(recs["P03 06-CommPlan-r1"]["/belief/L1"]) == 300
    assert len(recs["P01 01-greedy-r1"]["/kitchen/human/hand"]) == len(read_trial(logs["greedy"]).records)
    assert len(rr.chunk.RrdReader(out).blueprints()) == 1   # one layout, for the application
    done = subprocess.run([replay._rerun_cli(), "rrd", "verify", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_same_trial_twice_gets_distinct_names(logs, tmp_path, capsys):
    copy = tmp_path / "again.mcap"
    copy.write_bytes(logs["greedy"].read_bytes())
    out = tmp_path / "twice.rrd"
    assert replay_save(capsys, logs["greedy"], copy, "--save", out)[0] == 0
    assert set(read_rrd(out)) == {"P01 01-greedy-r1 [greedy.mcap]", "P01 01-greedy-r1 [again.mcap]"}


def test_blueprint_lays_out_kitchen_dialogue_belief_and_plots():
    bp = replay.make_blueprint()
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
    assert bp.root_container.column_shares[0] > bp.root_container.column_shares[1]  # kitchen large


# --- Must show: a log whose writer was killed --------------------------------------------------


def test_truncated_log_replays_its_complete_steps_and_says_incomplete(logs, tmp_path, capsys):
    data = logs["live"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    partial = read_trial(cut, verify=False)
    assert not partial.complete and 0 < len(partial.records) < len(read_trial(logs["live"]).records)
    out = tmp_path / "cut.rrd"
    status, err = replay_save(capsys, cut, "--save", out)
    assert status == 0
    assert f"{cut}: incomplete log" in err and f"{len(partial.records)} complete steps" in err
    name, rec = next(iter(read_rrd(out).items()))
    assert name == "P02 03-Silent-r2 (incomplete)"
    for entity in replay.ENTITIES:
        assert rec[entity].column("step").to_pylist() == list(range(len(partial.records))), entity
    events = [t[0] for t in col(rec["/events"], "TextLog:text")]
    assert events[-1].startswith("log ends here: the writer did not finish")


def test_sigkilled_realtime_trial_replays_up_to_its_last_step(tmp_path, capsys):
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "commplan_study.cli", "trial", "--realtime",
                             "--seed", "3", "--out", str(log)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # start-up (imports, the MMDP, the simulated human's first decision: seconds on a busy
        # machine) is not the trial: the 1.5 s count from the first step on disk. Until then the
        # file holds only header and metadata (the writer puts channels in the first chunk).
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None and not (
                log.exists() and log.stat().st_size > 1500):
            time.sleep(0.05)
        assert log.exists() and log.stat().st_size > 1500, proc.stderr.read().decode()
        time.sleep(1.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    partial = read_trial(log, verify=False)
    assert not partial.complete and len(partial.records) >= 1   # <= 5: 0.3 s per step, if planning keeps up
    out = tmp_path / "killed.rrd"
    status, err = replay_save(capsys, log, "--save", out)
    assert status == 0
    assert "incomplete log" in err
    rec = only(read_rrd(out))
    assert rec["/kitchen/human/hand"].column("step").to_pylist() == list(range(len(partial.records)))


# --- Must show: bad input is one line, exit 2, nothing written -----------------------------------


@pytest.fixture(scope="module")
def bad_logs(logs):
    d = logs["dir"]
    text = d / "notes.mcap"
    text.write_text("not a log\n")
    v2 = write_log(d / "v2.mcap", lambda task: TalkingPolicy(task), max_steps=5,
                   metadata_extra={"schema_version": "2"})
    return {"not-mcap": (text, "not an MCAP file"),
            "schema": (v2, "schema_version is '2'"),
            "missing": (d / "nope.mcap", "no such file")}


@pytest.mark.parametrize("case", ["not-mcap", "schema", "missing"])
def test_bad_log_is_one_line_exit_2_and_nothing_written(bad_logs, logs, tmp_path, capsys, case):
    path, expect = bad_logs[case]
    out = tmp_path / "x.rrd"
    status, err = replay_save(capsys, logs["greedy"], path, "--save", out)   # a good log first
    assert status == 2
    assert err.count("\n") == 1 and str(path) in err and expect in err
    assert err.startswith("commplan-study replay: error: ")
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize("case", ["not-mcap", "schema", "missing"])
def test_bad_log_in_a_subprocess(bad_logs, tmp_path, case):
    path, expect = bad_logs[case]
    done = subprocess.run(["commplan-study", "replay", str(path), "--save", str(tmp_path / "x.rrd")],
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and expect in done.stderr and "Traceback" not in done.stderr
    assert done.stdout == ""


def test_bad_save_path(logs, tmp_path, capsys):
    status, err = replay_save(capsys, logs["greedy"], "--save", tmp_path / "no" / "x.rrd")
    assert status == 2 and "does not exist" in err and err.count("\n") == 1
    status, err = replay_save(capsys, logs["greedy"], "--save", tmp_path / "x.txt")
    assert status == 2 and "ending in .rrd" in err


# --- viewer, serve, import cost ------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # `rerun --save` writes none
def test_default_spawns_a_viewer_and_streams_every_trial(logs, tmp_path):
    """`replay LOG` calls rr.spawn, which runs `rerun` from PATH. The stand-in on PATH is the real
    rerun binary as a headless server that saves what it receives, so the test sees what a viewer
    would have been sent."""
    received, pidfile = tmp_path / "received.rrd", tmp_path / "viewer.pid"
    fake = tmp_path / "bin" / "rerun"
    fake.parent.mkdir()
    fake.write_text(f"#!/bin/sh\necho $$ > {pidfile}\n"
                    f"exec {replay._rerun_cli()} \"$@\" --serve-grpc --save {received}\n")
    fake.chmod(0o755)
    port = free_port()
    env = {**os.environ, "PATH": f"{fake.parent}{os.pathsep}{os.environ['PATH']}"}
    try:
        # output to a file, not a pipe: the spawned viewer inherits it and outlives the command
        with open(tmp_path / "replay.err", "w+") as err:
            done = subprocess.run(["commplan-study", "replay", str(logs["greedy"]), str(logs["talking"]),
                                   "--port", str(port)], stdout=err, stderr=err, env=env, timeout=120)
            err.seek(0)
            assert done.returncode == 0, err.read()
        time.sleep(1.0)
    finally:
        if pidfile.exists():
            os.kill(int(pidfile.read_text()), signal.SIGINT)
            time.sleep(1.0)
    recs = read_rrd(received)
    assert set(recs) == {"P03 06-CommPlan-r1", "P01 01-greedy-r1"}
    assert len(recs["P03 06-CommPlan-r1"]["/belief/L2"]) == 300


@pytest.mark.slow  # a timed figure or a live server: a benchmark, not CI
def test_serve_hosts_grpc_and_a_web_viewer_until_interrupted(logs):
    grpc_port, web_port = free_port(), free_port()
    proc = subprocess.Popen(["commplan-study", "replay", str(logs["greedy"]), "--serve", "--port",
                             str(grpc_port), "--web-port", str(web_port), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        deadline = time.monotonic() + 60
        while "serving" not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line or proc.poll() is None, "replay --serve exited early"
        assert f"http://localhost:{web_port}/" in line and f":{grpc_port}/proxy" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
        with socket.create_connection(("127.0.0.1", grpc_port), timeout=5):
            pass
    finally:
        proc.send_signal(signal.SIGINT)
        status = proc.wait(timeout=30)
    assert status == 0


def test_the_cli_does_not_import_rerun_until_replay_runs():
    code = ("import sys, commplan_study.cli as c; c.build_parser(); "
            "import json; print(json.dumps('rerun' in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) is False


@pytest.mark.slow  # a timed figure or a live server: a benchmark, not CI
def test_a_300_step_trial_converts_in_well_under_a_second(logs, tmp_path):
    log = read_trial(logs["talking"])
    assert len(log.records) == 300
    replay.save_rrd([log], tmp_path / "warm.rrd")   # first use pays rerun's one-off set-up
    t0 = time.perf_counter()
    replay.save_rrd([log], tmp_path / "timed.rrd")
    elapsed = time.perf_counter() - t0
    assert elapsed < 0.5, f"{elapsed:.3f} s for 300 steps"
