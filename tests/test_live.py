"""A session with a person in a browser (`session --human browser`): the page in a real
chromium, the server's safety, the manifest-driven flow surviving a kill, the live human and the
planner process on their own."""

from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from browser import Experimenter, SessionProcess, chromium, free_port, have_browser, play
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.design.questionnaire import QuestionnaireSection, scale_scores, validate
from commplan_study.domains.kitchen.live import Channel, LiveHuman, TrialAborted
from commplan_study.runner.manifest import AnswerStore, read_answers
from commplan_study.web.session import check_live_protocol, session_phases
from planner.kitchen import comm
from planner.kitchen.task import HUMAN_ACTIONS
from commplan_study.domains.kitchen.settings import task_params

# the sync websockets client warns unless used as a context manager; these tests close it themselves
pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")


def live_text(**study) -> str:
    """quick.toml as a live protocol: the wall-clock budget, [study] keys overridden, short
    activities, and a Hand-crafted robot that asks as soon as its rules let it."""
    text = load_protocol("quick").raw.decode()  # resolved: every setting written out
    values = {
        "conditions": ["Hand-crafted"],
        "training": False,
        "repetitions": 1,
        "participants": 1,
        "max_steps": 50,
    } | study
    for key, v in values.items():
        toml = (
            "[" + ", ".join(f'"{x}"' for x in v) + "]"
            if isinstance(v, list)
            else f'"{v}"'
            if isinstance(v, str)
            else str(v).lower()
            if isinstance(v, bool)
            else str(v)
        )
        text, n = re.subn(rf"(?m)^{key} = [^#\n]*", f"{key} = {toml}  ", text, count=1)
        assert n == 1, key
    # the planner's budget only (the resolved text also has [calibration]'s own `trials`)
    text, n = re.subn(
        r"(?m)^\[planner\.budget\]\ntrials = \d+", "[planner.budget]\ntime_s = 0.3", text
    )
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

    # an unbounded queue: a test that reads her socket only now and then must not stop the
    # client's reader, which also answers the server's keepalive pings (a full queue of 16
    # board updates stalled it, and the server closed her socket after 40 s: 1011)
    return connect(
        url.replace("http://", "ws://").replace("/?", "/ws?"), open_timeout=10, max_queue=None
    )


def recv_until(ws, predicate, timeout=60.0) -> dict:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        msg = json.loads(ws.recv(timeout=max(0.01, t_end - time.monotonic())))
        if predicate(msg):
            return msg
    raise AssertionError("no such message")


def answer_forms(ws, *forms) -> None:
    answers = {
        "consent": {"agree": True},
        "demographics": {"age_group": "25-34", "robot_experience": "Never"},
    }
    for form in forms:
        recv_until(ws, lambda m, form=form: m.get("phase") == form)
        ws.send(json.dumps({"type": "form", "form": form, "answers": answers[form]}))
        assert recv_until(ws, lambda m: m["type"] in ("form_ok", "form_error")) == {
            "type": "form_ok"
        }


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
    return {
        "COMMPLAN_CACHE": os.environ.get("COMMPLAN_CACHE", ""),
        "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", ""),
    }


# --- the whole thing in a real browser --------------------------------------------------------


def _need_browser():
    if not have_browser():
        if os.environ.get("CI"):
            pytest.fail("chromium and chromedriver are missing: .ci/run installs them")
        pytest.skip("needs Debian's chromium and chromium-driver")


def shown(d, section, timeout=60):
    from selenium.webdriver.common.by import By

    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if d.find_element(By.ID, section).is_displayed():
            return
        time.sleep(0.05)
    raise AssertionError(f"section {section} not shown")


def consents(d, answers=(("age_group", "25-34"), ("robot_experience", "Never"))):
    """She agrees on the consent page and answers the demographics' required questions, as a
    person does; returns once her waiting page is shown."""
    from selenium.webdriver.common.by import By

    shown(d, "consent")
    d.find_element(By.ID, "agree").click()
    d.find_element(By.ID, "consent-submit").click()
    shown(d, "demographics")
    for name, value in answers:
        d.find_element(By.CSS_SELECTOR, f'input[name="{name}"][value="{value}"]').click()
    d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()
    shown(d, "wait")


def close(session, *browsers) -> None:
    """The end of a browser test, pass or fail: each browser that opened quits, then the
    session's process is killed."""
    for b in browsers:
        if b is not None:
            b.quit()
    session.kill()


