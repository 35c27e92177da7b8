"""Communication cost of Eq. (1), s_RC dynamics and the commitment reward."""

import math

import numpy as np
import pytest

from planner.kitchen import comm
from planner.kitchen.comm import (
    ASK,
    COMMAND_L2,
    INFORM_L3,
    INFORM_L6,
    CommModel,
    CommParams,
    message_cost,
)


def test_equation_1_at_zero_half_and_after_the_interruption_interval():
    p = CommParams()  # rho_a = 1, rho_b = 15, h_RC = 3 s
    assert message_cost(0.0, p) == pytest.approx(-15.0)
    assert message_cost(1.5, p) == pytest.approx(-math.sqrt(15.0))  # rho_b ** (1 - 1/2)
    assert message_cost(3.0, p) == pytest.approx(-1.0)
    assert message_cost(10.0, p) == pytest.approx(-1.0)
    t = np.linspace(0, 2.99, 50)
    assert np.all(np.diff(message_cost(t, p)) > 0)  # cost falls monotonically inside the interval


def test_cost_scales_with_rho_a():
    p = CommParams(rho_a=2.0, rho_b=5.0, h_rc_s=2.0)
    assert message_cost(0.0, p) == pytest.approx(-10.0)
    assert message_cost(2.5, p) == pytest.approx(-2.0)


def test_six_messages_of_appendix_d():
    assert len(comm.ROBOT_MESSAGES) == 6
    assert comm.MESSAGE_TEXT[comm.COMMAND_L1] == "Please make the next sandwich at location 1."
    assert comm.MESSAGE_TEXT[ASK] == "Where are you going?"
    assert comm.utterance_text(2) == "I am going to location 3."


def test_comm_state_round_trip_and_cost_of_repeats():
    cm = CommModel()
    s = cm.initial
    assert cm.cost(s, -1) == 0.0 and cm.cost(s, ASK) == -1.0  # first message: outside any interval
    s, _ = cm.step(s, ASK, -1, False)
    assert cm.describe(s)["last_message"] == "ask-where" and cm.in_interruption_interval(s)
    costs = []
    for _ in range(12):
        costs.append(float(cm.cost(s, ASK)))
        s, _ = cm.step(s, -1, -1, False)
    assert costs[0] == pytest.approx(float(message_cost(0.3, cm.params)))
    assert costs[9:] == [-1.0, -1.0, -1.0]  # from t_RC >= 3 s on
    for last in range(-1, 6):
        for t in range(cm.t_cap + 1):
            for intent in range(4):
                for pending in range(3):
                    code = cm.encode(last, t, intent, pending)
                    assert 0 <= code < cm.n_states
                    assert tuple(int(v) for v in cm.decode(code)) == (last, t, intent, pending)


def test_commitment_bonus_and_penalty():
    cm = CommModel()
    s, _ = cm.step(cm.initial, INFORM_L3, -1, False)
    kept, r = cm.step(s, -1, 2, False)  # finished the pour at L3
    assert r == cm.params.commitment_bonus and cm.describe(kept)["committed_intent"] is None
    broken, r = cm.step(s, -1, 0, False)  # finished a pour at L1 instead
    assert r == cm.params.commitment_penalty
    s6, _ = cm.step(cm.initial, INFORM_L6, -1, False)
    _, r = cm.step(s6, -1, 5, False)  # refill done at L6
    assert r == cm.params.commitment_bonus


def test_command_stays_pending_until_the_human_cooks():
    cm = CommModel()
    s, _ = cm.step(cm.initial, COMMAND_L2, -1, False)
    for _ in range(20):  # long after the interruption interval
        s, _ = cm.step(s, -1, -1, False)
    assert cm.describe(s)["pending_command"] == "L2"
    s, _ = cm.step(s, -1, -1, True)
    assert cm.describe(s)["pending_command"] is None


def test_bad_comm_params():
    with pytest.raises(ValueError):
        CommParams(rho_a=0)
