"""Movers with a person at a browser page (issue 44): her keys as the MMDP's actions, her
page's config and state, and a whole trial played in chromium as a person plays it."""

from __future__ import annotations

import os
import shutil
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest

from commplan_study.design.protocol import load_protocol
from commplan_study.humans.channel import Channel, TrialAborted
from commplan_study.log import read_trial
from commplan_study.web.session import check_live_protocol
from planner.movers.task import ACTIONS, SUBGOALS
from tests.browser import SessionProcess, chromium
from tests.test_live import _need_browser, close, consents, env, manifest_rows, shown, wait_js

pytestmark = pytest.mark.filterwarnings("ignore:connect\\(\\) must be used as a context manager")


@pytest.fixture(scope="module")
def protocol():
    return load_protocol("movers-live")


def _mover(protocol):
    task = protocol.domain.task(protocol)
    ch = Channel()
    ch.notify(connected=True)
    h = protocol.domain.live_human(task, ch, protocol.settings.live)
    h.reset(np.random.default_rng(0))
    return task, ch, h


def test_movers_live_is_movers_with_the_wall_clock_budget(protocol):
    movers = load_protocol("movers")
    assert protocol.settings.planner.budget.time_s == 0.3
    assert protocol.settings.planner.budget.trials is None
    assert protocol.settings.task == movers.settings.task
    assert protocol.study.conditions == movers.study.conditions
    check_live_protocol(protocol)  # a live protocol: not refused


def test_her_keys_are_the_movers_actions_and_a_held_hold_counts_once(protocol):
    """Arrows move her; the hold key (Space/H: `work`) is `hold` on the step it was pressed and
    not again while held (hold is also unhold: a held key must not drop the box it lifted);
    no key is `stay`; 1-4 are her subgoals."""
    task, ch, h = _mover(protocol)
    s = task.start
    assert ACTIONS[h.act(s, 0, -1)[0]] == "stay"
    ch.key("left", True)
    assert ACTIONS[h.act(s, 0, -1)[0]] == "left"
    assert ACTIONS[h.act(s, 0, -1)[0]] == "left"  # held: every step
    ch.key("left", False)
    assert ACTIONS[h.act(s, 0, -1)[0]] == "stay"
    ch.key("work", True)
    assert ACTIONS[h.act(s, 0, -1)[0]] == "hold"
    assert ACTIONS[h.act(s, 0, -1)[0]] == "stay"  # still held down: not a second hold
    ch.key("work", False)
    ch.key("work", True)
    ch.key("work", False)  # a tap between two steps
    ch.say(3)
    a, u = h.act(s, 0, -1)
    assert ACTIONS[a] == "hold" and SUBGOALS[u] == "truck"
    assert h.due(s) is None and h.work is None and h.true_subgoal() is None
    ch.notify(abort=True)
    with pytest.raises(TrialAborted):
        h.act(s, 0, -1)


def test_her_page_is_told_the_map_and_each_state(protocol):
    d = protocol.domain
    task = d.task(protocol)
    config = d.live_config(protocol)
    assert config["grid"] == [7, 7] and config["truck"] == [3, 3]
    assert len(config["walls"]) == 11 and config["boxes"] == [[0, 0], [2, 6], [6, 6]]
    assert config["messages"]["ask-which-box"] == "Which box are you going for?"
    assert config["messages"]["command-box-2"] == "Let's take box 2."
    assert config["messages"]["inform-box-3"] == "I'm going for box 3."
    st = d.live_state(task, task.start, "inform-box-1")
    assert st["movers"]["human_cell"] == [2, 3] and st["movers"]["robot_cell"] == [4, 3]
    assert st["movers"]["boxes"] == ["at-place"] * 3
    assert st["message_text"] == "I'm going for box 1." and st["message_note"] is None
    assert d.live_state(task, task.start, None)["message_text"] is None
    assert (d.live_scene, d.live_answers) == (("commplan_study.domains.movers", "movers.js"), 4)
    kitchen = load_protocol("hri2020-live").domain
    assert (kitchen.live_scene, kitchen.live_answers) == (
        ("commplan_study.web", "static/kitchen.js"),
        5,
    )


# --- a trial in chromium, as a person plays it -------------------------------------------------

MOVES = {(0, -1): "ARROW_UP", (0, 1): "ARROW_DOWN", (-1, 0): "ARROW_LEFT", (1, 0): "ARROW_RIGHT"}


