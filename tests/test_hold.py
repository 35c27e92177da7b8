"""The hold limit (issue 43, item 1): a participant who politely waits beside the arm's target
froze a live trial for 691 steps, since the paper's safety stop keeps the arm "static until the
human leaves". With `[live] hold_retreat_steps` the arm retreats home after that many held steps;
without it (every protocol but hri2020-live) the arm is the paper's, step for step."""

from __future__ import annotations

import numpy as np
import pytest

from commplan_study.domains.kitchen import models
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.errors import BadInput
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.domains.kitchen.trial import KitchenEnv
from commplan_study.trial.loop import run_trial, trial_metadata
from commplan_study.web.session import HoldCount
from planner.kitchen import comm
from planner.kitchen.policies import Decision
from planner.kitchen.task import GO_CUP, HUMAN_ACTIONS, L1, POUR, TaskParams

TASK = models.default_task(TaskParams())  # one waypoint a step: home, (1, 2), the L1 cup (0, 1)
CM = models.default_comm()
UP, LEFT, WAIT = (HUMAN_ACTIONS.index(a) for a in ("up", "left", "wait"))


class PoliteWaiter:
    """She goes to (1, 1), beside L1, and waits there for as long as the arm is at L1's cup
    (where she wants to cook); once the cup is free she steps onto L1 and stays."""

    source = "simulated"
    can_be_influenced = False

    def reset(self, rng):
        self.t = 0

    def act(self, s, s_rc, message):
        cell = int(TASK.human_cell[s])
        x, y = cell % TASK.nx, cell // TASK.nx
        self.t += 1
        if (x, y) == (2, 0):
            return LEFT, comm.NO_UTTERANCE
        if (x, y) == (1, 0):
            return UP, comm.NO_UTTERANCE
        ee = tuple(int(v) for v in TASK.robot_pos_xy[TASK.robot_pos[s]])
        if (x, y) == (1, 1) and ee != TASK.landmarks["L1"]:
            return LEFT, comm.NO_UTTERANCE  # her station is free: she takes it
        return WAIT, comm.NO_UTTERANCE

    def true_subgoal(self):
        return None

    def describe(self):
        return {"source": "scripted polite waiter"}


class CupL1:
    """A robot that wants the cup at L1: it goes there and pours."""

    name = "cup-L1"

    def reset(self, observation, rng):
        pass

    def act(self, observation):
        at_l1 = TASK.robot_at_landmark(observation.state) == L1
        return Decision(POUR if at_l1 else GO_CUP + L1)

    def skip(self, observation):
        pass

    def update(self, observation):
        pass


def _steps(hold_retreat_steps, max_steps=80):
    env = KitchenEnv(
        TASK, CM, PoliteWaiter(), max_steps=max_steps, hold_retreat_steps=hold_retreat_steps
    )
    policy = CupL1()
    obs, _ = env.reset(0)
    records = []
    for _ in range(max_steps):
        d = policy.act(obs)
        obs, _, term, trunc, info = env.step(d.robot_action, d.message)
        records.append(info["record"])
        if term or trunc:
            break
    return records


def _longest_run(flags) -> int:
    best = run = 0
    for f in flags:
        run = run + 1 if f else 0
        best = max(best, run)
    return best


def test_without_a_hold_limit_a_waiting_person_and_the_arm_wait_for_ever():
    records = _steps(None)
    # the arm reached the L1 cup before her; from her third step she waits beside it
    assert _longest_run(r["safety_stop"] for r in records) == len(records) - 2
    assert not any("retreat" in r for r in records)
    assert records[-1]["truncated"] and records[-1]["state"]["human_cell"] == [1, 1]


