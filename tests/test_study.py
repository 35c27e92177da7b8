"""The study runner: directory and manifest, resume after SIGKILL, executors, sessions, bench."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from commplan_study import cli
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from commplan_study.design.protocol import load_protocol
from commplan_study.files import sha256_file
from commplan_study.runner.session import run_session
from commplan_study.runner.study import run_study
from test_protocol import tiny_text

MANIFEST_COLUMNS = {
    "participant": "TEXT",
    "position": "INTEGER",
    "condition": "TEXT",
    "repetition": "INTEGER",
    "training": "INTEGER",
    "seed": "INTEGER",
    "log_path": "TEXT",
    "status": "TEXT",
    "sha256": "TEXT",
    "summary_json": "TEXT",
    "stop_steps": "INTEGER",
}


def write_protocol(tmp_path: Path, name="p.toml", **study) -> Path:
    f = tmp_path / name
    f.write_text(tiny_text(**({"participants": 2, "repetitions": 2} | study)))
    return f


GATE = Path(__file__).parent / "gate"  # tests/gate/sitecustomize.py: trials held until released


def gated(gate: Path, free: int) -> dict:
    """The environment of a run whose first `free` trials run freely and every later one is held
    at a step (tests/gate): a state that lasts until the test acts, on any machine."""
    gate.mkdir()
    path = os.pathsep.join(filter(None, [str(GATE), os.environ.get("PYTHONPATH")]))
    return os.environ | {"PYTHONPATH": path, "COMMPLAN_TEST_GATE": f"{gate}:{free}"}


def rows(out: Path) -> list[dict]:
    with sqlite3.connect(f"file:{out / 'study.sqlite'}?mode=ro", uri=True) as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute("SELECT * FROM trials ORDER BY participant, position")]


def check_completed_logs(out: Path) -> dict:
    """Every completed row: log present, sha256 matching, log reads back complete with the same
    summary. Returns {(participant, position): (inode, mtime_ns, sha256)}."""
    seen = {}
    for r in rows(out):
        if r["status"] != "completed":
            continue
        path = out / r["log_path"]
        assert sha256_file(path) == r["sha256"], r
        log = read_trial(path)
        assert log.complete and log.summary == json.loads(r["summary_json"])
        assert log.metadata["seed"] == r["seed"] and log.metadata["participant"] == r["participant"]
        st = path.stat()
        seen[(r["participant"], r["position"])] = (st.st_ino, st.st_mtime_ns, r["sha256"])
    return seen


def cli_run(*args) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "commplan_study.cli", "run", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


# --- directory, manifest, resume ---------------------------------------------------------------


def test_run_then_run_again_does_no_work_and_says_so(tmp_path):
    proto, out = write_protocol(tmp_path), tmp_path / "S"
    first = cli_run(proto, "--out", out, "--workers", "1", "--json")
    assert first.returncode == 0, first.stderr
    doc = json.loads(first.stdout)
    assert doc | {"study": None} == {
        "planned": 6,
        "completed": 6,
        "ran_now": 6,
        "skipped": 0,
        "failed": 0,
        "study": None,
        "recovered": 0,
        "damaged": 0,
    }
    assert "trials" in first.stderr  # the progress bar went to stderr
    before = check_completed_logs(out)
    second = cli_run(proto, "--out", out, "--json")
    assert second.returncode == 0, second.stderr
    doc = json.loads(second.stdout)
    assert (doc["ran_now"], doc["skipped"], doc["completed"]) == (0, 6, 6)
    assert "nothing to do: all 6 planned trials" in second.stderr
    assert check_completed_logs(out) == before  # not rewritten: same inodes and mtimes


def test_study_directory_layout_and_manifest_schema(tmp_path):
    proto, out = write_protocol(tmp_path), tmp_path / "S"
    r = run_study(proto, out, workers=1, progress=False)
    assert r["completed"] == 6
    assert (out / "protocol.toml").read_bytes() == proto.read_bytes()
    with sqlite3.connect(out / "study.sqlite") as c:
        cols = {row[1]: row[2] for row in c.execute("PRAGMA table_info(trials)")}
        meta = dict(c.execute("SELECT key, value FROM study"))
    assert MANIFEST_COLUMNS.items() <= cols.items()
    assert meta["protocol_sha256"] == load_protocol(proto).sha256 and meta["participants"] == "2"
    rs = rows(out)
    assert [r["log_path"] for r in rs if r["participant"] == "P01"] == [
        "logs/P01/01-training.mcap",
        "logs/P01/02-greedy-r1.mcap",
        "logs/P01/03-greedy-r2.mcap",
    ]
    assert {r["status"] for r in rs} == {"completed"} and {r["completions"] for r in rs} == {1}
    assert [r["training"] for r in rs[:3]] == [1, 0, 0]
    meta0 = read_trial(out / rs[1]["log_path"]).metadata
    assert (
        meta0["study"],
        meta0["position"],
        meta0["repetition"],
        meta0["training"],
        meta0["human_source"],
    ) == ("quick", 2, 1, False, "simulated")
    assert meta0["protocol_sha256"] == load_protocol(proto).sha256
    assert meta0["planner_settings"] == load_protocol(proto).planner_settings()
    assert not list(out.glob("logs/*/.*.tmp"))


def test_analysis_reads_the_manifest(tmp_path):
    from commplan_study.runner.tables import from_study

    out = tmp_path / "S"
    run_study(write_protocol(tmp_path), out, workers=1, progress=False)
    trials = from_study(out)
    assert len(trials.table) == 4 and set(trials.excluded["reason"]) == {"training"}
    # the arm's safety-stop steps of each trial, as its log's steps record them
    counted = {
        (r["participant"], r["position"]): sum(
            r2["safety_stop"] for r2 in read_trial(out / r["log_path"]).records
        )
        for r in rows(out)
    }
    assert {(r["participant"], r["position"]): r["stop_steps"] for r in rows(out)} == counted
    table = trials.table
    assert [counted[(p, pos)] for p, pos in zip(table["participant"], table["position"])] == list(
        table["stop_steps"]
    )


def test_a_study_made_before_the_stop_steps_column_is_resumed_and_still_analysed(tmp_path):
    """A manifest without `stop_steps` (an older version's) gets the column when a run resumes
    it: the trials completed before have none (NULL), those run now their count; its analysis
    then leaves the count out rather than model a part of the trials."""
    from commplan_study.runner.tables import from_study

    proto, out = write_protocol(tmp_path), tmp_path / "S"
    run_study(proto, out, workers=1, progress=False)
    with sqlite3.connect(out / "study.sqlite") as c:
        c.execute("ALTER TABLE trials DROP COLUMN stop_steps")
    assert "stop_steps" not in rows(out)[0] and "stop_steps" not in from_study(out).table
    before = check_completed_logs(out)
    r = run_study(proto, out, workers=1, participants=3, progress=False)
    assert (r["ran_now"], r["skipped"]) == (3, 6)
    assert check_completed_logs(out).items() >= before.items()  # no log rewritten
    got = {x["participant"]: x["stop_steps"] for x in rows(out) if x["position"] == 3}
    assert got["P01"] is None and got["P02"] is None and isinstance(got["P03"], int)
    assert "stop_steps" not in from_study(out).table


def test_different_protocol_is_refused(tmp_path, capsys):
    out = tmp_path / "S"
    run_study(write_protocol(tmp_path), out, workers=1, progress=False)
    other = write_protocol(tmp_path, "q.toml", seed=99)
    assert cli.main(["run", str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "differs from the protocol" in err and err.count("\n") == 1


def test_out_that_is_not_a_study_is_refused(tmp_path, capsys):
    out = tmp_path / "S"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert cli.main(["run", str(write_protocol(tmp_path)), "--out", str(out)]) == 2
    assert "is not a study directory" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_more_participants_extend_the_study(tmp_path):
    proto, out = write_protocol(tmp_path), tmp_path / "S"
    run_study(proto, out, workers=1, progress=False)
    before = {(r["participant"], r["position"]): r for r in rows(out)}
    logs = check_completed_logs(out)
    r = run_study(proto, out, workers=1, participants=4, progress=False)
    assert (r["planned"], r["ran_now"], r["skipped"]) == (12, 6, 6)
    after = {(x["participant"], x["position"]): x for x in rows(out)}
    assert all(after[k] == v for k, v in before.items())
    assert {k: v for k, v in check_completed_logs(out).items() if k in logs} == logs
    with pytest.raises(BadInput, match="can grow, not shrink"):
        run_study(proto, out, workers=1, participants=3, progress=False)
    assert run_study(proto, out, workers=1, progress=False)["planned"] == 12  # remembered


def test_in_flight_trial_is_rerun_and_its_partial_log_kept(tmp_path):
    """The state a SIGKILL between `start` and completion leaves: a row 'running', a temp log,
    maybe the log renamed into place but not recorded. All of it is kept aside, then rerun."""
    proto, out = write_protocol(tmp_path), tmp_path / "S"
    run_study(proto, out, workers=1, progress=False)
    good = check_completed_logs(out)
    summaries = [x["summary_json"] for x in rows(out)]
    with sqlite3.connect(out / "study.sqlite") as c:
        c.execute(
            "UPDATE trials SET status='running', sha256=NULL, summary_json=NULL "
            "WHERE participant='P02' AND position IN (2, 3)"
        )
    d = out / "logs" / "P02"
    (d / ".02-greedy-r1.mcap.a1.tmp").write_bytes(b"\x89MCAP0\r\npartial")
    # P02/03 stays renamed into place, as if killed just before the completion commit
    r = run_study(proto, out, workers=1, progress=False)
    assert (r["ran_now"], r["recovered"], r["completed"]) == (2, 2, 6)
    kept = sorted(p.name for p in (d / ".partial").iterdir())
    # P02/02: its temp log and the log in place; P02/03: the log in place
    assert kept == ["02-greedy-r1.1.mcap", "02-greedy-r1.2.mcap", "03-greedy-r2.1.mcap"]
    assert (d / ".partial" / "02-greedy-r1.1.mcap").read_bytes().endswith(b"partial")
    now = check_completed_logs(out)
    assert {k: v for k, v in now.items() if k[0] == "P01"} == {
        k: v for k, v in good.items() if k[0] == "P01"
    }
    assert [x["summary_json"] for x in rows(out)] == summaries  # rerun from scratch, same seed
    assert {(x["participant"], x["position"]): x["attempts"] for x in rows(out)}[("P02", 2)] == 2


def test_a_run_killed_while_creating_the_directory_is_resumed(tmp_path):
    """What a SIGKILL during creation leaves (CI once hit it: the manifest's temporary with its
    SQLite journal, an empty logs/) is not somebody else's directory; a logs/ with files is."""
    proto, out = write_protocol(tmp_path, participants=1, repetitions=1), tmp_path / "S"
    (out / "logs").mkdir(parents=True)
    (out / "protocol.toml").write_bytes(b"half")
    (out / ".lock").touch()
    (out / "study.sqlite.tmp").write_bytes(b"SQLite format 3\x00 half-written")
    (out / "study.sqlite.tmp-journal").write_bytes(b"\xd9\xd5\x05\xf9\x20\xa1\x63\xd7 stale")
    r = run_study(proto, out, workers=1, progress=False)
    assert (r["planned"], r["completed"]) == (2, 2)  # the training trial and one repetition
    assert not (out / "study.sqlite.tmp-journal").exists() and len(check_completed_logs(out)) == 2
    other = tmp_path / "T"
    (other / "logs" / "P01").mkdir(parents=True)
    with pytest.raises(BadInput, match="not a study directory .*contains logs"):
        run_study(proto, other, workers=1, progress=False)


@pytest.mark.parametrize("during", ["start", "complete"])
def test_ctrl_c_during_the_drivers_bookkeeping_waits_for_it(tmp_path, monkeypatch, during):
    """Ctrl-C arriving while the driver records a trial's start or completion is held until the
    record and its file move are both done (CI once caught the window between them: a row left
    'running')."""
    from commplan_study.runner.manifest import Manifest

    proto, out = write_protocol(tmp_path, participants=2, repetitions=1), tmp_path / "S"
    real = getattr(Manifest, during)
    calls = []

    def interrupted_inside(self, *a, **kw):
        calls.append(1)
        if len(calls) == 2:  # the second trial's start, or the second completion
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)  # the signal is handled here, in the middle of the bookkeeping
        return real(self, *a, **kw)

    monkeypatch.setattr(Manifest, during, interrupted_inside)
    with pytest.raises(KeyboardInterrupt, match="run the same command again to resume"):
        run_study(proto, out, workers=1, progress=False)
    status = [r["status"] for r in rows(out)]
    assert "running" not in status and status.count("completed") == 2 - (during == "start"), status
    check_completed_logs(out)
    assert not list(out.glob("logs/*/.*.tmp"))
    monkeypatch.undo()
    assert run_study(proto, out, workers=1, progress=False)["completed"] == 4