def wait_js(d, script, timeout=60, what=""):
    """Poll `return <script>` in the page until it is truthy; returns the value."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = d.execute_script(f"return {script}")
        if v:
            return v
        time.sleep(0.1)
    seen = d.execute_script(
        "return [...document.querySelectorAll('main > section:not([hidden]), "
        "#overlay:not([hidden])')].map((e) => e.id + ': ' + "
        "e.innerText.slice(0, 120))"
    )
    raise AssertionError(f"{what or script}: not so after {timeout} s; the page shows {seen}")


def rect(d, element_id) -> dict:
    return d.execute_script(
        f"const r = document.getElementById('{element_id}')"
        ".getBoundingClientRect(); return {top: r.top, bottom: r.bottom, "
        "vh: window.innerHeight};"
    )


def in_view(d, element) -> bool:
    return d.execute_script(
        "const r = arguments[0].getBoundingClientRect(); "
        "return r.top >= 0 && r.bottom <= window.innerHeight && r.height > 0;",
        element,
    )


def test_a_whole_session_in_chromium_both_pages_open_without_reload(tmp_path):
    """A lab's session as it is run: the participant's page and the experimenter's page in two
    chromiums, opened once and never reloaded. Consent, demographics (with her own words for her
    gender), two Hand-crafted trials played with the keys (the robot asks; she answers with a
    number key), each started with the experimenter's Start button, the questionnaire (with a
    statement missed first) and the open-ended survey; then the logs and the stored answers."""
    _need_browser()
    from selenium.webdriver.common.by import By

    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path, repetitions=2), study, env=env())
    d = e = None
    try:
        p_url, e_url = s.urls()
        d, e = chromium(), chromium()
        d.get(p_url)
        e.get(e_url)

        shown(d, "consent")
        button = d.find_element(By.ID, "consent-submit")
        assert not button.is_enabled()  # no consent, no study
        d.find_element(By.ID, "agree").click()
        button.click()
        shown(d, "demographics")
        d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()  # required unanswered
        error = d.find_element(By.ID, "form-error")
        assert "Please answer" in error.text and in_view(d, error)
        missing = d.find_elements(By.CSS_SELECTOR, "#demographics-form fieldset.missing")
        assert [m.find_element(By.TAG_NAME, "legend").text for m in missing] == [
            "Your age *",
            "How much have you worked with robots before? *",
        ]
        for name, value in (
            ("age_group", "25-34"),
            ("robot_experience", "A few times"),
            ("gender", "Prefer to self-describe"),
        ):
            d.find_element(By.CSS_SELECTOR, f'input[name="{name}"][value="{value}"]').click()
        words = d.find_element(By.CSS_SELECTOR, 'input[name="gender_text"]')
        assert words.is_displayed()  # "Prefer to self-describe" opens a box for her words
        words.send_keys("agender")
        d.find_element(By.CSS_SELECTOR, "#demographics-form button").click()
        shown(d, "wait")

        # the experimenter's page, as it was opened: Start once the robot is ready
        wait_js(
            e,
            "!document.getElementById('start').disabled",
            timeout=300,
            what="Start enabled for trial 1",
        )
        abort, pause = e.find_element(By.ID, "abort"), e.find_element(By.ID, "pause")
        assert not abort.is_enabled() and not pause.is_enabled()
        # a disabled Abort is grey like any disabled button, not red
        assert abort.value_of_css_property("background-color") == pause.value_of_css_property(
            "background-color"
        )
        r = rect(e, "kitchen")
        assert r["bottom"] <= r["vh"], r  # her live view is above the fold
        asked, geometry = [], {}
        for trial in (1, 2):
            if trial == 2:  # the Start of the next trial, on the same page, without a reload
                wait_js(
                    e,
                    "!document.getElementById('start').disabled",
                    timeout=20,
                    what="Start enabled for trial 2 without a reload",
                )
            e.find_element(By.ID, "start").click()
            shown(d, "trial")
            wait_js(d, "state && state.step >= 1", timeout=20)
            geometry.setdefault("quiet", rect(d, "kitchen"))
            # the running trial is `running` in the schedule, not `planned`
            wait_js(
                e,
                "[...document.querySelectorAll('#schedule tr.current td')]"
                ".some((c) => c.textContent === 'running')",
                timeout=10,
            )

            def on_ask(banner_text):
                asked.append(banner_text)
                geometry["banner"] = rect(d, "kitchen")
                d.save_screenshot(str(tmp_path / "trial-ask.png"))
                return "3"  # "I am going to L3"

            after = "wait" if trial == 1 else "questionnaire"
            play(
                d,
                until=lambda after=after: d.find_element(By.ID, after).is_displayed(),
                on_ask=on_ask,
            )
            if trial == 1:
                assert (
                    d.find_element(By.ID, "wait-title").text == "Round finished \u2014 well done!"
                )
                wait_js(
                    e,
                    "document.querySelectorAll('#results tr').length === 2",
                    timeout=10,
                    what="trial 1 among the finished trials",
                )
                e.save_screenshot(str(tmp_path / "experimenter-after-trial-1.png"))
        assert asked and "Where are you going?" in asked[0]
        # a banner does not move the kitchen, and the whole board is in view
        assert geometry["banner"]["top"] == geometry["quiet"]["top"]
        assert geometry["banner"]["bottom"] <= geometry["banner"]["vh"], geometry

        # the questionnaire: a statement missed is marked, in view, and said beside the button
        q = QuestionnaireSection()
        chosen = {item.id: 1 + (j % q.points) for j, item in enumerate(q.items)}
        skipped = q.items[len(q.items) // 2].id
        for item_id, v in chosen.items():
            if item_id != skipped:
                d.find_element(By.CSS_SELECTOR, f'input[name="{item_id}"][value="{v}"]').click()
        d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
        error = d.find_element(By.ID, "form-error")
        assert "(1 left)" in error.text and in_view(d, error)
        marked = d.find_elements(By.CSS_SELECTOR, "#questionnaire-form tr.missing")
        assert [m.get_attribute("data-item") for m in marked] == [skipped]
        assert in_view(d, marked[0])
        d.save_screenshot(str(tmp_path / "questionnaire-missing.png"))
        d.find_element(
            By.CSS_SELECTOR, f'input[name="{skipped}"][value="{chosen[skipped]}"]'
        ).click()
        assert not d.find_elements(By.CSS_SELECTOR, "#questionnaire-form tr.missing")
        d.find_element(By.CSS_SELECTOR, "#questionnaire-form button").click()
        shown(d, "open-ended")
        d.find_element(By.CSS_SELECTOR, 'textarea[name="communication"]').send_keys(
            "It asked once."
        )
        d.find_element(By.CSS_SELECTOR, "#open-ended-form button").click()
        shown(d, "done")
        latency = d.execute_script("return window.commplanLatency")
        code, out = s.finish()
        assert code == 0, s.stderr()
        # the experimenter's page says the session is over, not that her page is connected
        wait_js(
            e,
            "document.getElementById('now').textContent.startsWith('Session complete')",
            timeout=10,
        )
        people = e.find_element(By.ID, "people").text
        assert "connected" not in people and "thank-you page" in people
        assert len(e.find_elements(By.CSS_SELECTOR, "#results tr")) == 3  # a header, 2 trials
    finally:
        close(s, d, e)

    doc = json.loads(out)
    assert doc["completed"] == doc["planned"] == 2 and doc["failed"] == 0
    rows = manifest_rows(study)
    assert all(r["status"] == "completed" and r["human_source"] == "live" for r in rows)
    logs = [read_trial(study / r["log_path"]) for r in rows]
    for log in logs:
        assert log.complete and log.metadata["human_source"] == "live"
        steps = [r["step"] for r in log.records]
        assert steps == list(range(len(steps))) and len(steps) == log.summary["steps"]
        assert len(steps) == 50 or log.summary["completed"]
        # her keys are the log's actions: she walked, and she worked at the stations
        actions = [r["human"]["action"] for r in log.records]
        assert {"left", "up"} <= set(actions)
        assert sum(r["human"]["activity"] == "working" for r in log.records) >= 4
        # every step's planner record: a decision in time or a counted miss
        assert all("deadline_missed" in r["planner"] for r in log.records)
        # the measured wall clock beside the ideal one, and the trial's timing in its summary
        assert all(r["wall"]["t_s"] >= r["t_s"] - 1e-6 for r in log.records[1:])
        timing = log.summary["timing"]
        assert 0.25 < timing["step_period_s"]["p50"] < 0.35
        # no pause: its only event is its start, promptly after the countdown (was 2.8 s)
        assert timing["pauses"]["n"] == 0 and [e["kind"] for e in log.events] == ["start"]
        assert log.events[0]["delay_s"] < 0.5, log.events
        assert timing["deadline_missed"] == sum(
            r["planner"]["deadline_missed"] for r in log.records
        )
        assert timing["key_to_screen_ms"]["n"] > 0 and timing["key_to_screen_ms"]["p50"] < 2000
    # the ask at the step it was said (ask_once: once a trial), her answer at a later step
    for log in logs:
        ask = [r["step"] for r in log.records if r["robot"]["message"] == "ask-where"]
        said = [
            (r["step"], r["human"]["utterance"]) for r in log.records if r["human"]["utterance"]
        ]
        assert len(ask) <= 1 and all(u == "L3" and k > ask[0] for k, u in said[:1])
    # the page's measurements reach the summaries (but those still in flight as a trial ends)
    in_summaries = sum(g.summary["timing"]["key_to_screen_ms"]["n"] for g in logs)
    assert 0.8 * len(latency) <= in_summaries <= len(latency)
    assert latency and all(0 < v < 2000 for v in latency)
    assert doc["trials"][0]["deadline_missed"] == logs[0].summary["timing"]["deadline_missed"]
    from commplan_study import cli  # replayable like any other log

    assert (
        cli.main(["replay", str(study / rows[0]["log_path"]), "--save", str(tmp_path / "t.rrd")])
        == 0
    )

    stored = {
        (a["form"], a["condition"]): a["answers"] for a in read_answers(study / "study.sqlite")
    }
    assert stored[("consent", "")] == {"agree": True}
    assert stored[("demographics", "")] == {
        "age_group": "25-34",
        "robot_experience": "A few times",
        "gender": "Prefer to self-describe",
        "gender_text": "agender",
    }
    assert stored[("questionnaire", "Hand-crafted")] == chosen
    assert stored[("open-ended", "")] == {"communication": "It asked once."}


def test_a_reload_and_a_crash_with_both_pages_left_open(tmp_path):
    """In chromium, as a lab meets them: her page reloaded mid-trial says "Welcome back" and the
    round goes on; the server killed (SIGKILL) mid-trial and started again with the same
    command: both pages, never reloaded, reconnect by themselves; hers says welcome back and that
    the round starts again, the experimenter's names the interrupted trial and its partial log and
    still lists the trial finished before the crash; Start works there at once."""
    _need_browser()
    from selenium.webdriver.common.by import By

    study = tmp_path / "S"
    proto = write_live(
        tmp_path, conditions=["greedy"], training=True, training_condition="greedy", max_steps=40
    )
    port = free_port()
    s = SessionProcess(proto, study, env=env(), port=port)
    d = e = None
    try:
        p_url, e_url = s.urls()
        d, e = chromium(), chromium()
        d.get(p_url)
        e.get(e_url)
        consents(d)
        start = "!document.getElementById('start').disabled"
        wait_js(e, start, timeout=240, what="Start enabled")
        e.find_element(By.ID, "start").click()
        step = wait_js(d, "state && state.step >= 5 && state.step", timeout=30)
        d.refresh()  # she reloads her page mid-trial
        text = wait_js(
            d,
            "!document.getElementById('overlay').hidden && "
            "document.getElementById('overlay').textContent",
            timeout=15,
        )
        assert text.startswith("Welcome back \u2014 the round goes on in ")
        d.save_screenshot(str(tmp_path / "participant-after-reload.png"))
        wait_js(
            d,
            f"state && state.step > {step} + 2 && document.getElementById('overlay').hidden",
            timeout=10,
            what="the round goes on after the reload",
        )
        play(d, until=lambda: d.find_element(By.ID, "wait").is_displayed())
        wait_js(e, start, timeout=20, what="Start for trial 2")
        e.find_element(By.ID, "start").click()
        # trial 2's own steps (until its countdown, `state` is still trial 1's last)
        wait_js(
            d,
            "phase.phase === 'trial' && phase.round === 2 && state && state.step >= 4",
            timeout=30,
        )
        time.sleep(0.6)  # a flush of the partial log
        s.kill()  # the crash
        wait_js(
            d,
            "document.getElementById('overlay').textContent.includes('Connection lost')",
            timeout=10,
        )

        s = SessionProcess(proto, study, env=env(), port=port)  # the same command again
        assert s.urls() == (p_url, e_url)
        wait_js(
            d,
            "document.getElementById('wait-title').textContent === 'Welcome back' && "
            "!document.getElementById('wait').hidden",
            timeout=30,
            what="her page, reconnected by itself, says welcome back",
        )
        assert d.find_element(By.ID, "wait-text").text.startswith(
            "Round 2 was interrupted. It starts again from its beginning"
        )
        d.save_screenshot(str(tmp_path / "participant-after-restart.png"))
        notice = wait_js(
            e,
            "document.querySelector('#notices .notice') && "
            "document.querySelector('#notices .notice').textContent",
            timeout=30,
        )
        assert notice.startswith(
            "Trial 2 (greedy, repetition 1) was interrupted when the "
            "session stopped; its partial log ("
        )
        assert "is kept as logs/P01/.partial/02-greedy-r1.1.mcap" in notice
        # read in one go: each status re-draws the table (its old rows go stale)
        rows = e.execute_script(
            "return [...document.querySelectorAll('#results tr')]"
            ".map((r) => r.innerText.replace(/\\s+/g, ' ').trim())"
        )[1:]
        assert len(rows) == 1 and rows[0].startswith(
            "1 training no (step limit) 40 "
        )  # from the first run
        e.save_screenshot(str(tmp_path / "experimenter-after-restart.png"))
        wait_js(e, start, timeout=240, what="Start after the restart")
        e.find_element(By.ID, "start").click()
        shown(d, "trial", timeout=20)
        wait_js(d, "state && state.step >= 2", timeout=30)
    finally:
        close(s, d, e)
    rows = manifest_rows(study)
    assert rows[0]["status"] == "completed" and rows[0]["attempts"] == 1
    assert rows[1]["attempts"] == 2
    reloaded = read_trial(study / rows[0]["log_path"])
    assert reloaded.summary["timing"]["page_reloads"] == 1
    # a reload is quick: her page may be back before the next step finds it gone
    assert reloaded.events[0]["kind"] == "start"
    # (her scripted hand may also be told to step back from the arm: hold_warning)
    kinds = [
        e["kind"]
        for e in reloaded.events
        if e["kind"] in ("page_back", "page_lost", "pause", "resume")
    ]
    assert sorted(kinds) == ["page_back", "page_lost", "pause", "resume"], kinds
    assert kinds[-1] == "resume" and kinds.index("page_lost") < kinds.index("page_back")
    pause = next(e for e in reloaded.events if e["kind"] == "pause")
    # (counted from the step that found her page gone, to 2 s after it was back)
    resume = next(e for e in reloaded.events if e["kind"] == "resume")
    assert pause["reason"] == "page" and resume["paused_s"] >= 1.5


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
        for url in (
            base + "/",
            base + "/?token=wrong",
            base + "/experimenter?token=" + token,
            base + "/static/participant.js",
            base + "/static/nope.js?token=x",
        ):
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(url, timeout=10)
            assert err.value.code == 403, url
        with urllib.request.urlopen(p_url, timeout=10) as r:
            assert r.status == 200 and b"Cooking with a robot" in r.read()
        with urllib.request.urlopen(f"{base}/static/kitchen.js?token={token}", timeout=10) as r:
            assert b"drawKitchen" in r.read()
        # what a browser asks for on its own, without the token: nothing there, and no 403
        with urllib.request.urlopen(f"{base}/favicon.ico", timeout=10) as r:
            assert r.status == 204 and r.read() == b""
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
        first.send(
            json.dumps(
                {
                    "type": "form",
                    "form": "demographics",
                    "answers": {"age_group": "25-34", "robot_experience": "Never", "name": "Ada"},
                }
            )
        )
        err_msg = recv_until(first, lambda m: m["type"] in ("form_ok", "form_error"))
        assert err_msg["type"] == "form_error" and "unknown field(s) name" in err_msg["error"]
        # a reload: the new page's socket comes before the old one's close; it is hers, not
        # "in use" (which would strand her reloaded page)
        second.close()
        reloaded = participant_socket(p_url)
        time.sleep(0.3)
        first.close()
        assert json.loads(reloaded.recv(timeout=10))["type"] == "config"
        reloaded.close()
    finally:
        s.kill()
    stored = read_answers(study / "study.sqlite")
    assert [a["form"] for a in stored] == ["consent"]


def test_hri2020_live_is_hri2020_with_the_wall_clock_budget():
    from commplan_study.design.protocol import load_protocol

    live, sim = load_protocol("hri2020-live").settings, load_protocol("hri2020").settings
    assert live.planner.budget.time_s == 0.3 and sim.planner.budget.trials is not None

    def same(s):
        return s.model_dump(
            exclude={"study": {"name", "description"}, "planner": {"budget"}, "live": True}
        )

    assert same(live) == same(sim)
    check_live_protocol(load_protocol("hri2020-live"))


def test_each_live_domain_names_its_own_built_in_live_protocol():
    """`Domain.live_protocol`: a built-in protocol of that domain, planned in wall-clock time,
    that a live session accepts; a protocol with an effort budget is pointed to it."""
    from commplan_study import registry
    from commplan_study.design import BUILTIN
    from commplan_study.errors import BadInput

    live = {}
    for name in registry.domains():
        domain = registry.get(name)
        if domain.live_scene is None:
            continue
        live[name] = domain.live_protocol
        assert domain.live_protocol in BUILTIN
        proto = load_protocol(domain.live_protocol)
        assert proto.domain is domain and proto.settings.planner.budget.time_s is not None
        check_live_protocol(proto)
    assert live == {"kitchen": "hri2020-live", "movers": "movers-live"}
    with pytest.raises(BadInput, match=r"\(or use the built-in hri2020-live\)"):
        check_live_protocol(load_protocol("hri2020"))


def test_browser_session_refuses_an_effort_budget(tmp_path, capsys):
    from commplan_study import cli

    f = tmp_path / "p.toml"
    f.write_text(live_text().replace("time_s = 0.3", "trials = 3"))
    assert (
        cli.main(
            [
                "session",
                str(f),
                "--study",
                str(tmp_path / "S"),
                "--participant",
                "P01",
                "--human",
                "browser",
            ]
        )
        == 2
    )
    assert "field planner.budget" in capsys.readouterr().err
    assert not (tmp_path / "S").exists()


# --- killed, restarted; paused on disconnect ---------------------------------------------------


def test_killed_server_resumes_at_the_right_trial_at_the_same_addresses(tmp_path):
    """Three trials; the server is killed (SIGKILL) while the second runs. The same command
    continues at the same addresses (the tokens are kept in the study directory, mode 0600, and
    nowhere else): the forms and the first trial are not asked for or run again; the terminal,
    the experimenter's page and hers say the second trial was interrupted and where its partial
    log went, and it reruns from its start; the first trial is still among the finished ones."""
    study = tmp_path / "S"
    # the placeholder greedy robot: no planner to warm up, the session's flow is what is tested
    proto = write_live(
        tmp_path,
        conditions=["greedy"],
        training=True,
        training_condition="greedy",
        repetitions=2,
        max_steps=12,
    )
    port = free_port()  # a restart listens where the pages left open look for it
    s = SessionProcess(proto, study, env=env(), port=port)
    try:
        p_url, ws, ex = start_first_trial(s)
        e_url = s.urls()[1]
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
    token_file = study / ".session-tokens" / "P01.json"
    assert token_file.stat().st_mode & 0o777 == 0o600
    assert (study / ".session-tokens").stat().st_mode & 0o777 == 0o700
    tokens = json.loads(token_file.read_text())
    assert p_url.endswith(tokens["participant"]) and e_url.endswith(tokens["experimenter"])

    s = SessionProcess(proto, study, env=env(), port=port)
    try:
        assert s.urls() == (p_url, e_url)  # the pages left open find the session again
        ws = participant_socket(p_url)
        # no consent or demographics again: straight to the interrupted trial, said so
        msg = recv_until(ws, lambda m: m["type"] == "phase" and m["phase"] != "starting")
        assert msg["phase"] == "wait" and msg["round"] == 2 and msg["interrupted"] is True
        said = s.wait_for(r"trial 2/3 \(greedy, repetition 1\) was interrupted[^\n]*").group(0)
        assert (
            "its partial log (" in said
            and "steps) is kept as logs/P01/.partial/"
            "02-greedy-r1.1.mcap; it starts again from its beginning"
            in said
        )
        ex = Experimenter(e_url)
        ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=240)
        assert [n for n in ex.status["notices"] if "Trial 2 (greedy, repetition 1) was interrupted"]
        # the finished trials are the session's, not only this run's
        assert [(r["position"], r["steps"]) for r in ex.status["results"]] == [(1, 12)]
        ex.command("start")
        recv_until(ws, lambda m: m.get("phase") == "wait" and m["round"] == 3, timeout=120)
        rows = manifest_rows(study)
        assert rows[1]["status"] == "completed" and rows[2]["status"] == "planned"
        ex.wait_until(lambda x: len(x.status.get("results", [])) == 2)
        assert ex.status["notices"][0].endswith("Its rerun is completed.")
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
    assert f"its partial log ({len(kept.records)} steps)" in said
    assert read_trial(study / rows[1]["log_path"]).complete
    # the tokens are in their file and nowhere else: not in a log, the manifest or the protocol
    for f in study.rglob("*"):
        if f.is_file() and f != token_file:
            data = f.read_bytes()
            assert tokens["participant"].encode() not in data, f
            assert tokens["experimenter"].encode() not in data, f


def test_disconnect_pauses_the_trial_and_reconnect_continues(tmp_path):
    """Her page goes (a reload) mid-trial: the trial stands still; the page that comes back is
    told when it goes on (`resuming`, so it can say "Welcome back"), and it does. An
    experimenter's pause likewise. The trial's log has each pause, its reason and its length, and
    her page lost and back, as events beside the steps' measured wall clock."""
    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path, conditions=["greedy"], max_steps=60), study, env=env())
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
        resuming = recv_until(ws, lambda m: m["type"] == "resuming")
        assert resuming == {"type": "resuming", "in_s": 2.0, "step": held}
        later = recv_until(ws, lambda m: m["type"] == "state" and m["step"] > held + 2)
        assert later["step"] > held
        ex.command("pause")
        recv_until(ws, lambda m: m["type"] == "paused")
        time.sleep(1.0)
        ex.command("resume")
        recv_until(ws, lambda m: m["type"] == "resumed")
        recv_until(ws, lambda m: m["type"] == "state")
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
    partial = list((study / "logs" / "P01" / ".partial").glob("01-*.mcap"))
    assert len(partial) == 1
    with sqlite3.connect(study / "study.sqlite") as c:
        notes = c.execute("SELECT participant, position, step, text FROM annotations").fetchall()
    assert len(notes) == 1 and notes[0][:2] == ("P01", 1) and notes[0][3] == "reloaded the page"
    assert notes[0][2] > held

    log = read_trial(partial[0], verify=False)
    start, *events = log.events
    assert start["kind"] == "start" and start["step"] == 0
    kinds = [(e["kind"], e.get("reason")) for e in events]
    assert kinds == [
        ("page_lost", None),
        ("pause", "page"),
        ("page_back", None),
        ("resume", None),
        ("pause", "experimenter"),
        ("resume", None),
    ], kinds
    lost, page_pause, back, page_resume, ex_pause, ex_resume = events
    assert page_pause["step"] == held and lost["wall_s"] <= page_pause["wall_s"] + 0.35
    # away 2.3 s and more, then the 2 s the page gets to find its keys
    assert page_resume["paused_s"] >= 2.0 + 2.0 and back["wall_s"] < page_resume["wall_s"]
    # it takes hold at the next step (within 0.3 s of the command) and lasts until Resume
    assert 0.6 <= ex_resume["paused_s"] < 2.0 and ex_pause["step"] > held
    walls = [r["wall"] for r in log.records]
    assert walls[held]["period_s"] >= page_resume["paused_s"]  # the step it stood still in
    assert all(e["t_s"] == pytest.approx(e["step"] * 0.3) for e in log.events)


