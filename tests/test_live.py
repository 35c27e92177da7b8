"""A session with a person in a browser (`session --human browser`): the page in a real
chromium, the server's safety, the manifest-driven flow surviving a kill, the live human and the
planner process on their own."""

from __future__ import annotations

import json
import os
import re
import sqlite3
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from browser import Experimenter, SessionProcess, chromium, have_browser, play
from commplan_study import models
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from commplan_study.design.protocol import builtin_path, parse_protocol
from commplan_study.design.questionnaire import (AnswerStore, QuestionnaireSection, read_answers,
                                          scale_scores, validate)
from commplan_study.humans.live import Channel, LiveHuman, TrialAborted
from commplan_study.web.session import check_live_protocol, session_phases
from planner.kitchen import comm
from planner.kitchen.task import HUMAN_ACTIONS

# the sync websockets client warns unless used as a context manager; these tests close it themselves
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")


def live_text(**study) -> str:
    """quick.toml as a live protocol: the wall-clock budget, [study] keys overridden, short
    activities, and a Hand-crafted robot that asks as soon as its rules let it."""
    text = builtin_path("quick").read_text()
    values = {"conditions": ["Hand-crafted"], "training": False, "repetitions": 1,
              "participants": 1, "max_steps": 50} | study
    for key, v in values.items():
        toml = ("[" + ", ".join(f'"{x}"' for x in v) + "]" if isinstance(v, list)
                else f'"{v}"' if isinstance(v, str)
                else str(v).lower() if isinstance(v, bool) else str(v))
        text, n = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {toml}  ", text, count=1)
        assert n == 1, key
    text, n = re.subn(r"(?m)^trials = \d+", "time_s = 0.3", text)
    assert n == 1
    text = text.replace("hand_crafted_ask_below = 0.35", "hand_crafted_ask_below = 1.0")
    # ask once a trial (the protocol switch; the paper's rules alone ask whenever ambiguous)
    text, n = re.subn(r"(?m)^hand_crafted_ask_once = false", "hand_crafted_ask_once = true", text)
    assert n == 1
    return text + "\n[live]\ncollect_steps = 2\ncook_steps = 2\nwrap_steps = 2\nspeech = false\n"


def write_live(tmp_path: Path, **study) -> Path:
    f = tmp_path / "live.toml"
    f.write_text(live_text(**study))
    return f


def participant_socket(url: str):
    from websockets.sync.client import connect

    return connect(url.replace("http://", "ws://").replace("/?", "/ws?"), open_timeout=10)


def recv_until(ws, predicate, timeout=60.0) -> dict:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        msg = json.loads(ws.recv(timeout=max(0.01, t_end - time.monotonic())))
        if predicate(msg):
            return msg
    raise AssertionError("no such message")


def answer_forms(ws, *forms) -> None:
    answers = {"consent": {"agree": True},
               "demographics": {"age_group": "25-34", "robot_experience": "Never"}}
    for form in forms:
        recv_until(ws, lambda m: m.get("phase") == form)
        ws.send(json.dumps({"type": "form", "form": form, "answers": answers[form]}))
        assert recv_until(ws, lambda m: m["type"] in ("form_ok", "form_error")) == {"type": "form_ok"}


def start_first_trial(s: SessionProcess):
    """Consent and demographics from a participant socket, then the experimenter's Start."""
    p_url, e_url = s.urls()
    ws = participant_socket(p_url)
    answer_forms(ws, "consent", "demographics")
    ex = Experimenter(e_url)
    ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=240)
    ex.command("start")
    return p_url, ws, ex


def manifest_rows(study: Path) -> list[dict]:
    with sqlite3.connect(f"file:{study / 'study.sqlite'}?mode=ro", uri=True) as c:
        c.row_factory = sqlite3.Row
        return [dict(r) for r in c.execute("SELECT * FROM trials ORDER BY position")]


def env():
    return {"COMMPLAN_CACHE": os.environ.get("COMMPLAN_CACHE", ""),
            "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", "")}