def test_altered_completed_log_is_kept_aside_and_rerun(tmp_path, capsys):
    proto, out = write_protocol(tmp_path), tmp_path / "S"
    run_study(proto, out, workers=1, progress=False)
    target = out / "logs" / "P01" / "02-greedy-r1.mcap"
    summaries = [x["summary_json"] for x in rows(out)]
    with open(target, "ab") as f:
        f.write(b"x")
    r = run_study(proto, out, workers=1, progress=False)
    assert (r["ran_now"], r["damaged"]) == (1, 1)
    assert "log altered after completion" in capsys.readouterr().err
    assert [x["summary_json"] for x in rows(out)] == summaries  # the same trial again
    check_completed_logs(out)
    assert (out / "logs/P01/.partial/02-greedy-r1.1.mcap").stat().st_size > 0


def test_one_worker_and_two_workers_give_identical_summaries(tmp_path):
    proto = write_protocol(tmp_path, participants=3, repetitions=1)
    a = run_study(proto, tmp_path / "A", workers=1, progress=False)
    b = run_study(proto, tmp_path / "B", workers=2, progress=False)
    assert a["completed"] == b["completed"] == 6

    def summaries(out):
        return {
            (r["participant"], r["position"]): (r["seed"], r["summary_json"]) for r in rows(out)
        }

    assert summaries(tmp_path / "A") == summaries(tmp_path / "B")