def test_the_experimenter_is_told_of_each_trial_on_one_connection(tmp_path):
    """One experimenter connection, never renewed (a page not reloaded): Start is offered for
    the second trial as for the first (`started` false once the first has ended: it stayed true
    until a reload), a running trial is `running` in the schedule, and the end of the session is
    said (`done`)."""
    study = tmp_path / "S"
    s = SessionProcess(
        write_live(tmp_path, conditions=["greedy"], repetitions=2, max_steps=10), study, env=env()
    )
    try:
        p_url, ws, ex = start_first_trial(s)
        for trial in (1, 2):
            if trial == 2:
                ex.wait_until(
                    lambda x: (
                        x.status.get("trial") == 2
                        and x.status["phase"] == "trial"
                        and not x.status["started"]
                        and not x.status["running"]
                    ),
                    timeout=30,
                )
                ex.command("start")
            ex.wait_until(
                lambda x, t=trial: x.status["schedule"][t - 1]["status"] == "running", timeout=30
            )
            ex.wait_until(
                lambda x, t=trial: x.status["schedule"][t - 1]["status"] == "completed", timeout=60
            )
        assert [r["position"] for r in ex.status["results"]] == [1, 2]
        recv_until(ws, lambda m: m.get("phase") == "questionnaire")
        answers = {item.id: 4 for item in QuestionnaireSection().items}
        ws.send(json.dumps({"type": "form", "form": "questionnaire", "answers": answers}))
        recv_until(ws, lambda m: m.get("phase") == "open-ended")
        ws.send(json.dumps({"type": "form", "form": "open-ended", "answers": {}}))
        ex.wait_until(lambda x: x.status.get("done") is True and x.status["phase"] is None)
        assert s.finish()[0] == 0
    finally:
        s.kill()