# --- the whole thing in a real browser --------------------------------------------------------

def _need_browser():
    if not have_browser():
        if os.environ.get("CI"):
            pytest.fail("chromium and chromedriver are missing: .ci/run installs them")
        pytest.skip("needs Debian's chromium and chromium-driver")


def test_a_trial_and_its_questionnaire_played_in_chromium(tmp_path):
    """Consent, demographics, a Hand-crafted trial played with the keys (walking, holding Space
    at the stations, answering the robot's ask with a number key), the questionnaire and the
    open-ended survey; then the trial log and the stored answers."""
    _need_browser()
    from selenium.webdriver.common.by import By

    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path), study, env=env())
    d = None
    try:
        p_url, e_url = s.urls()
        d = chromium()
        d.get(p_url)

        def shown(section, timeout=60):
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                if d.find_element(By.ID, section).is_displayed():
                    return
                time.sleep(0.05)
            raise AssertionError(f"section {section} not shown")

        shown("consent")
        button = d.find_element(By.ID, "consent-submit")
        assert not button.is_enabled()  # no consent, no study
        d.find_element(By.ID, "agree").click()
        button.click()
        shown("demographics")
        d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()  # required unanswered
        assert "Please answer" in d.find_element(By.ID, "form-error").text
        for name, value in (("age_group", "25-34"), ("robot_experience", "A few times")):
            d.find_element(By.CSS_SELECTOR, f'input[name="{name}"][value="{value}"]').click()
        d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()
        shown("wait")

        ex = Experimenter(e_url)
        ex.wait_until(lambda x: x.status.get("planner_ready") and x.status.get("phase") == "trial",
                      timeout=240)
        ex.command("start")
        shown("trial")

        asked = []

        def on_ask(banner_text):
            asked.append(banner_text)
            d.save_screenshot(str(tmp_path / "trial-ask.png"))
            return "3"  # "I am going to L3"

        play(d, until=lambda: d.find_element(By.ID, "questionnaire").is_displayed(), on_ask=on_ask)
        asked = asked[0] if asked else None
        assert asked is not None and "Where are you going?" in asked

        # the questionnaire: every item on the protocol's scale; one answer per item
        q = QuestionnaireSection()
        d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
        assert f"{len(q.items)} left" in d.find_element(By.ID, "form-error").text
        chosen = {item.id: 1 + (j % q.points) for j, item in enumerate(q.items)}
        for item_id, v in chosen.items():
            d.find_element(By.CSS_SELECTOR, f'input[name="{item_id}"][value="{v}"]').click()
        d.save_screenshot(str(tmp_path / "questionnaire.png"))
        d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
        shown("open-ended")
        d.find_element(By.CSS_SELECTOR, 'textarea[name="communication"]').send_keys("It asked once.")
        d.find_element(By.CSS_SELECTOR, "#open-ended-form button").click()
        shown("done")
        latency = d.execute_script("return window.commplanLatency")
        code, out = s.finish()
        assert code == 0, s.stderr()
        ex.close()
    finally:
        if d is not None:
            d.quit()
        s.kill()

    doc = json.loads(out)
    assert doc["completed"] == doc["planned"] == 1 and doc["failed"] == 0
    row = manifest_rows(study)[0]
    assert row["status"] == "completed" and row["human_source"] == "live"
    log = read_trial(study / row["log_path"])
    assert log.complete and log.metadata["human_source"] == "live"
    steps = [r["step"] for r in log.records]
    assert steps == list(range(len(steps))) and len(steps) == log.summary["steps"]
    assert len(steps) == 50 or log.summary["completed"]
    # her keys are the log's actions: she walked, and she worked at the stations
    actions = [r["human"]["action"] for r in log.records]
    assert {"left", "up"} <= set(actions)
    assert sum(r["human"]["activity"] == "working" for r in log.records) >= 4
    assert log.records[-1]["state"]["human_stage"] != "need-ingredients" or \
        log.records[-1]["state"]["sandwiches_done"] > 0  # she got on with her sandwiches
    # the ask at the step it was said, her answer at a later step
    ask = [r["step"] for r in log.records if r["robot"]["message"] == "ask-where"]
    said = [(r["step"], r["human"]["utterance"]) for r in log.records if r["human"]["utterance"]]
    assert len(ask) == 1 and said and said[0][1] == "L3" and said[0][0] > ask[0]
    # every step's planner record: a decision in time or a counted miss
    assert all("deadline_missed" in r["planner"] for r in log.records)
    assert doc["trials"][0]["deadline_missed"] == sum(r["planner"]["deadline_missed"]
                                                       for r in log.records)
    assert latency and all(0 < v < 2000 for v in latency)
    from commplan_study import cli  # replayable like any other log

    assert cli.main(["replay", str(study / row["log_path"]), "--save", str(tmp_path / "t.rrd")]) == 0

    stored = {(a["form"], a["condition"]): a["answers"] for a in read_answers(study / "study.sqlite")}
    assert stored[("consent", "")] == {"agree": True}
    assert stored[("demographics", "")] == {"age_group": "25-34", "robot_experience": "A few times"}
    assert stored[("questionnaire", "Hand-crafted")] == chosen
    assert stored[("open-ended", "")] == {"communication": "It asked once."}