def test_dask_executor_gives_the_same_summaries(tmp_path):
    distributed = pytest.importorskip("distributed")
    proto = write_protocol(tmp_path, participants=2, repetitions=1)
    run_study(proto, tmp_path / "A", workers=1, progress=False)
    with distributed.LocalCluster(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as cluster:
        r = run_study(proto, tmp_path / "D", dask=cluster.scheduler_address, progress=False)
    assert r["completed"] == 4 and r["workers"] == "dask"
    assert [x["summary_json"] for x in rows(tmp_path / "A")] == [
        x["summary_json"] for x in rows(tmp_path / "D")
    ]
    check_completed_logs(tmp_path / "D")


def test_unreachable_dask_is_one_line(tmp_path, capsys):
    pytest.importorskip("distributed")
    out = tmp_path / "S"
    status = cli.main(
        ["run", str(write_protocol(tmp_path)), "--out", str(out), "--dask", "tcp://127.0.0.1:9"]
    )
    err = capsys.readouterr().err
    assert status == 2 and "--dask tcp://127.0.0.1:9: cannot reach the scheduler" in err
    assert err.count("\n") == 1


def test_a_second_driver_is_refused(tmp_path):
    from commplan_study.runner.directory import open_study

    proto, out = load_protocol(write_protocol(tmp_path)), tmp_path / "S"
    with open_study(proto, out):
        probe = subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from commplan_study import cli; "
                f"sys.exit(cli.main(['run', {str(proto.path)!r}, '--out', {str(out)!r}]))",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert probe.returncode == 2 and "another run or session" in probe.stderr


# --- sessions -----------------------------------------------------------------------------------


def test_session_runs_one_participant_in_order_on_enter(tmp_path):
    import io

    proto, out = write_protocol(tmp_path), tmp_path / "S"
    err = io.StringIO()
    r = run_session(proto, out, "P02", stdin=io.StringIO("\n\n"), stderr=err)
    assert (r["ran_now"], r["completed"], r["planned"]) == (2, 2, 3)  # input ran out before #3
    text = err.getvalue()
    assert text.count("press Enter") == 3 and "session stopped before trial 3" in text
    st = {(x["participant"], x["position"]): x["status"] for x in rows(out)}
    assert st[("P02", 1)] == st[("P02", 2)] == "completed" and st[("P02", 3)] == "planned"
    assert st[("P01", 1)] == "planned"
    r = run_session(proto, out, "2", wait=False, stderr=io.StringIO())
    assert (r["ran_now"], r["skipped"], r["completed"]) == (1, 2, 3)
    # a session's trials are the same as a run's: the rest of the study runs around them
    assert run_study(proto, out, workers=1, progress=False)["ran_now"] == 3


def test_session_cli_errors(tmp_path, capsys):
    proto = str(write_protocol(tmp_path))
    out = str(tmp_path / "S")
    base = ["session", proto, "--study", out, "--no-wait"]
    assert cli.main(base + ["--participant", "P09"]) == 2
    assert "extend the study to 9 participants" in capsys.readouterr().err
    assert cli.main(base + ["--participant", "P01", "--human", "robot"]) == 2
    assert "expected one of simulated, recorded:PATH, browser" in capsys.readouterr().err
    assert cli.main(base + ["--participant", "P01", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ran_now"] == 3


# --- throughput ---------------------------------------------------------------------------------


@pytest.mark.slow  # a timed figure or a live server: a benchmark, not CI
def test_runner_overhead_is_under_five_percent(tmp_path):
    proto = load_protocol(write_protocol(tmp_path, participants=6, repetitions=2))
    proto.domain.task(proto)  # build the task tables before timing
    r = run_study(proto, tmp_path / "S", workers=1, progress=False)
    work = r["trial_s"] + r["setup_s"]
    assert r["ran_now"] == 18
    assert r["driver_s"] < 0.05 * work, r  # the driver's bookkeeping per trial
    assert r["wall_s"] < 1.05 * work + 0.25, r  # everything, plus a fixed start-up


def test_bench_study_reports_figures(tmp_path, capsys):
    from commplan_study.benchmarks.study import bench_study

    doc = bench_study(
        write_protocol(tmp_path, participants=2, repetitions=1), workers_list=(1,), json=True
    )
    assert capsys.readouterr().err == ""
    (run,) = doc["runs"]
    assert run["workers"] == 1 and run["trials"] == 4 and run["trials_per_min"] > 0
    assert set(run) >= {"wall_s", "in_trial_s", "overhead", "driver_overhead"}


# --- SIGKILL at random moments, then resume -----------------------------------------------------


def _completed(out: Path) -> int:
    try:
        return sum(r["status"] == "completed" for r in rows(out))
    except sqlite3.DatabaseError:  # not created yet
        return 0


def kill_and_resume(tmp_path: Path, kills: int, seed: int, participants: int = 8) -> None:
    rng = np.random.default_rng(seed)
    proto = write_protocol(tmp_path, participants=participants, repetitions=2)
    n = 3 * participants  # greedy trials: a training trial and two repetitions each
    out = tmp_path / "S"
    seen: dict = {}
    killed = 0
    cmd = [sys.executable, "-m", "commplan_study.cli", "run", str(proto), "--out", str(out)]
    for i in range(kills):
        workers = "2" if i == kills - 1 and kills > 2 else "1"  # one kill of a process pool too
        base = _completed(out)
        # each run finishes at most 3 trials, the later ones are held mid-trial (tests/gate), so
        # every kill lands before the end however fast the machine: ungated, these tiny trials
        # could all finish inside a kill's random delay and the test failed by the machine's speed
        proc = subprocess.Popen(
            cmd + ["--workers", workers],
            start_new_session=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=gated(tmp_path / f"gate-{i}", free=3),
        )
        if i == 0:  # anywhere in start-up: creating the directory, building models
            time.sleep(rng.uniform(0.0, 1.5))
        else:  # in the middle of trials: after a new completion, at a random moment
            deadline = time.monotonic() + 120
            while proc.poll() is None and _completed(out) <= base and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.3))
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)  # the driver and its pool, like a power cut
            killed += 1
        proc.wait()
        now = check_completed_logs(out) if (out / "study.sqlite").exists() else {}
        assert {k: now[k] for k in seen} == seen  # nothing completed was lost or rewritten
        seen = now
    assert killed == kills and len(seen) < n, "the kills must land before the end"
    done = cli_run(proto, "--out", out, "--workers", "1", "--json")
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert (doc["planned"], doc["completed"], doc["failed"]) == (n, n, 0)
    assert doc["skipped"] == len(seen) and doc["ran_now"] == n - len(seen)
    final = check_completed_logs(out)
    assert len(final) == n and {k: final[k] for k in seen} == seen
    assert {r["completions"] for r in rows(out)} == {1}  # each completed exactly once
    assert not list(out.glob("logs/*/.*.tmp"))