def test_waiting_for_start_sleeps_and_a_loopback_address_is_not_called_reachable(tmp_path):
    """While the experimenter has not pressed Start (the planner ready), the session's main
    process sleeps: it used 40-67 % of a core polling. And 127.0.0.2 is this machine too."""
    study = tmp_path / "S"
    s = SessionProcess(
        write_live(tmp_path, conditions=["greedy"]), study, env=env(), extra=("--host", "127.0.0.2")
    )
    try:
        p_url, e_url = s.urls()
        assert p_url.startswith("http://127.0.0.2:")
        ws = participant_socket(p_url)
        answer_forms(ws, "consent", "demographics")
        ex = Experimenter(e_url)
        ex.wait_until(
            lambda x: x.status.get("planner_ready") and x.status.get("phase") == "trial",
            timeout=240,
        )
        s.wait_for(r"press Start")
        time.sleep(1.0)
        c0, t0 = s.cpu_s(), time.monotonic()
        time.sleep(4.0)
        share = (s.cpu_s() - c0) / (time.monotonic() - t0)
        assert share < 0.1, f"{share:.0%} of a core while waiting for Start"
        assert "reachable from other machines" not in s.stderr()
        assert "warning" not in s.stderr()
        ws.close()
        ex.close()
    finally:
        s.kill()


