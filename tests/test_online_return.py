"""The return path of an online study (issue 43, item 3): a participant who quits (her page's
"Quit the study", or a return on the panel that the experimenter records) is sent the
protocol's return link, her return is recorded in the manifest with the slot her order of
conditions goes to, her place is free for the next arrival, who is given that slot first; her
finished trials and forms are kept, nothing of hers is resumed after a restart, and her panel
id coming back is told she has left."""

from __future__ import annotations

import http.server
import sqlite3
import threading
import time
import urllib.request

import pytest


from browser import Experimenter, ServeProcess, chromium, free_port
from test_live import _need_browser, consents, env, live_text, shown, wait_js
from test_online import arrive, sessions

pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")
IDS = "PROLIFIC_PID=60aa00000000000000000001&STUDY_ID=s1&SESSION_ID=x1"


class _PanelStandIn(http.server.BaseHTTPRequestHandler):
    """The panel's return page on loopback: records what her browser asked for."""

    hits: list[str] = []

    def do_GET(self):  # noqa: N802 - http.server's name
        type(self).hits.append(self.path)
        body = b"<!doctype html><title>panel</title><p>Return recorded."
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def returns(study) -> dict:
    with sqlite3.connect(f"file:{study / 'study.sqlite'}?mode=ro", uri=True) as c:
        return {
            p: (how, by)
            for p, how, by in c.execute("SELECT participant, how, replaced_by FROM returns")
        }


def test_she_quits_on_her_page_and_her_place_and_order_go_to_the_next_arrival(tmp_path):
    _need_browser()
    from selenium.webdriver.common.by import By

    panel = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _PanelStandIn)
    threading.Thread(target=panel.serve_forever, daemon=True).start()
    back = f"http://127.0.0.1:{panel.server_port}/submissions/complete?cc=RET42"
    proto = tmp_path / "online.toml"
    # two conditions: Williams rows 2, so P01's order is P03's and P05's (P05: beyond the plan)
    proto.write_text(
        live_text(conditions=["greedy", "Hand-crafted"], participants=4, max_steps=600)
        + f'return_url = "{back}"\n'
    )
    study, port = tmp_path / "S", free_port()
    s = ServeProcess(proto, study, port=port, capacity=1, env=env())
    d = None
    try:
        join, ex_url = s.urls()
        d = chromium()
        d.get(f"{join}&{IDS}")  # she follows the panel's link
        consents(d)
        assert d.find_element(By.ID, "quit").is_displayed()  # in her page's header throughout
        (row,) = sessions(ex_url)["sessions"]
        base = join.split("/join?")[0]
        ex = Experimenter(f"{base}/{row['experimenter_page']}")
        ex.wait_until(lambda x: x.status.get("planner_ready"), timeout=240)
        ex.command("start")
        wait_js(d, "state && state.step >= 5", timeout=60, what="her trial running")

        # she has had enough: Quit the study, and she confirms
        d.find_element(By.ID, "quit").click()
        d.switch_to.alert.accept()
        shown(d, "returned", timeout=30)
        assert "You have left the study" in d.find_element(By.ID, "returned").text
        assert d.find_element(By.ID, "return-link").get_attribute("href") == back
        t_end = time.monotonic() + 30
        while not _PanelStandIn.hits and time.monotonic() < t_end:
            time.sleep(0.1)
        # sent back to the panel (her browser may ask the panel's page for its icon too)
        assert _PanelStandIn.hits[0] == "/submissions/complete?cc=RET42"
        s.wait_for(r"P01 quit the study \(page\); her slot is kept with her finished trials, "
                   r"her order of conditions goes to P05, the next to arrive")  # fmt: skip
        s.wait_for(r"P01: trial 1 stopped after \d+ steps: she quit")
        assert returns(study) == {"P01": ("page", "P05")}

        # her place is free (capacity 1), and the next to arrive gets her order: P05, not P02
        t_end = time.monotonic() + 30
        while sessions(ex_url)["running"] and time.monotonic() < t_end:
            time.sleep(0.2)
        status, headers, _ = arrive(join)
        assert status == 303
        assert sessions(ex_url)["assigned"] == ["P01", "P05"]
        # her panel id again: she is told she has left, no slot, no session
        status, _, body = arrive(f"{join}&{IDS}")
        assert status == 410 and "You have left this study" in body

        # P05 returned on the panel; the experimenter says so on the study's page
        url = ex_url.replace("/experimenter?", "/return?") + "&participant=P05"
        req = urllib.request.Request(url, method="POST", data=b"")
        with urllib.request.urlopen(req, timeout=30) as r:
            assert r.status == 200 and "Study" in r.read().decode()  # back on the study page
        s.wait_for(r"P05 quit the study \(panel\)")
        assert returns(study) == {"P01": ("page", "P05"), "P05": ("panel", "P07")}
        s.kill()  # SIGKILL: then the same command
    finally:
        if d is not None:
            d.quit()
        s.kill()
        panel.shutdown()

    with sqlite3.connect(f"file:{study / 'study.sqlite'}?mode=ro", uri=True) as c:
        trial = c.execute(
            "SELECT status, error FROM trials WHERE participant='P01' AND position=1"
        ).fetchone()
        forms = {f for (f,) in c.execute("SELECT form FROM answers WHERE participant='P01'")}
        planned = c.execute("SELECT value FROM study WHERE key='participants'").fetchone()[0]
    assert trial == ("failed", "she quit the study")
    assert forms == {"consent", "demographics"}  # kept
    assert planned == "7"  # P05 and P07 beyond the plan of 4 (P06 a free slot between)
    assert list((study / "logs" / "P01" / ".partial").glob("01-*.mcap"))  # her partial log kept
    from commplan_study.runner.integrity import status

    st = status(study)
    assert st["participants"]["P01"] == {
        "done": 0,
        "running": 0,
        "interrupted": 0,
        "failed": 0,
        "to_do": 0,
        "withdrawn": 2,
    }
    s = ServeProcess(proto, study, port=port, capacity=1, env=env())
    try:
        s.urls()
        s.wait_for(r"at most 1 sessions at once")
        time.sleep(2)
        assert "P01 had a slot" not in s.stderr() and "P05 had a slot" not in s.stderr()
        assert sessions(ex_url)["running"] == []  # nobody who quit is resumed
        status, _, body = arrive(f"{join}&{IDS}")
        assert status == 410
    finally:
        s.kill()