# --- the server's safety ----------------------------------------------------------------------

def test_token_required_and_one_participant(tmp_path):
    from websockets.exceptions import InvalidStatus

    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path), study, env=env())
    try:
        p_url, e_url = s.urls()
        assert p_url.startswith("http://127.0.0.1:")  # this machine only, by default
        base = p_url.split("?")[0].rstrip("/")
        token = p_url.split("token=")[1]
        for url in (base + "/", base + "/?token=wrong", base + "/experimenter?token=" + token,
                    base + "/static/participant.js", base + "/static/nope.js?token=x"):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(url, timeout=10)
            assert err.value.code == 403, url
        with urllib.request.urlopen(p_url, timeout=10) as r:
            assert r.status == 200 and b"Cooking with a robot" in r.read()
        with urllib.request.urlopen(f"{base}/static/kitchen.js?token={token}", timeout=10) as r:
            assert b"drawKitchen" in r.read()
        with pytest.raises(InvalidStatus) as err:
            participant_socket(base + "/?token=wrong")
        assert err.value.response.status_code == 403

        first = participant_socket(p_url)
        recv_until(first, lambda m: m.get("phase") == "consent")
        second = participant_socket(p_url)
        assert json.loads(second.recv(timeout=10)) == {"type": "in_use"}
        first.send(json.dumps({"type": "form", "form": "consent", "answers": {"agree": True}}))
        recv_until(first, lambda m: m.get("phase") == "demographics")  # the first one still works
        # the form refuses what the protocol does not ask for (no name is ever stored)
        first.send(json.dumps({"type": "form", "form": "demographics",
                               "answers": {"age_group": "25-34", "robot_experience": "Never",
                                           "name": "Ada"}}))
        err_msg = recv_until(first, lambda m: m["type"] in ("form_ok", "form_error"))
        assert err_msg["type"] == "form_error" and "unknown field(s) name" in err_msg["error"]
        first.close()
        second.close()
    finally:
        s.kill()
    stored = read_answers(study / "study.sqlite")
    assert [a["form"] for a in stored] == ["consent"]


def test_hri2020_live_is_hri2020_with_the_wall_clock_budget():
    from commplan_study.design.protocol import load_protocol

    live, sim = load_protocol("hri2020-live").settings, load_protocol("hri2020").settings
    assert live.planner.budget.time_s == 0.3 and sim.planner.budget.trials is not None
    same = lambda s: s.model_dump(exclude={"study": {"name", "description"},  # noqa: E731
                                           "planner": {"budget"}, "live": True})
    assert same(live) == same(sim)
    check_live_protocol(load_protocol("hri2020-live"))


