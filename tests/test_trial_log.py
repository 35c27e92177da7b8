"""Trial loop and MCAP log v1: determinism, other readers, killed writers, summaries."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from commplan_study.errors import BadInput
from commplan_study.log import TrialLogWriter, read_summary, read_trial, summarize_steps
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.trial.loop import run_trial, trial_metadata
from planner.kitchen import comm
from planner.kitchen.policies import Decision, GreedyNoComm


class AskingGreedy(GreedyNoComm):
    """Test policy: the greedy robot that asks every 20 steps and informs once, with a belief."""

    name = "asking"

    def act(self, observation):
        d = super().act(observation)
        msg = comm.NO_MESSAGE
        if observation.step % 20 == 5:
            msg = comm.ASK
        elif observation.step == 12:
            msg = comm.INFORM_L6
        return Decision(d.robot_action, msg, belief=np.full(5, 0.2), stats={"effort": 7})


def logged_trial(task, comm_model, path, seed, policy=None, participant=1, flush_every_s=0.5):
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, participant), comm_model)
    policy = policy or make_policy("greedy", task, comm_model)
    meta = trial_metadata(
        condition=policy.name,
        seed=seed,
        task=task,
        comm_model=comm_model,
        human=human,
        participant=f"P{participant:02d}",
    )
    writer = TrialLogWriter(path, meta, flush_every_s=flush_every_s)
    return run_trial(task, comm_model, policy, human, seed, writer=writer)


def strip_timing(records):
    return [
        {**r, "planner": {k: v for k, v in r["planner"].items() if k != "time_s"}} for r in records
    ]


def test_same_seed_same_steps_one_message_per_step(task, comm_model, tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    sa = logged_trial(task, comm_model, a, seed=3)
    sb = logged_trial(task, comm_model, b, seed=3)
    logged_trial(task, comm_model, c, seed=4)
    la, lb, lc = read_trial(a), read_trial(b), read_trial(c)
    assert la.complete and la.summary == sa and sa == sb
    assert len(la.records) == sa["steps"] and [r["step"] for r in la.records] == list(
        range(sa["steps"])
    )
    assert strip_timing(la.records) == strip_timing(lb.records)
    assert strip_timing(la.records) != strip_timing(lc.records)
    assert sa["completed"] and 150 < sa["steps"] < 500


def test_plain_mcap_reader_and_foxglove_log_schema(task, comm_model, tmp_path):
    path = tmp_path / "t.mcap"
    summary = logged_trial(task, comm_model, path, seed=1, policy=AskingGreedy(task))
    topics, schemas = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.message_encoding != "json":
                continue  # the Foxglove channels (protobuf): tests/test_foxglove_log.py
            payload = json.loads(message.data)
            if channel.topic == "/commplan/comm":
                assert set(payload) >= {"timestamp", "level", "message", "name"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics["/commplan/step"] == summary["steps"]
    assert topics["/commplan/summary"] == 1
    assert schemas["/commplan/comm"] == ("foxglove.Log", "jsonschema", "json")
    assert schemas["/commplan/step"][0] == "commplan.Step"
    assert topics["/commplan/comm"] >= summary["n_robot_comm"] > 0
    assert json.loads(meta["trial"]["schema_version"]) == "1"
    log = read_trial(path)
    texts = [u["message"] for u in log.utterances]
    assert "Where are you going?" in texts and any(
        t.startswith("I am going to location") for t in texts
    )
    df = log.steps
    assert {"reward.total", "human.action", "robot.message", "belief.L1", "planner.effort"} <= set(
        df.columns
    )


def test_summary_is_recomputed_and_a_disagreeing_file_is_refused(task, comm_model, tmp_path):
    path = tmp_path / "t.mcap"
    summary = logged_trial(task, comm_model, path, seed=2)
    log = read_trial(path)
    assert summarize_steps(log.records, 0.3) == summary
    meta, s2 = read_summary(path)
    assert s2 == summary and meta["condition"] == "greedy"
    # a file whose summary lies about the steps
    bad = tmp_path / "bad.mcap"
    w = TrialLogWriter(bad, {"condition": "greedy", "timestep_s": 0.3})
    for r in log.records:
        w.write_step(r)
    w.finish({**summary, "shared_reward": summary["shared_reward"] + 5}, 1.0)
    with pytest.raises(BadInput, match="shared_reward"):
        read_trial(bad)


def test_truncated_file_reads_up_to_last_complete_step(task, comm_model, tmp_path):
    path = tmp_path / "t.mcap"
    # a chunk per step, as when a slow (live) trial is killed: cutting the file halves the steps
    summary = logged_trial(task, comm_model, path, seed=5, flush_every_s=0)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = read_trial(cut)
    assert not log.complete and log.problems
    assert 0 < len(log.records) < summary["steps"]
    assert [r["step"] for r in log.records] == list(range(len(log.records)))


def test_sigkill_mid_trial_leaves_a_readable_incomplete_log(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "trial",
            "--seed",
            "1",
            "--condition",
            "greedy",
            "--realtime",
            "--out",
            str(path),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 30
    # wait until the trial has really started writing steps (model build takes a moment)
    while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 3000):
        time.sleep(0.1)
    time.sleep(1.5)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    log = read_trial(path)
    assert not log.complete and log.summary is None
    assert len(log.records) >= 3  # ~5 steps in 1.5 s at 0.3 s per step, less what was in flight
    assert [r["step"] for r in log.records] == list(range(len(log.records)))


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "commplan_study.cli", *args], capture_output=True, text=True
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["trial", "--condition", "nonsense", "--out", "{tmp}/x.mcap"], "unknown condition"),
        (["trial", "--seed", "-3", "--out", "{tmp}/x.mcap"], "expected an integer >= 0"),
        (["trial", "--condition", "greedy", "--out", "/proc/no/such/dir/x.mcap"], "does not exist"),
        (["trial", "--condition", "greedy", "--out", "{tmp}"], "is a directory"),
        (["inspect", "{tmp}/missing.mcap"], "no such file"),
        (["inspect", "{tmp}/notmcap.mcap"], "not an MCAP file"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path, args, needle):
    (tmp_path / "notmcap.mcap").write_text("hello")
    result = run_cli(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_inspect_reports_a_truncated_log(task, comm_model, tmp_path):
    path = tmp_path / "t.mcap"
    logged_trial(task, comm_model, path, seed=5, flush_every_s=0)
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: int(len(data) * 0.7)])
    result = run_cli("inspect", str(tmp_path / "cut.mcap"), "--json")
    assert result.returncode == 1  # incomplete: neither complete (0) nor bad input (2)
    payload = json.loads(result.stdout)
    assert payload["complete"] is False and payload["summary"] is None


def test_trial_and_model_info_json(tmp_path):
    result = run_cli(
        "trial", "--condition", "greedy", "--seed", "3", "--out", str(tmp_path / "t.mcap"), "--json"
    )
    assert result.returncode == 0, result.stderr
    payload = json.loads(result.stdout)
    assert set(payload) >= {
        "completed",
        "steps",
        "shared_reward",
        "task_time_s",
        "n_robot_comm",
        "collisions",
        "log",
    }
    info = json.loads(run_cli("model-info", "--json").stdout)
    assert (
        info["robot_actions"] == 7 and info["robot_messages"] == 6 and info["pomdp_actions"] == 13
    )
    assert info["pomdp_states"] == info["mmdp_states"] * info["comm_states"] * 5
    # the protocol's task: hri2020's arm takes 3 steps a waypoint (not the default task's 1)
    assert info["mmdp_states"] == 148927


def test_model_info_and_trial_of_another_domain(tmp_path):
    """`model-info --protocol movers`: the Movers domain's sizes (`Domain.model_info`); `trial`
    checks a condition against the protocol's domain and stops at its protocol's max_steps."""
    info = json.loads(run_cli("model-info", "--protocol", "movers", "--json").stdout)
    assert info["mmdp_states"] == 10028 and info["subgoals"] == 4
    assert info["robot_actions"] == 6 and info["robot_messages"] == 7
    assert info["pomdp_actions"] == 13
    assert info["pomdp_states"] == info["mmdp_states"] * info["comm_states"] * 4
    out = tmp_path / "t.mcap"
    result = run_cli("trial", "--protocol", "movers", "--condition", "Oracle", "--out", str(out))
    assert result.returncode == 2 and "unknown condition 'Oracle' of the movers" in result.stderr
    assert not out.exists()


def test_population_draws_depend_on_seed_and_index_only():
    a = DEFAULT_POPULATION.participant(7, 3)
    assert a == DEFAULT_POPULATION.participant(7, 3)
    assert a != DEFAULT_POPULATION.participant(7, 4) and a != DEFAULT_POPULATION.participant(8, 3)


def test_killed_before_the_first_flush_is_an_incomplete_log_of_zero_steps(tmp_path):
    path = tmp_path / "early.mcap"
    w = TrialLogWriter(path, {"condition": "greedy"})
    w.abort()  # as if killed before any step reached the disk
    log = read_trial(path)
    assert not log.complete and log.records == [] and log.summary is None


class LateGreedy(GreedyNoComm):
    """Test policy: the greedy robot that first stays home for 15 steps."""

    name = "late"

    def act(self, observation):
        return Decision(0) if observation.step < 15 else super().act(observation)


def test_the_nth_pour_lasts_as_many_worked_steps_whatever_the_policy(task, comm_model, tmp_path):
    """Common random numbers for the arm: a robot that starts late meets other situations, yet its
    n-th pour or refill takes as many steps of work as the prompt robot's, so a paired comparison
    measures the policies, not the luck of the pours."""
    from planner.kitchen.task import ROBOT_ACTIONS

    def work_per_activity(path):
        out, n = [], 0
        for r in read_trial(path).records:
            s, s2 = r["state"]["index"], r["next_state"]
            n += task.p_finish[s, ROBOT_ACTIONS.index(r["robot"]["action"])] > 0
            if task.cups_mask[s2] != task.cups_mask[s] or task.pitcher[s2] > task.pitcher[s]:
                out.append(n)
                n = 0
        return out

    logged_trial(task, comm_model, tmp_path / "a.mcap", seed=5)
    logged_trial(task, comm_model, tmp_path / "b.mcap", seed=5, policy=LateGreedy(task))
    a, b = work_per_activity(tmp_path / "a.mcap"), work_per_activity(tmp_path / "b.mcap")
    assert len(a) >= 5 and a == b
    assert len(set(a)) > 1  # and they are random: geometric durations, not one constant


class PausingHuman(SimulatedHuman):
    """A simulated person whose session stands still once, as a live one's does while her page
    reconnects: the source logs the pause and the resume through the trial's log hook."""

    def __init__(self, *args, pause_at: int, pause_s: float, **kw):
        super().__init__(*args, **kw)
        self.pause_at, self.pause_s, self.k, self.log_event = pause_at, pause_s, 0, None

    def act(self, s, s_rc, message):
        if self.k == self.pause_at:
            self.log_event("pause", reason="page")
            self.log_event("page_lost")
            time.sleep(self.pause_s)
            self.log_event("page_back")
            self.log_event("resume", paused_s=self.pause_s)
        self.k += 1
        return super().act(s, s_rc, message)