def test_sigkill_twice_then_resume(tmp_path):
    kill_and_resume(tmp_path, kills=2, seed=1)


@pytest.mark.slow
def test_sigkill_six_times_then_resume(tmp_path):
    # greedy trials are quick: with 24 of them, all had completed before the sixth kill (seen,
    # before the gate held them) so the kills have more trials to land in
    kill_and_resume(tmp_path, kills=6, seed=2, participants=24)


def test_progress_in_a_log_file_is_a_line_with_an_eta(tmp_path):
    """rich draws its bar only on a terminal; in a log file or pipe `run` writes plain lines."""
    proto, out = write_protocol(tmp_path, participants=1, repetitions=1), tmp_path / "S"
    done = cli_run(proto, "--out", out, "--workers", "1")
    assert done.returncode == 0, done.stderr
    lines = [x for x in done.stderr.splitlines() if x.startswith("running: ")]
    assert lines and lines[-1].startswith("running: 2/2 trials,"), done.stderr


def test_progress_off_a_terminal_speaks_at_the_start_and_while_a_trial_runs(capsys):
    """Issue 29 item 5: off a terminal the first line came when the first trial ended (4.1 min
    into the demo), with an ETA inflated by the first trial's one-off work. Now: a line at the
    start, a line every `every_s` whether or not a trial ended, and an ETA from the in-trial
    seconds (the setup's median, so one first-run setup does not count for every trial)."""
    from commplan_study.runner.study import _LineProgress

    with _LineProgress(total=10, done=2, every_s=0.2, workers=2) as bar:
        time.sleep(0.7)  # no trial ends
        bar.record({"trial_s": 60.0, "setup_s": 600.0})  # a first trial: ten minutes of setup
        bar.advance(0)
        bar.record({"trial_s": 60.0, "setup_s": 1.0})
        bar.record({"trial_s": 60.0, "setup_s": 1.0})
        assert bar.eta_s() == pytest.approx((60.0 + 1.0) * 7 / 2)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("running: 2/10 trials, 8 to run")
    beats = [x for x in lines[1:] if x.startswith("running: 2/10 trials,")]
    assert len(beats) >= 2 and all(x.endswith("ETA after the first trial ends") for x in beats)