def test_ctrl_c_says_what_was_kept_and_how_to_go_on(tmp_path):
    """Ctrl-C in the session's terminal (SIGINT to its process group, the planner's process
    too) mid-trial: no traceback, one line naming the interrupted trial and its partial log and
    the command that continues, exit status 130; the partial log is where it says."""
    study = tmp_path / "S"
    proto = write_live(tmp_path, conditions=["greedy"], max_steps=60)
    # PYTHONFAULTHANDLER: a session that does not stop is sent SIGABRT, and its every thread's
    # stack is in the failure (one CI run timed out here once, with nothing to say where)
    s = SessionProcess(proto, study, env={**env(), "PYTHONFAULTHANDLER": "1"})
    try:
        p_url, ws, ex = start_first_trial(s)
        recv_until(ws, lambda m: m["type"] == "state" and m["step"] >= 4)
        s.interrupt()
        try:
            # it stops in about a second; at most 15 s are its bounded joins (web server,
            # planner process), the rest is a loaded machine's margin
            code, _ = s.finish(timeout=60)
        except subprocess.TimeoutExpired:
            # where its SIGINT went: pending, blocked, ignored or caught (bit 2 of each mask)
            masks = [
                line
                for line in Path(f"/proc/{s.proc.pid}/status").read_text().splitlines()
                if line.startswith(("SigPnd", "ShdPnd", "SigBlk", "SigIgn", "SigCgt"))
            ]
            os.kill(s.proc.pid, signal.SIGABRT)
            s.proc.wait(10)
            pytest.fail(
                f"no exit within 60 s of Ctrl-C; its signal masks {masks}; its stderr:\n"
                f"{s.stderr()[-8000:]}"
            )
    finally:
        s.kill()
    err = s.stderr()
    assert code == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(
        "commplan-study session: stopped; trial 1 (greedy, repetition 1) "
        "was running: its partial log is kept as logs/P01/.partial/"
        "01-greedy-r1.1.mcap, and it starts again from its beginning; every "
        "finished trial and stored form is kept; the same command continues "
        f"the session: commplan-study session {proto} --study {study} "
        "--participant P01 --human browser --port 0"
    ), last
    assert read_trial(
        study / "logs" / "P01" / ".partial" / "01-greedy-r1.1.mcap", verify=False
    ).records
    assert [r["status"] for r in manifest_rows(study)] == ["planned"]


