"""Planners on Dask workers (issue 43, item 2: `serve --dask ADDRESS`): each session's planner
runs on a worker of an existing scheduler, here a local cluster in this process, under the
same step deadline as a local planner process (a late decision is a missed one, logged)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from browser import Experimenter, ServeProcess, free_port
from commplan_study.design.protocol import parse_protocol
from commplan_study.domains.kitchen.settings import task_params
from test_live import answer_forms, env, live_text, participant_socket, recv_until
from test_online import arrive, sessions

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def cluster():
    """One worker, one thread, in this process (processes=False): the scheduler listens on
    127.0.0.1 as an existing one would."""
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as c:
        yield c


def test_requests_reach_the_planner_in_the_sessions_order():
    """Actor calls may arrive out of order; the planner loop gets them in `seq` order."""
    from commplan_study.web.dask_planner import PlannerActor

    got = []
    actor = PlannerActor.__new__(PlannerActor)  # the ordering alone, without a planner thread
    actor._next_seq, actor._held = 1, {}
    actor._conn = type("C", (), {"put": lambda self, m: got.append(m)})()
    for seq in (2, 4, 1, 3, 6):
        actor._deliver(seq, ("update", seq))
    assert got == [("update", k) for k in (1, 2, 3, 4)] and set(actor._held) == {6}


def test_a_dask_planner_decides_in_time_and_a_late_decision_is_a_missed_one(cluster):
    """The greedy robot (it decides at once) on the cluster's worker: its decisions come back
    within the deadline, with their round trip; with a deadline no reply can meet, every step
    falls back to the default action and is counted, and the next request in time is planned."""
    from commplan_study.domains.kitchen import models
    from commplan_study.web.dask_planner import DaskPlanners
    from planner.kitchen.policies import Observation

    proto = parse_protocol(live_text(conditions=["greedy"]).encode())
    task = models.default_task(task_params(proto))
    planners = DaskPlanners(cluster.scheduler_address)
    p = planners(proto, ["greedy"])
    try:
        assert p.worker in cluster.scheduler.workers
        t_end = time.monotonic() + 120
        while not p.wait_ready(1.0):
            assert p.alive() and time.monotonic() < t_end, p.death()
        fallback = lambda s: 0  # noqa: E731 - 'wait', unlike the greedy robot's first move
        robot = p.policy("greedy", fallback)
        obs = Observation(step=0, state=task.start, comm_state=0)
        robot.reset(obs, np.random.default_rng(0))
        d = robot.act(obs)
        assert d.robot_action == int(task.greedy_action[task.start]) != 0
        assert d.stats["deadline_missed"] is False and robot.missed == 0
        assert d.stats["round_trip_s"] >= d.stats["decision_s"] > 0
        p.deadline_s = 0.0
        for k in range(1, 4):
            d = robot.act(Observation(step=k, state=task.start, comm_state=0))
            assert d.robot_action == 0 and d.stats["deadline_missed"] is True
        assert robot.missed == 3
        p.deadline_s = 5.0
        d = robot.act(Observation(step=4, state=task.start, comm_state=0))
        assert d.stats["deadline_missed"] is False and len(robot.decision_s) == 2
        assert p.alive()
    finally:
        p.close()
        planners.close()
    t_end = time.monotonic() + 10  # released by the scheduler a moment after
    while cluster.workers[0].state.actors and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not cluster.workers[0].state.actors  # the worker holds no planner after close


def test_serve_with_dask_runs_her_trial_on_the_worker(tmp_path, cluster):
    """`serve --dask`: a participant arrives, her session's CommPlan planner is made on the
    cluster's worker (the server's process has no planner process), her trial runs to its end
    and every step's decision came back from the worker with its round trip, or is logged as a
    missed deadline."""
    from commplan_study.log import read_trial

    proto = tmp_path / "online.toml"
    proto.write_text(live_text(conditions=["CommPlan"], participants=2, max_steps=30))
    study = tmp_path / "S"
    s = ServeProcess(
        proto, study, port=free_port(), env=env(), extra=("--dask", cluster.scheduler_address)
    )
    try:
        join, ex_url = s.urls()
        s.wait_for(r"the planners run on the Dask scheduler at \S+ \(1 worker\(s\)\)")
        s.wait_for(r"at most 1 sessions at once")  # its default capacity: the workers
        status, headers, _ = arrive(join)
        assert status == 303
        base = join.split("/join?")[0]
        ws = participant_socket(f"{base}/{headers['Location'][2:]}")
        answer_forms(ws, "consent", "demographics")
        s.wait_for(r"P01: her robot's planner runs on Dask worker tcp://127\.0\.0\.1:\d+")
        (row,) = sessions(ex_url)["sessions"]
        ex = Experimenter(f"{base}/{row['experimenter_page']}")
        ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=240)
        assert len(cluster.workers[0].state.actors) == 1  # her planner, on the worker
        ex.command("start")
        recv_until(ws, lambda m: m.get("phase") == "questionnaire", timeout=120)
    finally:
        s.kill()
    trial = read_trial(next(study.glob("logs/P01/01-*.mcap")))
    planner = [r["planner"] for r in trial.records]
    assert len(planner) == 30
    timely = [p for p in planner if not p["deadline_missed"]]
    assert all(p["round_trip_s"] >= p["decision_s"] for p in timely)
    assert len(timely) >= 25, [p["deadline_missed"] for p in planner]
    assert trial.summary["timing"]["deadline_missed"] == 30 - len(timely)


def test_a_scheduler_that_does_not_answer_is_one_line_and_no_study(tmp_path, capsys):
    from commplan_study.cli import main

    port = free_port()  # nothing listens there
    study = tmp_path / "S"
    code = main(["serve", "hri2020-live", "--study", str(study), "--port", "0",
                 "--dask", f"tcp://127.0.0.1:{port}"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and not study.exists()
    assert err.startswith(f"commplan-study serve: error: --dask tcp://127.0.0.1:{port}: cannot ")
    assert "\n" not in err


def test_a_lost_worker_is_said_in_one_line_naming_it():
    """The worker process holding her planner is killed: the next decision raises the loss
    (the trial fails, kept as failed; the session stops saying so, and the same command places
    her planner on a worker that is there), and the planner says it is not alive."""
    import os
    import signal

    from commplan_study.domains.kitchen import models
    from commplan_study.web.dask_planner import DaskPlanners
    from planner.kitchen.policies import Observation

    proto = parse_protocol(live_text(conditions=["greedy"]).encode())
    task = models.default_task(task_params(proto))
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as c:
        planners = DaskPlanners(c.scheduler_address)
        p = planners(proto, ["greedy"])
        try:
            t_end = time.monotonic() + 120
            while not p.wait_ready(1.0):
                assert time.monotonic() < t_end, p.death()
            robot = p.policy("greedy", lambda s: 0)
            obs = Observation(step=0, state=task.start, comm_state=0)
            robot.reset(obs, np.random.default_rng(0))
            assert robot.act(obs).stats["deadline_missed"] is False
            os.kill(planners.client.run(os.getpid)[p.worker], signal.SIGKILL)
            t_end = time.monotonic() + 30
            while p.alive() and time.monotonic() < t_end:
                time.sleep(0.1)
            assert not p.alive()
            with pytest.raises(RuntimeError, match=rf"^the planner on Dask worker {p.worker} "):
                robot.act(Observation(step=1, state=task.start, comm_state=0))
            assert p.death().startswith(f"the planner on Dask worker {p.worker} stopped (")
        finally:
            p.close()
            planners.close()