def test_browser_session_refuses_an_effort_budget(tmp_path, capsys):
    from commplan_study import cli

    f = tmp_path / "p.toml"
    f.write_text(live_text().replace("time_s = 0.3", "trials = 3"))
    assert cli.main(["session", str(f), "--study", str(tmp_path / "S"), "--participant", "P01",
                     "--human", "browser"]) == 2
    assert "field planner.budget" in capsys.readouterr().err
    assert not (tmp_path / "S").exists()


# --- killed, restarted; paused on disconnect ---------------------------------------------------

def test_killed_server_resumes_at_the_right_trial(tmp_path):
    """Three trials; the server is killed (SIGKILL) while the second runs. The same command
    continues: the forms and the first trial are not asked for or run again, the second trial
    reruns from its start with its partial log kept aside."""
    study = tmp_path / "S"
    # the placeholder greedy robot: no planner to warm up, the session's flow is what is tested
    proto = write_live(tmp_path, conditions=["greedy"], training=True, training_condition="greedy",
                       repetitions=2, max_steps=12)
    s = SessionProcess(proto, study, env=env())
    try:
        p_url, ws, ex = start_first_trial(s)
        recv_until(ws, lambda m: m.get("phase") == "wait" and m["round"] == 2)
        first = manifest_rows(study)[0]
        assert first["status"] == "completed"
        ex.command("start")
        recv_until(ws, lambda m: m["type"] == "state" and m["step"] >= 4)
        time.sleep(0.6)  # a flush of the partial log
        s.kill()
    finally:
        s.kill()
    rows = manifest_rows(study)
    assert [r["status"] for r in rows] == ["completed", "running", "planned"]

    s = SessionProcess(proto, study, env=env())
    try:
        p_url, e_url = s.urls()
        ws = participant_socket(p_url)
        # no consent or demographics again: straight to the interrupted trial
        msg = recv_until(ws, lambda m: m["type"] == "phase" and m["phase"] != "starting")
        assert msg["phase"] == "wait" and msg["round"] == 2
        ex = Experimenter(e_url)
        ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=240)
        ex.command("start")
        recv_until(ws, lambda m: m.get("phase") == "wait" and m["round"] == 3, timeout=120)
        rows = manifest_rows(study)
        assert rows[1]["status"] == "completed" and rows[2]["status"] == "planned"
        s.kill()
    finally:
        s.kill()
    rows = manifest_rows(study)
    assert rows[0]["attempts"] == 1 and rows[0]["sha256"] == first["sha256"]  # never rerun
    assert rows[1]["attempts"] == 2 and rows[1]["completions"] == 1
    partial = list((study / "logs" / "P01" / ".partial").glob("02-*.mcap"))
    assert len(partial) == 1
    kept = read_trial(partial[0], verify=False)
    assert not kept.complete and len(kept.records) >= 3
    assert read_trial(study / rows[1]["log_path"]).complete


def test_disconnect_pauses_the_trial_and_reconnect_continues(tmp_path):
    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path, conditions=["greedy"], max_steps=30), study, env=env())
    try:
        p_url, ws, ex = start_first_trial(s)
        recv_until(ws, lambda m: m["type"] == "state" and m["step"] >= 3)
        ws.close()
        ex.wait_until(lambda x: not x.status.get("connected"))
        time.sleep(0.3)
        ex.poll(0.3)
        held = ex.step
        time.sleep(2.0)
        ex.poll(0.3)
        assert ex.step == held  # paused: no step while she is away
        ws = participant_socket(p_url)
        state = recv_until(ws, lambda m: m["type"] == "state")  # where she left off
        assert state["step"] == held
        later = recv_until(ws, lambda m: m["type"] == "state" and m["step"] > held + 2)
        assert later["step"] > held
        ex.command("annotate", text="reloaded the page")
        ex.command("abort")
        recv_until(ws, lambda m: m.get("type") == "aborted")
        msg = recv_until(ws, lambda m: m.get("phase") == "wait")
        assert msg["round"] == 1  # an aborted trial waits to be started again
        s.kill()
    finally:
        s.kill()
    row = manifest_rows(study)[0]
    assert row["status"] == "failed" and "aborted by the experimenter" in row["error"]
    assert len(list((study / "logs" / "P01" / ".partial").glob("01-*.mcap"))) == 1
    with sqlite3.connect(study / "study.sqlite") as c:
        notes = c.execute("SELECT participant, position, step, text FROM annotations").fetchall()
    assert len(notes) == 1 and notes[0][:2] == ("P01", 1) and notes[0][3] == "reloaded the page"
    assert notes[0][2] > held