def _first_step(config, start, goal, carrying, boxes) -> tuple[int, int] | None:
    """Her first move on a shortest path from `start` to `goal` on the page's map: walls and the
    grid's edge stop her; empty-handed she may not enter the truck, carrying a box still at its
    place blocks her (the task's rules, `planner.movers.task`)."""
    nx, ny = config["grid"]
    walls = {tuple(w) for w in config["walls"]}
    blocked = set(walls)
    if not carrying:
        blocked.add(tuple(config["truck"]))
    else:
        blocked |= {tuple(b) for b, st in zip(config["boxes"], boxes) if st == "at-place"}
    seen, q = {tuple(start): None}, deque([tuple(start)])
    while q:
        c = q.popleft()
        if c == tuple(goal):
            while seen[c] is not None and seen[c] != tuple(start):
                c = seen[c]
            return (c[0] - start[0], c[1] - start[1])
        for dx, dy in MOVES:
            n = (c[0] + dx, c[1] + dy)
            if 0 <= n[0] < nx and 0 <= n[1] < ny and n not in blocked and n not in seen:
                seen[n] = c
                q.append(n)
    return None


def _play(d, config, until, shots):
    """A scripted mover at the page: she goes for the nearest box still at its place, waits on it
    for the robot and presses Space when both stand on it, carries it to the truck (arrows) and
    presses Space there; when the robot asks "which box?" she presses its digit (4: the truck).
    `shots(state)` is called each turn (the screenshot's moment)."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    def key(k, hold):
        ActionChains(d).key_down(k).perform()
        time.sleep(hold)
        ActionChains(d).key_up(k).perform()

    answered, last_hold = set(), -10
    while not until():
        st = d.execute_script("return phase && phase.phase === 'trial' ? state : null")
        if st is None:
            time.sleep(0.05)
            continue
        shots(st)
        m = st["movers"]
        me, robot, boxes = m["human_cell"], m["robot_cell"], m["boxes"]
        carrying = "carried" in boxes
        if carrying:
            goal, target = config["truck"], 4
        else:
            left = [b for b, s in zip(config["boxes"], boxes) if s == "at-place"]
            if not left:
                time.sleep(0.05)
                continue
            goal = min(left, key=lambda b: abs(b[0] - me[0]) + abs(b[1] - me[1]))
            target = config["boxes"].index(goal) + 1
        banner = d.find_element(By.ID, "banner")
        if (
            banner.is_displayed()
            and banner.get_attribute("data-message") == "ask-which-box"
            and st["step"] not in answered
        ):
            answered.add(st["step"])
            key(str(target), 0.05)
            continue
        if me == goal:
            # on her box: hold once the robot stands on it too; at the truck: hold to load
            if (carrying or robot == me) and st["step"] > last_hold + 1:
                last_hold = st["step"]
                key(Keys.SPACE, 0.05)
            time.sleep(0.15)
            continue
        step = _first_step(config, me, goal, carrying, boxes)
        if step is None:
            time.sleep(0.1)
            continue
        key(getattr(Keys, MOVES[step]), 0.25)


@pytest.mark.slow
def test_a_movers_trial_in_chromium_played_with_the_keys(tmp_path):
    """A Movers session as a person has it: the tokened address in chromium, the consent (in
    Movers' words) and demographics, the experimenter's Start, then the CommPlan trial played
    with the arrow keys, Space and the number keys until it ends (all boxes on the truck, or its
    120 steps). Then the trial's log: her moves and holds as pressed, a box lifted by both, her
    source `live`. The page mid-trial is saved as movers-live.png (COMMPLAN_SCREENSHOTS=DIR
    keeps it there: the README's docs/movers-live.png)."""
    _need_browser()
    from selenium.webdriver.common.by import By

    f = tmp_path / "movers.toml"
    f.write_text(
        'extends = "movers-live"\n\n[study]\nconditions = ["CommPlan"]\ntraining = false\n'
        "repetitions = 1\nparticipants = 1\nmax_steps = 120\n\n[live]\nspeech = false\n"
    )
    study = tmp_path / "S"
    s = SessionProcess(f, study, env=env())
    d = e = None
    png = tmp_path / "movers-live.png"
    try:
        p_url, e_url = s.urls()
        d, e = chromium(), chromium()
        d.get(p_url)
        e.get(e_url)
        shown(d, "consent")
        assert d.title == "Moving boxes with a robot"
        intro = d.find_element(By.ID, "intro").text
        assert "three heavy boxes" in intro and "sandwich" not in intro
        consents(d)
        assert "Space or H hold" in d.find_element(By.ID, "wait-keys").text
        wait_js(e, "!document.getElementById('start').disabled", timeout=300, what="Start")
        e.find_element(By.ID, "start").click()
        shown(d, "trial")
        config = d.execute_script("return config")
        assert config["truck"] == [3, 3]
        # the experimenter's page draws the same scene, Movers' (served from its folder)
        assert e.execute_script("return typeof drawMovers === 'function' && SCENE.answers") == 4
        wait_js(d, "state && state.step >= 1", timeout=30)

        taken = {}

        def shots(st):
            # the moment that shows most: the two carrying a box, the robot's words on screen
            banner = d.execute_script("return !document.getElementById('banner').hidden")
            carrying = "carried" in st["movers"]["boxes"]
            score = 2 * carrying + banner + (st["step"] >= 5)
            if score > taken.get("score", -1):
                taken["score"] = score
                d.save_screenshot(str(png))

        def ended():
            return bool(
                d.execute_script(
                    "return phase && ['wait', 'done', 'questionnaire'].includes(phase.phase)"
                )
            )

        _play(d, config, ended, shots)
        assert png.is_file()
        e.save_screenshot(str(tmp_path / "movers-experimenter.png"))  # its board, at the end
        # the trial is done and logged: the next phase is the questionnaire
        wait_js(d, "phase && phase.phase === 'questionnaire'", timeout=30)
    finally:
        close(s, d, e)
    rows = manifest_rows(study)
    assert [r["status"] for r in rows] == ["completed"]
    log = read_trial(study / rows[0]["log_path"])
    recs = log.records
    assert log.metadata["human"]["source"] == "live"
    assert 1 <= len(recs) <= 120
    actions = [r["human"]["action"] for r in recs]
    assert {"hold"} <= set(actions) and len({"up", "down", "left", "right"} & set(actions)) >= 2
    assert any("carried" in r["state"]["boxes"] for r in recs), "no box was lifted by both"
    end = recs[-1]
    assert end["terminated"] or end["truncated"]
    keep = os.environ.get("COMMPLAN_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(png, Path(keep) / "movers-live.png")


@pytest.mark.parametrize(("answers", "heard"), [(4, [0, 1, 2, 3, None]), (5, [0, 1, 2, 3, 4])])
def test_the_server_takes_only_the_domains_answers(answers, heard):
    """Her page's "say" digit k is her utterance k - 1, for k = 1..the domain's answers (Movers
    4, the kitchen 5); another digit is dropped, not passed to the trial as a subgoal it lacks."""
    import asyncio

    from commplan_study.web.server import LiveServer
    from planner.communication import NO_UTTERANCE

    ch = Channel()
    srv = LiveServer(
        ch, ("p", "e"), on_form=None, on_command=None, status=dict, on_quit=lambda: None
    )
    srv.answers = answers
    got = []
    for k in range(1, 6):
        asyncio.run(srv._from_participant({"type": "say", "landmark": k}, asyncio.Queue()))
        u = ch.take_keys()[2]
        got.append(None if u == NO_UTTERANCE else u)
    assert got == heard


def test_the_scene_ships_in_the_domains_folder_as_package_data(protocol):
    """Movers' page script is its own folder's (`Domain.live_scene`), declared as package data,
    and names nothing outside (no CDN)."""
    import fnmatch
    import tomllib
    from importlib import resources

    package, name = protocol.domain.live_scene
    root = Path(__file__).resolve().parents[1]
    data = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    patterns = data["package-data"].get(package, []) + data["package-data"].get("*", [])
    assert any(fnmatch.fnmatch(name, pat) for pat in patterns)  # "*": of every package
    text = resources.files(package).joinpath(name).read_text()
    assert "const SCENE" in text and "drawMovers" in text
    assert "http://" not in text and "https://" not in text


def test_a_movers_study_with_an_effort_budget_is_pointed_to_movers_live():
    from commplan_study.errors import BadInput

    with pytest.raises(
        BadInput,
        match=r"time_s = 0.3 instead of trials \(or use the built-in "
        r"movers-live\)",
    ):
        check_live_protocol(load_protocol("movers"))