@pytest.mark.parametrize(
    "args, flag, expected",
    [
        (["--host", "999.1.2.3"], "--host 999.1.2.3", "not an address or host name"),
        (["--host", "192.0.2.1"], "--host 192.0.2.1", "not an address of this machine"),
        (["--participant", "P09"], "--participant P09", "a new study of quick plans P01..P01"),
        (["--port", "{busy}"], "--port {busy}", "cannot listen on it at 127.0.0.1"),
    ],
)
def test_a_failed_start_names_its_flag_and_makes_no_study(tmp_path, capsys, args, flag, expected):
    import socket

    from commplan_study import cli

    with socket.socket() as busy:  # a port something else listens on
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = str(busy.getsockname()[1])
        args = [a.replace("{busy}", port) for a in args]
        argv = [
            "session",
            str(write_live(tmp_path)),
            "--study",
            str(tmp_path / "S"),
            "--participant",
            "P01",
            "--human",
            "browser",
            "--port",
            "0",
        ]
        for k in range(0, len(args), 2):
            if args[k] in argv:
                argv[argv.index(args[k]) + 1] = args[k + 1]
            else:
                argv += args[k : k + 2]
        assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"commplan-study session: error: {flag.replace('{busy}', port)}: {expected}"
    ), err
    assert not (tmp_path / "S").exists()