def test_a_lab_session_she_quits_is_recorded_and_ends(tmp_path):
    """`session --human browser`: her Quit (what her page sends once she confirms) during the
    demographic form: recorded (no slot to give on: a lab session plans none), her page told she
    has left (no return link: the protocol has none), the experimenter's status says so, and
    the session ends by itself (exit 0), her trials withdrawn."""
    import json

    from browser import SessionProcess
    from commplan_study.runner.integrity import status
    from test_live import answer_forms, participant_socket, recv_until, write_live

    proto = write_live(tmp_path, conditions=["greedy"], participants=2)
    study = tmp_path / "S"
    s = SessionProcess(proto, study, env=env())
    try:
        p_url, e_url = s.urls()
        ws = participant_socket(p_url)
        answer_forms(ws, "consent")
        recv_until(ws, lambda m: m.get("phase") == "demographics")
        ex = Experimenter(e_url)
        ws.send(json.dumps({"type": "quit"}))
        left = recv_until(ws, lambda m: m.get("phase") == "returned", timeout=30)
        assert left["return_url"] is None
        ex.wait_until(lambda x: x.status.get("returned") == "page", timeout=30)
        code, out = s.finish(timeout=60)
        assert code == 0, s.stderr()
        assert "P01: she quit the study (her page): her finished trials and forms are kept" in (
            s.stderr()
        )
    finally:
        s.kill()
    assert returns(study) == {"P01": ("page", None)}
    st = status(study)
    assert st["participants"]["P01"]["withdrawn"] == 1 and st["participants"]["P01"]["to_do"] == 0