# --- the parts on their own -------------------------------------------------------------------

class _Live:
    collect_steps, cook_steps, wrap_steps = 3, 2, 2


def _human(task):
    ch = Channel()
    ch.notify(connected=True)
    h = LiveHuman(task, ch, _Live())
    h.reset(np.random.default_rng(0))
    return h, ch


def test_an_activity_takes_held_steps_and_holds_her_hand(task):
    h, ch = _human(task)
    s = task.start  # at the pantry, needing ingredients
    left, wait = HUMAN_ACTIONS.index("left"), HUMAN_ACTIONS.index("wait")
    ch.key("work", True)
    assert h.act(s, 0, comm.NO_MESSAGE) == (wait, comm.NO_UTTERANCE)
    assert h.work == {"landmark": "L5", "activity": "collect", "held": 1, "needed": 3}
    ch.key("work", False)
    ch.key("left", True)   # she tries to leave before the ingredients are collected
    assert h.act(s, 0, comm.NO_MESSAGE)[0] == wait and h.work["held"] == 1
    ch.key("left", False)
    ch.key("work", True)
    h.act(s, 0, comm.NO_MESSAGE)
    h.act(s, 0, comm.NO_MESSAGE)
    assert h.work is None  # three steps of work: done
    ch.key("work", False)
    ch.key("left", True)
    s_have = int(task.sample_next(np.array([s]), np.array([wait]), np.array([0]), np.array([1.0]))[0])
    assert h.act(s_have, 0, comm.NO_MESSAGE)[0] == left  # now she moves
    # a tap counts even when released before the step ends; the utterance is the latest key
    ch.key("left", False)
    ch.key("right", True)
    ch.key("right", False)
    ch.say(1)
    ch.say(2)
    assert h.act(s_have, 0, comm.NO_MESSAGE) == (HUMAN_ACTIONS.index("right"), 2)
    assert h.act(s_have, 0, comm.NO_MESSAGE) == (wait, comm.NO_UTTERANCE)
    assert h.true_subgoal() is None and h.source == "live"


def test_the_experimenters_abort_ends_the_step(task):
    h, ch = _human(task)
    ch.notify(abort=True)
    with pytest.raises(TrialAborted):
        h.act(task.start, 0, comm.NO_MESSAGE)


def test_session_phases_follow_the_paper():
    proto = parse_protocol(live_text(conditions=["Silent", "CommPlan"], repetitions=2,
                                     training=True).encode())
    from commplan_study.design.schedule import make_schedule

    session = make_schedule(proto.study, 1)[0]
    kinds = [(p.kind, p.trial.condition if p.trial else p.condition) for p in session_phases(session)]
    first, second = session[1].condition, session[3].condition
    assert kinds == [("consent", ""), ("demographics", ""), ("trial", "Silent"),
                     ("trial", first), ("trial", first), ("questionnaire", first),
                     ("trial", second), ("trial", second), ("questionnaire", second),
                     ("open-ended", "")]
    check_live_protocol(proto)
    with pytest.raises(BadInput, match="Oracle"):
        check_live_protocol(parse_protocol(live_text(conditions=["Oracle"]).encode()))


