"""The simulated person where she departs from the robot's model, each departure on its own,
and the `mirror` preset that makes her the robot's model."""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from commplan_study.domains.kitchen import models
from commplan_study.design.protocol import load_protocol, with_overrides
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import (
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


def _paces(h, n, message_at=0, msg=comm.INFORM_L3, at_breakpoint=False):
    paces = []
    for t in range(n):
        if t == message_at:
            h._hear(msg, at_breakpoint)
        paces.append(h.pace())
        h._speaking_left -= 1
        h._t += 1
    return paces


def test_a_message_slows_her_by_listen_slowdown_while_it_is_spoken():
    h = _human(listen_slowdown=0.3)
    paces = _paces(h, 30)
    n = comm.speech_steps(comm.INFORM_L3, CM.timestep_s)
    assert paces[:n] == [pytest.approx(0.7)] * n and paces[n:] == [1.0] * (30 - n)


def test_a_message_mid_activity_stops_her_for_the_resumption_lag_after_it_is_spoken():
    """0.95 s at 0.3 s a step is 3.17 steps of lag: three steps stopped, then 0.17 of one, once
    the 8 steps of "I am going to location 3." are spoken; at a breakpoint half of it."""
    n = comm.speech_steps(comm.INFORM_L3, CM.timestep_s)
    mid = _paces(_human(resumption_lag_s=0.95, breakpoint_lag_share=0.5), 20)
    assert mid[:n] == [1.0] * n  # no listening cost set: the lag comes after the speech
    assert mid[n : n + 4] == [0.0, 0.0, 0.0, pytest.approx(1 - 0.95 / 0.3 + 3)]
    assert mid[n + 4 :] == [1.0] * (20 - n - 4)
    assert sum(1 - p for p in mid) == pytest.approx(0.95 / 0.3)
    bp = _paces(_human(resumption_lag_s=0.95, breakpoint_lag_share=0.5), 20, at_breakpoint=True)
    assert sum(1 - p for p in bp) == pytest.approx(0.5 * 0.95 / 0.3)
    # two messages, two lags
    h = _human(resumption_lag_s=0.6)
    _paces(h, 3)
    h._hear(comm.ASK, False)
    assert h._lag_left == pytest.approx(2 * 0.6 / 0.3)


def test_a_message_heard_at_the_pantry_or_just_after_an_activity_comes_at_a_breakpoint():
    """In a trial: the first message while she collects at the pantry costs the breakpoint's
    share of the lag, one while she walks to a station the whole lag."""
    pantry = np.array(TASK.landmarks["L5"])
    at_pantry = next(
        int(s)
        for s in range(TASK.n_states)
        if np.array_equal(np.array(TASK.human_xy(s)).reshape(2), pantry)
        and TASK.stage(s) == 0
        and TASK.robot_pos[s] == 0
    )
    walking = next(
        int(s)
        for s in range(TASK.n_states)
        if TASK.stage(s) == 1
        and TASK.robot_pos[s] == 0
        and np.abs(np.array(TASK.human_xy(s)).reshape(2) - pantry).sum() == 1
    )
    lag = 0.9 / CM.timestep_s
    for s, want in ((at_pantry, 0.25 * lag), (walking, lag)):
        h = _human(resumption_lag_s=0.9, breakpoint_lag_share=0.25, breakpoint_window_s=1.5)
        h._since_finish = 100  # long since she finished anything
        h.act(s, CM.initial, comm.ASK)
        assert h._lag_left == pytest.approx(want)
    h = _human(resumption_lag_s=0.9, breakpoint_lag_share=0.25, breakpoint_window_s=1.5)
    h._since_finish = 2  # 0.6 s after finishing an activity: a breakpoint
    h.act(walking, CM.initial, comm.ASK)
    assert h._lag_left == pytest.approx(0.25 * lag)


def test_interrupting_messages_annoy_her_and_lower_her_compliance():
    h = _human(annoyance=0.25)
    h_rc = CM.params.h_rc_s / CM.timestep_s  # 10 steps
    h._hear(comm.ASK, False)
    assert h.compliance(0.9) == pytest.approx(0.9)
    h._t += 3  # within h_RC of the first
    h._hear(comm.INFORM_L4, False)
    assert h.compliance(0.9) == pytest.approx(0.9 * 0.75)
    h._t += 2
    h._hear(comm.ASK, False)
    assert h.compliance(0.8) == pytest.approx(0.8 * 0.75**2)
    h._t += int(h_rc) + 1  # past h_RC: no annoyance
    h._hear(comm.ASK, False)
    assert h.compliance(1.0) == pytest.approx(0.75**2)


def test_a_broken_or_contradicted_inform_lowers_her_reliance_on_informs_not_commands():
    h = _human(trust_loss=0.4, p_c1=0.9, p_c2=0.8)
    i3, i4 = 1 + comm.INFORMS.index(comm.INFORM_L3), 1 + comm.INFORMS.index(comm.INFORM_L4)
    assert h._track_inform(i3, comm.INFORM_L3, "L3")  # told L3, the arm heads there: true
    assert not h._track_inform(i3, comm.NO_MESSAGE, "L1")  # it heads elsewhere: not true now
    assert h._reliance == 1.0  # not yet broken: the inform is still open
    h._track_inform(0, comm.NO_MESSAGE, "L3")  # closed with the arm at L3: kept
    assert h._reliance == 1.0
    h._track_inform(i3, comm.INFORM_L3, "L3")
    h._track_inform(0, comm.NO_MESSAGE, "L1")  # closed with the arm at L1: broken
    assert h._reliance == pytest.approx(0.6)
    h._track_inform(i3, comm.INFORM_L3, None)
    h._track_inform(i4, comm.INFORM_L4, None)  # "location 3", then "location 4": contradicted
    assert h._reliance == pytest.approx(0.36)
    assert h._inform_compliance() == pytest.approx(0.8 * 0.36)
    assert h.compliance(h.p.p_c1) == pytest.approx(0.9)  # commands keep their own compliance


def test_each_parameter_is_drawn_from_its_own_stream():
    """Another distribution for one parameter leaves every other draw of every person equal:
    a sweep's points are the same people (before, a fixed value drew nothing and a Beta drew
    one or more numbers, so every later field was redrawn)."""
    proto = load_protocol("hri2020")
    pop = proto.population()
    wide = with_overrides(proto, {"population.pref_l1": 0.5}).population()
    for k in range(1, 6):
        a, b = pop.participant(7117, k), wide.participant(7117, k)
        assert b.pref_l1 == 0.5
        for name in ("speed", "dwell_cook", "motion_noise", "p_c1", "p_t", "answer_delay_s"):
            assert getattr(a, name) == getattr(b, name), name
    # and people still differ from each other
    assert pop.participant(7117, 1).speed != pop.participant(7117, 2).speed


def test_every_departure_of_the_protocol_names_its_range_and_source():
    from commplan_study.domains.kitchen.simulated import departures_table

    rows = departures_table(load_protocol("hri2020").population())
    assert [r["name"] for r in rows] == list(DEPARTURES)
    for r in rows:
        assert r["range"] is not None and r["source"], r["name"]
        lo, hi = r["range"]
        assert lo <= hi
    touches = {r["name"]: r["touches"] for r in rows}
    assert touches["resumption_lag_s"] == "talking" and touches["hesitation"] == "all"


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
        p = mirror.participant(7117, k)
        assert {f: getattr(p, f) for f in MODEL_RESPONSE} == {f: model[f] for f in MODEL_RESPONSE}
        assert all(getattr(p, f) == 0.0 for f in DEPARTURES)
        # what the model does not describe (pace, dwell, preference) is the population's
        q = proto.population().participant(7117, k)
        assert (p.speed, p.dwell_cook, p.pref_l1) == (q.speed, q.dwell_cook, q.pref_l1)


def test_every_departure_is_its_sources_value_or_its_ranges_centre():
    """hri2020: costs and benefits alike. A departure whose source gives no number ("unsourced")
    is the centre of its range; none is 0 because 0 was convenient (the old person had every cost
    of a message at 0 and every benefit on)."""
    pop = load_protocol("hri2020").population()
    for f in DEPARTURES:
        d = getattr(pop, f)
        lo, hi = d.range
        if d.source.startswith("unsourced") or "the range's centre" in d.source:
            assert d.kind == "fixed" and d.value == pytest.approx((lo + hi) / 2), f
        people = [pop.participant(7117, k) for k in range(1, 9)]
        assert all(lo <= getattr(p, f) <= hi for p in people), f
        assert any(getattr(p, f) > 0 for p in people), f
    assert min(pop.participant(7117, k).p_c1 for k in range(1, 16)) < 0.5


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
