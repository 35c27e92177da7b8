"""Movers' messages, s_RC, Eq. 1 and the legality rule (planner.movers.comm)."""

import math

import numpy as np
import pytest

from planner.communication import eq1
from planner.movers import comm
from planner.movers.comm import ASK, COMMANDS, INFORMS, NO_MESSAGE, CommModel, CommParams
from planner.movers.task import CARRIED, HOLD, ON_TRUCK, STAY, MoversTask


@pytest.fixture(scope="module")
def cm():
    return CommModel(CommParams(rho_a=1.0, rho_b=15.0, h_rc_s=3.0), timestep_s=0.3)


def test_eq1_against_the_formula(cm):
    # by hand: at t_RC = 0 the cost is -rho_a * rho_b, at 1.5 s -rho_a * sqrt(rho_b), from h_RC -rho_a
    assert eq1(0.0, 1.0, 15.0, 3.0) == pytest.approx(-15.0)
    assert eq1(1.5, 1.0, 15.0, 3.0) == pytest.approx(-math.sqrt(15.0))
    assert eq1(3.0, 1.0, 15.0, 3.0) == pytest.approx(-1.0)
    assert eq1(10.0, 2.0, 15.0, 3.0) == pytest.approx(-2.0)
    # the first message of a trial, and one a step after another
    assert cm.cost(cm.initial, ASK) == pytest.approx(-1.0)
    s1, _ = cm.step(cm.initial, ASK, -1)
    assert cm.cost(s1, COMMANDS[0]) == pytest.approx(-(15.0 ** (1 - 0.3 / 3.0)))
    assert cm.cost(s1, NO_MESSAGE) == 0.0


def test_s_rc_round_trips_and_counts_time(cm):
    for last in range(-1, comm.N_MESSAGES):
        for t in (0, 3, cm.t_cap):
            for intent in range(comm.N_INTENTS):
                s = cm.encode(last, t, intent, 2)
                assert tuple(int(v) for v in cm.decode(s)) == (last, t, intent, 2)
    s, _ = cm.step(cm.initial, INFORMS[1], -1)
    assert cm.describe(s)["committed_intent"] == "box-2" and cm.in_interruption_interval(s)
    for _ in range(cm.t_cap):
        s, _ = cm.step(s, NO_MESSAGE, -1)
    assert not cm.in_interruption_interval(s) and cm.describe(s)["committed_intent"] == "box-2"
    # she hears a message on the step it is said: t = 0 there, never in a stored s_RC
    heard = cm.apply_message(s, COMMANDS[2])
    assert cm.decode(heard)[1] == 0 and cm.describe(heard)["pending_command"] == "box-3"
    stored = np.array([cm.decode(cm.step(s, m, -1)[0])[1] for m in range(-1, comm.N_MESSAGES)])
    assert (stored >= 1).all()


def test_commitment_and_pending_are_settled_by_a_lift(cm):
    s, _ = cm.step(cm.initial, INFORMS[0], -1)
    kept, bonus = cm.step(s, NO_MESSAGE, 0)
    assert bonus == 0.5 and cm.describe(kept)["committed_intent"] is None
    broken, penalty = cm.step(s, NO_MESSAGE, 2)
    assert penalty == -5.0 and cm.describe(broken)["committed_intent"] is None
    s, _ = cm.step(cm.initial, COMMANDS[1], -1)
    assert cm.describe(s)["pending_command"] == "box-2"
    s2, r = cm.step(s, NO_MESSAGE, 1)
    assert cm.describe(s2)["pending_command"] is None and r == 0.0
    # a command said on the step of a lift stays pending
    s3, _ = cm.step(cm.initial, COMMANDS[1], 0)
    assert cm.describe(s3)["pending_command"] == "box-2"


def test_legality_of_messages():
    task = MoversTask.build()
    legal = comm.message_legality(task)
    st = task.box_status
    for k in range(3):
        assert not legal[st[:, k] == ON_TRUCK][:, INFORMS[k]].any()
        assert not legal[st[:, k] == CARRIED][:, COMMANDS[k]].any()
    assert not legal[task.carrying][:, ASK].any()
    assert not legal[task.done].any()
    assert legal[task.start].all()
    # after box 1 is on the truck nothing may be said of it, the others still may
    s = task.start
    for a_h, a_r in zip("LLUUUSSHRRRDDDH", "ULULLLUHRRRDDDH"):
        code = {"S": STAY, "U": 1, "D": 2, "L": 3, "R": 4, "H": HOLD}
        s = int(task.next_state[s, code[a_h], code[a_r], 0])
    assert st[s, 0] == ON_TRUCK
    assert not legal[s, INFORMS[0]] and not legal[s, COMMANDS[0]] and legal[s, INFORMS[1]]


def test_speech_and_texts():
    assert comm.MESSAGE_TEXT[COMMANDS[0]] == "Let's take box 1."
    assert comm.speech_steps(ASK, 0.3) == math.ceil(6 / 2.5 / 0.3)  # six words
    assert comm.utterance_text(3) == "I'm taking it to the truck."
    assert int(comm.utterance_slot(comm.NO_UTTERANCE)) == 4
    with pytest.raises(ValueError):
        CommParams(rho_b=0.5)