def test_session_help_names_every_built_in_protocol(capsys):
    from commplan_study import cli
    from commplan_study.design.protocol import BUILTIN

    with pytest.raises(SystemExit):
        cli.main(["session", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert all(name in text for name in BUILTIN) and "hri2020-live" in text


def test_the_session_keeps_its_tokens_private_in_the_study(tmp_path):
    from commplan_study.web.server import session_tokens

    first = session_tokens(tmp_path, "P01")
    assert session_tokens(tmp_path, "P01") == first and session_tokens(tmp_path, "P02") != first
    assert len(set(first)) == 2 and all(len(t) == 24 for t in first)
    path = tmp_path / ".session-tokens" / "P01.json"
    assert path.stat().st_mode & 0o777 == 0o600
    path.chmod(0o644)  # loosened by someone: tightened again when read
    session_tokens(tmp_path, "P01")
    assert path.stat().st_mode & 0o777 == 0o600
    path.write_text("{}")
    with pytest.raises(BadInput, match=r"P01\.json: expected the session's two tokens"):
        session_tokens(tmp_path, "P01")


def test_the_robot_names_the_boards_labels_and_which_sandwich_is_next(task):
    from commplan_study.domains.kitchen.live import command_note, page_text

    assert page_text("inform-L3") == "I am going to location 3 (L3)."
    assert page_text("inform-L6") == "I am going back to refill juice (location 6, L6)."
    assert page_text("command-sandwich-L2") == "Please make the next sandwich at location 2 (L2)."
    assert page_text("ask-where") == "Where are you going?"
    kitchen = {"human_stage": "need-ingredients", "sandwiches_done": 1}
    assert (
        command_note("command-sandwich-L1", kitchen)
        == "That is sandwich 2 of 4: the next one you cook."
    )
    assert (
        command_note("command-sandwich-L1", {**kitchen, "human_stage": "have-ingredients"})
        == "That is sandwich 2 of 4: the one whose ingredients you are carrying."
    )
    assert (
        command_note("command-sandwich-L2", {**kitchen, "human_stage": "cooked-at-L1"})
        == "That is sandwich 3 of 4: the next one you cook."
    )
    assert (
        command_note("command-sandwich-L2", {"human_stage": "cooked-at-L2", "sandwiches_done": 3})
        is None
    )
    assert command_note("inform-L3", kitchen) is None
    from commplan_study.web.server import is_loopback

    assert is_loopback("127.0.0.2") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.1")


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
    ch.key("left", True)  # she tries to leave before the ingredients are collected
    assert h.act(s, 0, comm.NO_MESSAGE)[0] == wait and h.work["held"] == 1
    ch.key("left", False)
    ch.key("work", True)
    h.act(s, 0, comm.NO_MESSAGE)
    h.act(s, 0, comm.NO_MESSAGE)
    assert h.work is None  # three steps of work: done
    ch.key("work", False)
    ch.key("left", True)
    s_have = int(
        task.sample_next(np.array([s]), np.array([wait]), np.array([0]), np.array([1.0]))[0]
    )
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
    proto = parse_protocol(
        live_text(conditions=["Silent", "CommPlan"], repetitions=2, training=True).encode()
    )
    from commplan_study.design.schedule import make_schedule

    session = make_schedule(proto.study, 1)[0]
    kinds = [
        (p.kind, p.trial.condition if p.trial else p.condition) for p in session_phases(session)
    ]
    first, second = session[1].condition, session[3].condition
    assert kinds == [
        ("consent", ""),
        ("demographics", ""),
        ("trial", "Silent"),
        ("trial", first),
        ("trial", first),
        ("questionnaire", first),
        ("trial", second),
        ("trial", second),
        ("questionnaire", second),
        ("open-ended", ""),
    ]
    check_live_protocol(proto)
    with pytest.raises(BadInput, match="Oracle"):
        check_live_protocol(parse_protocol(live_text(conditions=["Oracle"]).encode()))


def test_a_live_session_learns_online_and_refuses_a_probe():
    # "online" needs no training-trial probe: the robots are made before she arrives
    def with_personalise(value):
        return parse_protocol(
            (live_text(training=True) + f'\n[robot]\npersonalise = "{value}"\n').encode()
        )

    check_live_protocol(with_personalise("online"))
    for value in ("probe", "probe+online"):
        with pytest.raises(BadInput, match='robot.personalise.*expected "none" or "online"'):
            check_live_protocol(with_personalise(value))


def test_answers_are_checked_against_the_protocol(tmp_path):
    q = QuestionnaireSection()
    good = {i.id: 4 for i in q.items}
    assert validate(q, "questionnaire", good) == good
    for bad, match in (
        ({**good, "fluency_1": 8}, "integer 1..7"),
        ({**good, "fluency_1": True}, "integer 1..7"),
        ({k: v for k, v in good.items() if k != "trust_2"}, "'trust_2' is required"),
        ({**good, "email": "a@b"}, "unknown field"),
    ):
        with pytest.raises(BadInput, match=match):
            validate(q, "questionnaire", bad)
    with pytest.raises(BadInput, match="expected one of"):
        validate(q, "demographics", {"age_group": "12", "robot_experience": "Never"})
    with pytest.raises(BadInput, match="'agree' must be true"):
        validate(q, "consent", {"agree": False})
    # "Prefer to self-describe" comes with her own words, and only that choice does
    base = {"age_group": "25-34", "robot_experience": "Never"}
    described = {**base, "gender": "Prefer to self-describe", "gender_text": "agender"}
    assert validate(q, "demographics", described) == described
    with pytest.raises(
        BadInput, match="'gender_text' goes with 'gender' = 'Prefer to self-describe'"
    ):
        validate(q, "demographics", {**base, "gender": "Woman", "gender_text": "agender"})
    with pytest.raises(BadInput, match="at most 200 characters"):
        validate(q, "demographics", {**described, "gender_text": "x" * 201})
    with pytest.raises(BadInput, match="unknown field"):
        validate(q, "demographics", {**base, "age_group_text": "old"})
    # stored once, atomically; a second submission of the same form keeps the first
    (tmp_path / "study.sqlite").touch()
    store = AnswerStore(tmp_path / "study.sqlite")
    assert store.store("P01", "questionnaire", "CommPlan", good)
    assert not store.store("P01", "questionnaire", "CommPlan", {**good, "trust_1": 1})
    store.close()
    rows = read_answers(tmp_path / "study.sqlite")
    assert rows == [
        {"participant": "P01", "form": "questionnaire", "condition": "CommPlan", "answers": good}
    ]
    scores, items = scale_scores(q, rows)
    # reverse items scored 8 - 4 = 4: every scale 4
    assert scores.drop(columns=["participant", "condition"]).to_numpy().tolist() == [[4.0] * 4]
    low = {**good, "fluency_4": 1}  # "felt awkward": strongly disagree = fluent
    scores, _ = scale_scores(q, [{**rows[0], "answers": low}])
    assert scores["fluency"].iloc[0] == pytest.approx((4 + 4 + 4 + 7) / 4)


def test_a_late_decision_is_dropped_and_counted():
    """The planner process with the placeholder greedy robot (it decides at once): within the
    deadline its decisions are used; with a deadline no reply can meet, every step falls back to
    the default action and is counted."""
    from commplan_study.domains.kitchen import models
    from commplan_study.web.planner_process import PlannerProcess
    from planner.kitchen.policies import Observation

    proto = parse_protocol(live_text(conditions=["greedy"]).encode())
    task = models.default_task(task_params(proto))  # the protocol's arm, as the process's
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


def test_a_planner_whose_session_was_killed_ends_quietly(task):
    """The session killed (SIGKILL) while its planner process plans: the decision it sends back
    finds the pipe broken, and the process ends without a traceback on the lab's terminal."""
    import signal

    from commplan_study.web.planner_process import _serve
    from planner.kitchen.policies import Observation

    class PipeOfADeadSession:
        def __init__(self):
            obs = Observation(step=0, state=task.start, comm_state=0)
            self.inbox = [
                ("reset", "greedy", obs, np.random.default_rng(0)),
                ("act", 0, obs, time.monotonic() + 60),
            ]
            self.sent = []

        def recv(self):
            if not self.inbox:
                raise EOFError
            return self.inbox.pop(0)

        def poll(self, timeout=0):
            return bool(self.inbox)

        def send(self, msg):
            if msg[0] == "decision":
                raise BrokenPipeError(32, "Broken pipe")
            self.sent.append(msg)

    proto = parse_protocol(live_text(conditions=["greedy"]).encode())
    pipe = PipeOfADeadSession()
    previous = signal.getsignal(signal.SIGINT)
    try:
        _serve(pipe, proto.raw, "live.toml", ["greedy"])  # returns: no exception escapes
    finally:
        signal.signal(signal.SIGINT, previous)  # _serve ignores Ctrl-C, as its process should
    assert pipe.sent == [("ready", None)] and pipe.inbox == []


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


def test_a_participant_who_waits_is_told_to_step_back_and_the_arm_retreats(tmp_path):
    """Issue 43, item 1: she stands beside the arm's target and waits (a polite participant;
    the greedy robot goes for the L3 cup). After `hold_warn_steps` held steps her page is told
    to step back and the experimenter's status alerts; after `hold_retreat_steps` the arm
    retreats home and the trial goes on. The log has the warning and the retreat as events, the
    retreat steps as `retreat`, the summary's `timing.holds` counts them, and `start` says how
    long after the countdown the first step came (the first-trial freeze: 2.8 s, 0.04 s now)."""
    study = tmp_path / "S"
    text = live_text(conditions=["greedy"], max_steps=60)
    f = tmp_path / "wait.toml"
    f.write_text(text + "hold_warn_steps = 3\nhold_retreat_steps = 8\n")
    s = SessionProcess(f, study, env=env())
    try:
        p_url, ws, ex = start_first_trial(s)
        recv_until(ws, lambda m: m["type"] == "state")  # the trial runs (its reset clears keys)
        ws.send(json.dumps({"type": "key", "key": "work", "down": True}))  # the pantry first
        recv_until(
            ws,
            lambda m: (
                m["type"] == "state"
                and m["kitchen"]["human_stage"] == "have-ingredients"
                and m["work"] is None  # collected: Space held for [live] collect_steps
            ),
        )
        ws.send(json.dumps({"type": "key", "key": "work", "down": False}))
        for key in ("up", "left", "up"):  # to (1, 2), beside the arm at the L3 cup; then waits
            recv_until(ws, lambda m: m["type"] == "state")
            ws.send(json.dumps({"type": "key", "key": key, "down": True}))
            ws.send(json.dumps({"type": "key", "key": key, "down": False}))
        states = []
        while True:
            m = recv_until(ws, lambda m: m["type"] in ("state", "phase"))
            if m["type"] == "phase" and m["phase"] != "trial":
                break
            if m["type"] == "state":
                states.append(m)
            if (
                m["type"] == "state"
                and m["hold"]["warn"]
                and not ex.status.get("hold", {}).get("warned")
            ):
                ex.wait_until(lambda x: x.status["hold"]["warned"], timeout=5)
        warned = [m for m in states if m["hold"]["warn"]]
        assert warned and warned[0]["hold"]["steps"] == 3 and warned[0]["safety_stop"]
        assert any(m["hold"]["retreating"] for m in states)
        held = [m["hold"]["steps"] for m in states]
        assert max(held) == 8  # never longer than the limit
        ex.wait_until(lambda x: x.status["hold"]["retreats"] >= 1, timeout=10)
    finally:
        s.kill()
    log = read_trial(next((study / "logs" / "P01").glob("01-*.mcap")))
    kinds = [e["kind"] for e in log.events]
    assert kinds[0] == "start" and 0 <= log.events[0]["delay_s"] < 0.5, log.events
    assert kinds.index("hold_warning") < kinds.index("retreat")
    warning = log.events[kinds.index("hold_warning")]
    assert warning["held_steps"] == 3
    assert log.events[kinds.index("retreat")]["held_steps"] == 8
    back = [r for r in log.records if r.get("retreat")]
    assert back and all(r["robot"]["activity"] == "retreating" for r in back)
    assert not any(r["collision"] for r in log.records)
    holds = log.summary["timing"]["holds"]
    assert holds["retreats"] >= 1 and holds["warnings"] >= 1 and holds["longest_steps"] == 8
    assert log.summary["timing"]["start_delay_s"] == log.events[0]["delay_s"]


def test_an_abort_is_said_as_one_and_recorded_and_a_note_is_noted_when_stored(tmp_path):
    """Issue 43, item 6: after Abort her page is told the round was stopped (the wait phase says
    `aborted`: not "Round finished - well done!"), the manifest keeps the abort (table
    `aborts`, which deviations.md lists), and an annotation is acknowledged only once stored."""
    from commplan_study.runner.deviations import history
    from commplan_study.runner.manifest import read_aborts

    study = tmp_path / "S"
    s = SessionProcess(write_live(tmp_path, conditions=["greedy"], max_steps=200), study, env=env())
    try:
        p_url, ws, ex = start_first_trial(s)
        recv_until(ws, lambda m: m["type"] == "state" and m["step"] >= 4)
        ex.command("annotate", text="she paused to ask", id=7)
        ex.wait_until(lambda x: True, timeout=0.1)
        ex.command("abort")
        recv_until(ws, lambda m: m.get("type") == "aborted")
        wait = recv_until(ws, lambda m: m.get("phase") == "wait")
        assert wait["aborted"] is True and wait["round"] == 1
    finally:
        s.kill()
    aborts = read_aborts(study / "study.sqlite")
    assert len(aborts) == 1 and aborts[0]["participant"] == "P01" and aborts[0]["position"] == 1
    assert aborts[0]["attempt"] == 1 and aborts[0]["step"] >= 4
    assert aborts[0]["partial_log"].startswith("logs/P01/.partial/01-")
    lines = history(study)
    assert any(line.startswith("- aborted by the experimenter: trial P01 #1") for line in lines)


def test_the_experimenter_is_told_a_note_was_stored():
    """The server answers an annotation with `noted` (its text and the page's id) once it is
    in the manifest; the page says "noted" only then (a note sent to a dead server was shown
    as noted)."""
    from commplan_study.web.session import BrowserSession

    calls = []

    class Store:
        def annotate(self, *args):
            calls.append(args)

    class Fake:
        phase = None
        pid = "P01"
        _store = Store()
        live = None

    reply = BrowserSession._on_command(Fake(), {"command": "annotate", "text": " hi ", "id": 3})
    assert reply == {"type": "noted", "text": "hi", "id": 3} and calls == [
        ("P01", None, None, "hi")
    ]
    assert BrowserSession._on_command(Fake(), {"command": "annotate", "text": "  "}) is None


@pytest.mark.slow
def test_a_waiting_participant_in_chromium_is_told_to_step_back(tmp_path):
    """Her page and the experimenter's, as people see them: she collects at the pantry, steps
    beside the arm at the L3 cup and waits; her page's safety note turns into "Please move your
    hand away from the robot arm", the experimenter's Now card shows the alert, then the arm
    retreats ("moving back out of your way"). COMMPLAN_SCREENSHOTS=DIR keeps both pages' PNGs."""
    _need_browser()
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    study = tmp_path / "S"
    f = tmp_path / "wait.toml"
    f.write_text(
        live_text(conditions=["greedy"], max_steps=80)
        + "hold_warn_steps = 5\nhold_retreat_steps = 20\n"
    )
    s = SessionProcess(f, study, env=env())
    keep = os.environ.get("COMMPLAN_SCREENSHOTS")
    d = e = None
    try:
        p_url, e_url = s.urls()
        d, e = chromium(), chromium()
        d.get(p_url)
        e.get(e_url)
        consents(d)
        wait_js(e, "!document.getElementById('start').disabled", timeout=300, what="Start")
        e.find_element(By.ID, "start").click()
        shown(d, "trial")
        wait_js(d, "state && state.step >= 1", timeout=20)
        ActionChains(d).key_down(Keys.SPACE).perform()  # collect at the pantry
        wait_js(d, "state && state.kitchen.human_stage === 'have-ingredients' && !state.work")
        ActionChains(d).key_up(Keys.SPACE).perform()
        for key in (Keys.ARROW_UP, Keys.ARROW_LEFT, Keys.ARROW_UP):  # beside the L3 cup
            step = d.execute_script("return state.step")
            ActionChains(d).send_keys(key).perform()
            wait_js(d, f"state.step >= {step + 2}", timeout=10)
        wait_js(d, "state.hold && state.hold.warn", timeout=30, what="her page warned")
        note = d.find_element(By.ID, "safety")
        assert note.is_displayed() and "Please move your hand away from the robot arm" in note.text
        assert "urgent" in note.get_attribute("class")
        wait_js(e, "!document.getElementById('hold-alert').hidden", timeout=10, what="alert")
        alert = e.find_element(By.ID, "hold-alert").text
        assert "her page asks her to move her hand away" in alert, alert
        if keep:
            Path(keep).mkdir(parents=True, exist_ok=True)
            d.save_screenshot(str(Path(keep) / "hold-participant.png"))
            e.save_screenshot(str(Path(keep) / "hold-experimenter.png"))
        wait_js(d, "state.hold.retreating", timeout=30, what="the arm retreats")
        assert "moving back out of your way" in d.find_element(By.ID, "safety").text
        if keep:
            d.save_screenshot(str(Path(keep) / "hold-retreat-participant.png"))
    finally:
        close(s, d, e)