def test_a_paced_trial_logs_its_wall_clock_and_pauses_and_an_unpaced_one_does_not(
    task, comm_model, tmp_path
):
    """Beside each step's ideal time, a paced trial logs the measured one (`wall`), its pauses as
    events, and `timing` in its summary; the rest of the log is what an unpaced trial of the same
    seed logs, and an unpaced log has no wall clock, no event channel and no timing at all."""
    pace_s, pause_at, pause_s, seed = 0.03, 10, 0.4, 3

    def run(path, paced):
        human = PausingHuman(
            task,
            DEFAULT_POPULATION.participant(0, 1),
            comm_model,
            pause_at=pause_at if paced else -1,
            pause_s=pause_s,
        )
        meta = trial_metadata(
            condition="greedy",
            seed=seed,
            task=task,
            comm_model=comm_model,
            human=human,
            participant="P01",
        )

        def hook(log_event):
            human.log_event = log_event

        return run_trial(
            task,
            comm_model,
            make_policy("greedy", task, comm_model),
            human,
            seed,
            writer=TrialLogWriter(path, meta),
            max_steps=40,
            pace_s=pace_s if paced else None,
            on_log_open=hook if paced else None,
            timing=(lambda: {"key_to_screen_ms": {"n": 0}}) if paced else None,
        )

    paced, plain = run(tmp_path / "paced.mcap", True), run(tmp_path / "plain.mcap", False)
    lp, lu = read_trial(tmp_path / "paced.mcap"), read_trial(tmp_path / "plain.mcap")
    assert lp.complete and lu.complete
    # the deterministic content is the same: only `wall` and the planner's clock differ
    no_wall = [{k: v for k, v in r.items() if k != "wall"} for r in lp.records]
    assert strip_timing(no_wall) == strip_timing(lu.records)
    assert {k: v for k, v in paced.items() if k != "timing"} == plain and "timing" not in plain
    assert all("wall" not in r for r in lu.records) and lu.events == []
    with open(tmp_path / "plain.mcap", "rb") as f:
        assert "/commplan/event" not in {
            c.topic for c in make_reader(f).get_summary().channels.values()
        }

    walls = [r["wall"] for r in lp.records]
    assert all(b["t_s"] > a["t_s"] for a, b in zip(walls, walls[1:]))
    assert walls[pause_at]["period_s"] >= pause_s  # the pause is in the step's measured time
    steady = [w["period_s"] for k, w in enumerate(walls) if k not in (0, pause_at)]
    assert np.median(steady) == pytest.approx(pace_s, abs=0.01)
    assert [e["kind"] for e in lp.events] == ["pause", "page_lost", "page_back", "resume"]
    assert {e["step"] for e in lp.events} == {pause_at}
    assert lp.events[0]["t_s"] == pytest.approx(pause_at * task.params.timestep_s)
    assert lp.events[-1]["wall_s"] - lp.events[0]["wall_s"] >= pause_s
    t = lp.summary["timing"]
    assert t == paced["timing"]
    assert t["pauses"]["n"] == 1 and t["pauses"]["total_s"] == pytest.approx(pause_s)
    assert t["pauses"]["each"][0]["step"] == pause_at and t["page_reloads"] == 1
    assert t["step_period_s"]["n"] == len(lp.records) - 2  # neither step 0 nor the paused one
    assert t["step_period_s"]["p50"] == pytest.approx(pace_s, abs=0.01)
    assert t["step_period_s"]["max"] < pause_s and t["key_to_screen_ms"] == {"n": 0}
    from commplan_study.log import timing_text  # as `trial` and `inspect` print it

    assert "; 1 pause(s), 0.4 s; 1 reload(s); 0 missed deadline(s)" in timing_text(t)


