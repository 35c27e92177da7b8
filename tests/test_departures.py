"""The simulated person where she departs from the robot's model, each departure on its own,
and the `mirror` preset that makes her the robot's model."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from commplan_study import models
from commplan_study.design.protocol import load_protocol, with_overrides
from commplan_study.errors import BadInput
from commplan_study.humans.simulated import (
    DEPARTURES,
    MODEL_RESPONSE,
    ParticipantParams,
    SimulatedHuman,
)
from planner.kitchen import comm
from planner.kitchen.task import HUMAN_MOVES, HUMAN_WAIT

TASK, CM = models.default_task(), models.default_comm()


def _human(**kw) -> SimulatedHuman:
    h = SimulatedHuman(TASK, ParticipantParams(**kw), CM)
    h.reset(np.random.default_rng(0))
    return h


def test_speech_takes_its_word_count_at_two_and_a_half_words_a_second():
    # "Please make the next sandwich at location 1." is 8 words: 3.2 s, 11 steps of 0.3 s
    assert comm.speech_steps(comm.COMMAND_L1, 0.3) == 11
    assert comm.speech_steps(comm.ASK, 0.3) == 6  # "Where are you going?": 4 words, 1.6 s
    assert (
        comm.speech_steps(comm.INFORM_L3, 0.3) == 8
    )  # "I am going to location 3.": 6 words, 2.4 s


def test_a_message_slows_her_by_listen_slowdown_while_it_is_spoken():
    h = _human(listen_slowdown=0.3, interrupt_slowdown=0.5)
    paces = []
    for t in range(30):
        msg = comm.INFORM_L3 if t == 0 else comm.NO_MESSAGE
        if msg != comm.NO_MESSAGE:
            h._hear(msg)
        paces.append(h.pace())
        h._speaking_left -= 1
        h._t += 1
    n = comm.speech_steps(comm.INFORM_L3, CM.timestep_s)
    assert paces[:n] == [pytest.approx(0.7)] * n and paces[n:] == [1.0] * (30 - n)


def test_an_interrupting_message_slows_her_further_and_annoyance_builds():
    h = _human(listen_slowdown=0.2, interrupt_slowdown=0.5, annoyance=0.25)
    h_rc = CM.params.h_rc_s / CM.timestep_s  # 10 steps
    h._hear(comm.ASK)
    assert h.pace() == pytest.approx(0.8) and h.compliance(0.9) == pytest.approx(0.9)
    h._t += 3  # within h_RC of the first
    h._hear(comm.INFORM_L4)
    assert h.pace() == pytest.approx(0.8 * 0.5)
    assert h.compliance(0.9) == pytest.approx(0.9 * 0.75)
    h._t += 2
    h._hear(comm.ASK)
    assert h.compliance(0.8) == pytest.approx(0.8 * 0.75**2)
    h._t += int(h_rc) + 1  # past h_RC: listening only, no annoyance
    h._hear(comm.ASK)
    assert h.pace() == pytest.approx(0.8) and h.compliance(1.0) == pytest.approx(0.75**2)


def test_listening_slows_her_walk_by_the_expected_fraction():
    """Over many steps of speech she moves with probability speed * (1 - listen_slowdown)."""
    # a state where she needs ingredients, away from the pantry, the arm at home: she walks
    pantry = TASK.landmark_cell["L5"]
    s = next(
        int(s)
        for s in range(len(TASK.human_cell))
        if TASK.human_cell[s] != pantry
        and TASK.stage(s) == 0
        and TASK.robot_pos[s] == 0
        and np.abs(np.array(TASK.human_xy(s)).reshape(2) - TASK.landmarks["L5"]).sum() > 3
    )
    moved = {}
    for slow in (0.0, 0.5):
        h = _human(speed=1.0, motion_noise=0.0, listen_slowdown=slow)
        n = 4000
        count = 0
        for _ in range(n):
            h._speaking_left = 5  # a message is being spoken throughout
            a, _ = h.act(s, CM.initial, comm.NO_MESSAGE)
            count += a != HUMAN_WAIT
        moved[slow] = count / n
    assert moved[0.0] == 1.0
    assert abs(moved[0.5] - 0.5) < 4 * np.sqrt(0.25 / 4000)


def test_her_answer_comes_after_the_delay():
    h = _human(p_r=1.0, p_t=1.0, p_a=0.0, answer_delay_s=0.9)  # 3 steps
    s, rc = TASK.start, CM.initial
    said = [h.act(s, rc, comm.ASK if t == 0 else comm.NO_MESSAGE)[1] for t in range(6)]
    assert said == [comm.NO_UTTERANCE] * 3 + [h.true_subgoal()] + [comm.NO_UTTERANCE] * 2
    h0 = _human(p_r=1.0, p_t=1.0, p_a=0.0)
    assert h0.act(s, rc, comm.ASK)[1] == h0.true_subgoal()  # no delay: the model's answer


def test_a_wrong_answer_is_as_frequent_as_one_minus_p_t():
    h = _human(p_r=1.0, p_t=0.6, p_a=0.0)
    s, rc = TASK.start, CM.initial
    truth = h.true_subgoal()
    said = [h.act(s, rc, comm.ASK)[1] for _ in range(3000)]
    wrong = np.mean([u != truth for u in said])
    assert abs(wrong - 0.4) < 4 * np.sqrt(0.24 / 3000)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, TASK.nx - 1),
    st.integers(0, TASK.ny - 1),
    st.integers(0, TASK.nx - 1),
    st.integers(0, TASK.ny - 1),
    st.sampled_from([1, 2]),
    st.integers(0, 2**31),
)
def test_she_never_steps_within_her_margin_of_the_arm(hx, hy, rx, ry, margin, seed):
    h = SimulatedHuman(TASK, ParticipantParams(arm_margin=margin), CM)
    h.reset(np.random.default_rng(seed))
    here, robot = np.array([hx, hy]), np.array([rx, ry])
    goal = np.array(TASK.landmarks["L5"])
    a = h._step_toward(here, goal, robot)
    nxt = here + HUMAN_MOVES[a]
    gap = np.abs(here - robot).sum()
    if a != HUMAN_WAIT and gap > margin:
        assert np.abs(nxt - robot).sum() > margin  # approaching, she stops at her margin
    if gap <= margin and a != HUMAN_WAIT:
        assert np.abs(nxt - robot).sum() > gap  # inside it, she only steps away


def test_model_response_copies_the_robots_compliance_and_response():
    proto = load_protocol("hri2020")
    mirror = with_overrides(proto, {"population.preset": "model-response"}).population()
    model = proto.settings.human_model.model_dump()
    for k in range(1, 6):
        p = mirror.participant(2020, k)
        assert {f: getattr(p, f) for f in MODEL_RESPONSE} == {f: model[f] for f in MODEL_RESPONSE}
        assert all(getattr(p, f) == 0.0 for f in DEPARTURES)
        # what the model does not describe (pace, dwell, preference) is the population's
        q = proto.population().participant(2020, k)
        assert (p.speed, p.dwell_cook, p.pref_l1) == (q.speed, q.dwell_cook, q.pref_l1)


UNSOURCED = ("listen_slowdown", "interrupt_slowdown", "annoyance", "arm_margin")


def test_the_default_person_departs_only_where_a_source_or_the_calibration_says():
    """hri2020 (issue 28): the unsourced departures are 0 (sensitivity settings, swept); the
    answer delay (cited) and the conflict channel (fitted, or assumptions that are swept) are not."""
    pop = load_protocol("hri2020").population()
    people = [pop.participant(2020, k) for k in range(1, 16)]
    for f in DEPARTURES:
        if f in UNSOURCED:
            assert all(getattr(p, f) == 0 for p in people), f
        else:
            assert any(getattr(p, f) > 0 for p in people), f
    assert min(p.p_c1 for p in people) < 0.5  # some mostly ignore commands


def test_departures_leave_her_common_random_numbers_alone():
    """Her dwell and choice draws are made in advance: a departure changes what she does with them,
    not the draws, so a pair of conditions meets the same person."""
    a, b = _human(), _human(listen_slowdown=0.4, annoyance=0.2, answer_delay_s=1.0)
    assert np.array_equal(a._dwell_z, b._dwell_z) and np.array_equal(a._choice_u, b._choice_u)


def test_sweep_overrides_are_validated_with_the_field_named():
    proto = load_protocol("quick")
    with pytest.raises(BadInput, match="population.listen_slowdown"):
        with_overrides(proto, {"population.listen_slowdown": 1.5})
    with pytest.raises(BadInput, match="unknown population parameter"):
        with_overrides(proto, {"population.nope": 0.5})
    with pytest.raises(BadInput, match="preset"):
        with_overrides(proto, {"population.preset": "twin"})
    p = with_overrides(proto, {"population.annoyance": 0.3, "planner.regularization": 0.2})
    assert p.settings.planner.regularization == 0.2
    assert p.population().participant(1, 1).annoyance == 0.3
    assert p.sha256 != proto.sha256