def test_answers_are_checked_against_the_protocol(tmp_path):
    q = QuestionnaireSection()
    good = {i.id: 4 for i in q.items}
    assert validate(q, "questionnaire", good) == good
    for bad, match in (({**good, "fluency_1": 8}, "integer 1..7"),
                       ({**good, "fluency_1": True}, "integer 1..7"),
                       ({k: v for k, v in good.items() if k != "trust_2"}, "'trust_2' is required"),
                       ({**good, "email": "a@b"}, "unknown field")):
        with pytest.raises(BadInput, match=match):
            validate(q, "questionnaire", bad)
    with pytest.raises(BadInput, match="expected one of"):
        validate(q, "demographics", {"age_group": "12", "robot_experience": "Never"})
    with pytest.raises(BadInput, match="'agree' must be true"):
        validate(q, "consent", {"agree": False})
    # stored once, atomically; a second submission of the same form keeps the first
    (tmp_path / "study.sqlite").touch()
    store = AnswerStore(tmp_path / "study.sqlite")
    assert store.store("P01", "questionnaire", "CommPlan", good)
    assert not store.store("P01", "questionnaire", "CommPlan", {**good, "trust_1": 1})
    store.close()
    rows = read_answers(tmp_path / "study.sqlite")
    assert rows == [{"participant": "P01", "form": "questionnaire", "condition": "CommPlan",
                     "answers": good}]
    scores, items = scale_scores(q, rows)
    # reverse items scored 8 - 4 = 4: every scale 4
    assert scores.drop(columns=["participant", "condition"]).to_numpy().tolist() == [[4.0] * 4]
    low = {**good, "fluency_4": 1}  # "felt awkward": strongly disagree = fluent
    scores, _ = scale_scores(q, [{**rows[0], "answers": low}])
    assert scores["fluency"].iloc[0] == pytest.approx((4 + 4 + 4 + 7) / 4)


def test_a_late_decision_is_dropped_and_counted(task):
    """The planner process with the placeholder greedy robot (it decides at once): within the
    deadline its decisions are used; with a deadline no reply can meet, every step falls back to
    the default action and is counted."""
    from commplan_study.web.planner_process import PlannerProcess
    from planner.kitchen.policies import Observation

    proto = parse_protocol(live_text(conditions=["greedy"]).encode())
    p = PlannerProcess(proto, ["greedy"])
    try:
        assert p.wait_ready(120)
        fallback = lambda s: 0  # noqa: E731 - 'wait', unlike the greedy robot's first move
        robot = p.policy("greedy", fallback)
        obs = Observation(step=0, state=task.start, comm_state=0)
        robot.reset(obs, np.random.default_rng(0))
        d = robot.act(obs)
        assert d.robot_action == int(task.greedy_action[task.start]) != 0
        assert d.stats["deadline_missed"] is False and robot.missed == 0
        p.deadline_s = 0.0
        for k in range(1, 4):
            d = robot.act(Observation(step=k, state=task.start, comm_state=0))
            assert d.robot_action == 0 and d.stats["deadline_missed"] is True
        assert robot.missed == 3
        p.deadline_s = 5.0  # steps 1-3 were not planned (no reply could meet them): step 4 is
        d = robot.act(Observation(step=4, state=task.start, comm_state=0))
        assert d.stats["deadline_missed"] is False and len(robot.decision_s) == 2
    finally:
        p.close()
    assert not p.proc.is_alive()


def test_the_pages_ship_as_package_data():
    """Every file the server serves is in the package (pyproject's package-data patterns), so an
    installed package has its pages: no CDN, no build step."""
    import fnmatch
    import tomllib

    from commplan_study.web import server

    root = Path(__file__).resolve().parents[1]
    setup = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert "commplan_study.web" in setup["packages"]
    patterns = setup["package-data"]["commplan_study.web"]
    static = root / "commplan_study" / "web" / "static"
    served = set(server.STATIC_FILES) | {"participant.html", "experimenter.html"}
    assert served == {p.name for p in static.iterdir()}
    for name in served:
        assert any(fnmatch.fnmatch(f"static/{name}", pat) for pat in patterns), name
        text = server._static(name).decode()
        assert "http://" not in text and "https://" not in text, name  # nothing from outside