def _first_chunk(data: bytes) -> int:
    """The offset of the first Chunk record (opcode 0x06) of an MCAP file: records are an opcode
    byte and a uint64 length after the 8 magic bytes."""
    at = 8
    while data[at] != 0x06:
        at += 9 + int.from_bytes(data[at + 1 : at + 9], "little")
    return at


def test_garbage_bytes_anywhere_in_a_log_are_damage_not_a_traceback(task, comm_model, tmp_path):
    """Issue 29 item 1: 7 garbage bytes in a trial's MCAP gave `OverflowError` (a chunk's length
    field) or `KeyError` (a record inside a chunk); at every position the file now reads as a
    damaged (incomplete) log or a BadInput, and `inspect` says so, exit 1."""
    path = tmp_path / "t.mcap"
    logged_trial(task, comm_model, path, seed=5)
    data = path.read_bytes()
    rng = np.random.default_rng(29)
    damaged = tmp_path / "damaged.mcap"
    for offset in range(8, len(data) - 7, 67):
        for garbage in (b"\xff" * 7, bytes(rng.integers(0, 256, 7, dtype=np.uint8))):
            damaged.write_bytes(data[:offset] + garbage + data[offset + 7 :])
            for read in (read_trial, read_summary):
                try:
                    read(damaged)
                except BadInput:
                    pass
    # the first chunk's length field set to 2^56 - 1: the case
    at = _first_chunk(data)
    damaged.write_bytes(data[: at + 1] + b"\xff" * 7 + data[at + 8 :])
    log = read_trial(damaged)
    assert not log.complete and any("damaged" in p for p in log.problems)
    result = run_cli("inspect", str(damaged))
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert "INCOMPLETE" in result.stdout and str(damaged) in result.stdout


def test_the_log_schema_reference_in_docs_is_the_writers_schemas_rendered():
    """docs/log-schema.md is `log.schema_reference()`: generated from the very schema dicts the
    writer registers, so it cannot drift (regenerate: python -c "from commplan_study.log import
    schema_reference; open('docs/log-schema.md', 'w').write(schema_reference())")."""
    from pathlib import Path

    from commplan_study.log import STEP_SCHEMA, schema_reference

    doc = (Path(__file__).resolve().parents[1] / "docs" / "log-schema.md").read_text()
    assert doc == schema_reference()
    for field in STEP_SCHEMA["required"]:
        assert f"| `{field}` |" in doc
    assert "| `reward.total` | number |" in doc and "| `wall.period_s` | number |" in doc