def test_run_and_trial_say_what_they_prepare_before_the_first_step(tmp_path):
    proto, out = write_protocol(tmp_path, participants=1, repetitions=1), tmp_path / "S"
    done = cli_run(proto, "--out", out, "--workers", "1")
    assert done.returncode == 0, done.stderr
    err = done.stderr.splitlines()
    assert any(x.startswith("running: 0/2 trials, 2 to run") for x in err), err
    said = [x for x in err if "preparing the greedy robot (once a worker)" in x]
    assert said and all(len(x) <= 80 for x in said), err  # was 150 columns
    one = subprocess.run(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "trial",
            "--condition",
            "greedy",
            "--out",
            str(tmp_path / "t.mcap"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert one.returncode == 0, one.stderr
    assert one.stderr.startswith(
        "trial: greedy, seed 0, P01 of hri2020, drawn with its study seed 2020\n"
        "trial: preparing the robot"
    ), one.stderr
    assert "trial: running, logging to" in one.stderr


def test_a_recorded_human_of_another_protocol_is_warned_about_or_refused_up_front(tmp_path):
    """Issue 29 item 9: a recording made under another protocol played into the arm (67 and 108
    collisions, every trial at the step limit), warned only by 'recording ran out'. Now: the
    same task under another protocol is a WARNING before the first trial; another task is
    refused before anything runs."""
    import io

    from commplan_study.cli.trial import one_trial
    from commplan_study.log import TrialLogWriter

    rec = tmp_path / "hri2020.mcap"
    one_trial("greedy", 1, rec, max_steps=40)  # recorded under hri2020, not this study's
    proto, out = write_protocol(tmp_path, participants=1, repetitions=1), tmp_path / "S"
    err = io.StringIO()
    r = run_session(proto, out, "P01", ("recorded", str(rec)), wait=False, stderr=err)
    text = err.getvalue()
    assert r["completed"] == 2
    first = text.splitlines()[0]
    assert first.startswith(f"WARNING: {rec}: recorded under another protocol (sha256 "), text
    # a recording whose task differs (another grid): refused, nothing run
    log = read_trial(rec)
    other = tmp_path / "other-task.mcap"
    meta = {k: v for k, v in log.metadata.items() if k not in ("schema_version", "started_at")}
    meta["task"] = {**meta["task"], "grid": [7, 3]}
    w = TrialLogWriter(other, meta)
    for step in log.records:
        w.write_step(step)
    w.finish(log.summary, 12.0)
    with pytest.raises(
        BadInput,
        match=r"other-task\.mcap: recorded in another protocol .* whose "
        r"task differs from this study's in grid",
    ):
        run_session(
            proto,
            tmp_path / "S2",
            "P01",
            ("recorded", str(other)),
            wait=False,
            stderr=io.StringIO(),
        )
    assert not any((tmp_path / "S2" / "logs").rglob("*.mcap"))


def test_a_first_run_says_what_it_builds_before_the_first_step(tmp_path, monkeypatch, capsys):
    """The progress's first line says what a first run on this machine does before its first
    step, which is the domain's (`Domain.first_run_work`): the kitchen's bound tables until one
    is cached; nothing for Movers, whose bounds take a second."""
    from commplan_study import registry
    from commplan_study.runner.study import trial_progress

    monkeypatch.setenv("COMMPLAN_CACHE", str(tmp_path))
    kitchen, movers = registry.get("kitchen"), registry.get("movers")
    assert kitchen.first_run_work() == ["building bound tables"]
    assert movers.first_run_work() == []
    monkeypatch.setattr("sys.stderr.isatty", lambda: False, raising=False)
    with trial_progress(True, 3, 0, first_run=kitchen.first_run_work()):
        pass
    first = capsys.readouterr().err.splitlines()[0]
    assert first.startswith("running: 0/3 trials, 3 to run; building bound tables (first run")
    (tmp_path / "bounds-0123.npz").write_bytes(b"")
    assert kitchen.first_run_work() == []