def test_the_hold_limit_sends_the_arm_home_and_she_takes_her_station():
    records = _steps(12)
    stops = [r["safety_stop"] for r in records]
    first = stops.index(True)
    # 12 held steps, then two steps back (L1's cup -> (1, 2) -> home), never into her cell
    assert stops[first : first + 12] == [True] * 12
    retreat = [i for i, r in enumerate(records) if r.get("retreat")]
    assert retreat[:2] == [first + 12, first + 13]
    for i in retreat:
        r = records[i]
        assert r["robot"]["activity"] == "retreating" and not r["safety_stop"]
        assert not r["collision"]
        s2 = r["next_state"]
        ee = tuple(int(v) for v in TASK.robot_pos_xy[TASK.robot_pos[s2]])
        hand = int(TASK.human_cell[s2])
        assert ee != (hand % TASK.nx, hand // TASK.nx)
    home = records[retreat[1]]["next_state"]
    assert TASK.robot_pos[home] == 0
    # she steps onto L1 as soon as its cup is free: while the arm goes home
    back = records[retreat[1]]
    assert back["human"]["action"] == "left" and TASK.human_cell[home] == TASK.landmark_cell["L1"]
    assert not any(r["collision"] for r in records)
    # the arm at home with her at L1 can come one waypoint: the next hold is short of the limit
    # or ends in another retreat; never longer than the limit
    assert _longest_run(stops) <= 12


def test_a_retreat_never_moves_into_her_hand(task=TASK):
    """Every state with the arm on a path: the retreated state, where there is one, has the arm
    one position nearer home, and the rest of the state as it was."""
    from commplan_study.domains.kitchen.trial import retreated

    rng = np.random.default_rng(43)
    for s in rng.choice(TASK.n_states, 3000, replace=False):
        s = int(s)
        back = retreated(TASK, s, s)
        rpos = int(TASK.robot_pos[s])
        if back is None:
            continue
        assert rpos != 0
        assert int(TASK.robot_pos[back]) in (0, rpos - 1)
        for factor in (TASK.human_cell, TASK.human_progress, TASK.cups_mask, TASK.pitcher):
            assert factor[back] == factor[s]
        ee = tuple(int(v) for v in TASK.robot_pos_xy[TASK.robot_pos[back]])
        hand = int(TASK.human_cell[s])
        assert ee != (hand % TASK.nx, hand // TASK.nx)


def test_the_hold_limit_is_the_protocols_and_off_by_default():
    assert load_protocol("hri2020").settings.live.hold_retreat_steps is None
    live = load_protocol("hri2020-live").settings.live
    assert (live.hold_warn_steps, live.hold_retreat_steps) == (10, 40)
    raw = load_protocol("quick").raw.decode()
    with pytest.raises(BadInput, match="hold_retreat_steps"):
        parse_protocol((raw + "\n[live]\nhold_warn_steps = 10\nhold_retreat_steps = 5\n").encode())
    with pytest.raises(BadInput, match="hold_retreat_steps"):
        KitchenEnv(TASK, CM, PoliteWaiter(), hold_retreat_steps=0)


def test_the_retreat_is_in_the_log_and_the_paper_arm_log_is_unchanged(tmp_path):
    """run_trial passes the limit on; a retreat step's record says so and reads back; a trial
    without the limit writes no `retreat` key at all (a simulated log is what it was)."""
    for limit in (None, 12):
        human = PoliteWaiter()
        path = tmp_path / f"{limit}.mcap"
        meta = trial_metadata(condition="cup-L1", seed=0, task=TASK, comm_model=CM, human=human)
        run_trial(
            TASK,
            CM,
            CupL1(),
            human,
            0,
            writer=TrialLogWriter(path, meta),
            max_steps=60,
            hold_retreat_steps=limit,
        )
        log = read_trial(path)
        n = sum(bool(r.get("retreat")) for r in log.records)
        assert (n == 0) if limit is None else (n >= 2)


def test_her_page_is_told_to_step_back_unless_she_is_working():
    """HoldCount: the warning comes at `hold_warn_steps` held steps while she is not working,
    stays through a retreat, and ends with the hold; the summary counts them."""
    h = HoldCount()
    rec = {"safety_stop": True}
    out = [h.step(rec, working=False, warn_at=3)["warn"] for _ in range(4)]
    assert out == [False, False, True, True]
    assert h.step({"safety_stop": False, "retreat": True}, working=False, warn_at=3)["warn"]
    assert h.steps == 0 and h.n_retreats == 1
    assert not h.step({"safety_stop": False}, working=False, warn_at=3)["warn"]
    working = [h.step(rec, working=True, warn_at=3)["warn"] for _ in range(5)]
    assert working == [False] * 5  # cooking beside the arm: she leaves when it is done
    assert h.summary() == {"warnings": 1, "retreats": 1, "longest_steps": 5}
