"""The conflict channel of the simulated participant (issue 28): hesitation near a moving arm
(less when a true message told her where it goes, by `intent_share`), misjudged steps into the arm,
and occlusion stops that hold the arm until she leaves."""

import numpy as np
import pytest

from commplan_study.domains.kitchen.simulated import ParticipantParams, SimulatedHuman
from commplan_study.domains.kitchen.trial import KitchenEnv
from planner.kitchen import comm
from planner.kitchen.task import (
    GO_CUP,
    HUMAN_MOVES,
    HUMAN_WAIT,
    N_MEALS,
    REFILL_TARGET,
    KitchenTask,
    TaskParams,
)


def _state(task, **want):
    ok = np.ones(task.n_states, bool)
    for name, v in want.items():
        ok &= getattr(task, name) == v
    return int(np.flatnonzero(ok)[0])


def _moving_near(task, target: int):
    """Two states: the arm at home, then one waypoint toward robot target `target` (0: the cup at
    L1, first waypoint (1, 2); 2: the cup at L3, first waypoint (1, 3)); she walks at (1, 1), on
    her way from the pantry to L1 (2 cells from the end effector either way)."""
    cell = 1 * task.nx + 1
    a = _state(task, human_cell=cell, human_progress=1, robot_pos=0, cups_mask=0)
    b = _state(
        task,
        human_cell=cell,
        human_progress=1,
        robot_pos=task.target_first_pos[target],
        cups_mask=0,
    )
    return a, b


def _moves(task, cm, params, told: int | None, n=400, target=2):
    """The share of n people who step on when the arm moves near her, toward `target` (the cup at
    L3 by default), with the inform `told` open (None: none)."""
    a, b = _moving_near(task, target)
    rc = cm.initial
    if told is not None:  # an open inform, e.g. "I am going to location 3"
        rc = int(cm.apply_message(np.array([rc]), np.array([told]))[0])
    moved = 0
    for i in range(n):
        h = SimulatedHuman(task, params, cm)
        h.reset(np.random.default_rng(i))
        h.subgoal = "L1"
        h.act(a, rc, comm.NO_MESSAGE)  # she sees the arm at home
        a_h, _ = h.act(b, rc, comm.NO_MESSAGE)  # it has moved: near her
        moved += a_h != HUMAN_WAIT
    return moved / n


def test_hesitation_slows_her_near_a_moving_arm_and_a_message_helps_by_intent_share(
    task, comm_model
):
    base = dict(speed=1.0, motion_noise=0.0)
    L3 = comm.INFORM_L3
    free = _moves(task, comm_model, ParticipantParams(**base), told=None)
    hes = _moves(task, comm_model, ParticipantParams(**base, hesitation=0.6), told=None)
    told0 = _moves(
        task, comm_model, ParticipantParams(**base, hesitation=0.6, intent_share=0.0), told=L3
    )
    told1 = _moves(
        task, comm_model, ParticipantParams(**base, hesitation=0.6, intent_share=1.0), told=L3
    )
    assert free == 1.0
    assert hes == pytest.approx(0.4, abs=0.07)
    assert told0 == pytest.approx(0.4, abs=0.07)  # a message that does not help
    assert told1 == 1.0  # a true message that removes all hesitation


def test_an_inform_that_names_another_destination_cures_nothing(task, comm_model):
    """ "I am going to location 4" while the arm heads for L3, or "location 3" while it heads for
    L1: she sees it is not true, and hesitates as if told nothing (the old person was cured by
    any open inform)."""
    p = ParticipantParams(speed=1.0, motion_noise=0.0, hesitation=0.6, intent_share=1.0)
    assert _moves(task, comm_model, p, told=comm.INFORM_L4) == pytest.approx(0.4, abs=0.07)
    assert _moves(task, comm_model, p, told=comm.INFORM_L3, target=0) == pytest.approx(
        0.4, abs=0.07
    )


class _Lost:
    """A human source whose hand the sensing has lost (and who waits)."""

    source, can_be_influenced = "test", False

    def reset(self, rng):
        pass

    def act(self, s, s_rc, m):
        return HUMAN_WAIT, comm.NO_UTTERANCE

    def hand_lost(self):
        return True

    def true_subgoal(self):
        return 4

    def describe(self):
        return {}


def test_an_occlusion_stop_holds_the_arm(task, comm_model):
    env = KitchenEnv(task, comm_model, _Lost())
    obs, _ = env.reset(0)
    for _ in range(5):
        obs, _, _, _, info = env.step(GO_CUP + 0, comm.NO_MESSAGE)
        assert info["record"]["occlusion_stop"] and not info["record"]["safety_stop"]
    assert task.robot_pos[obs.state] == 0  # never left home


def test_misjudged_steps_collide(task, comm_model):
    """She is one cell from the end effector, her way runs through it: with misjudge 1 she steps
    into it (a collision), with 0 never."""
    # the arm at the cup of L1 (0, 1); she at (1, 1) heading for L1's neighbour L3 via (0, 1)?
    # simpler: she heads to L1 itself while the arm is there
    cell = 1 * task.nx + 1
    at_l1 = task.target_first_pos[0] + task.path_len[0] - 1
    s = _state(task, human_cell=cell, human_progress=1, robot_pos=at_l1, cups_mask=0)
    hits = {}
    for m in (0.0, 1.0):
        n = 0
        for i in range(100):
            h = SimulatedHuman(
                task, ParticipantParams(speed=1.0, motion_noise=0.0, misjudge=m), comm_model
            )
            h.reset(np.random.default_rng(i))
            h.subgoal = "L1"
            h.act(s, comm_model.initial, comm.NO_MESSAGE)
            a_h, _ = h.act(s, comm_model.initial, comm.NO_MESSAGE)
            n += bool(task.collision[s, a_h, 0])
        hits[m] = n
    assert hits[0.0] == 0 and hits[1.0] == 100


def test_the_arm_speed_is_steps_per_waypoint():
    slow = KitchenTask.build(TaskParams(steps_per_waypoint=3))
    assert list(slow.path_len) == [6, 6, 6, 6, 3]
    s = slow.start
    for _ in range(5):  # five steps of go-cup-L1 from home: not there yet
        s = int(slow.next_state[s, HUMAN_WAIT, GO_CUP, 0])
    assert slow.robot_at_landmark(s) == -1
    s = int(slow.next_state[s, HUMAN_WAIT, GO_CUP, 0])
    assert slow.robot_at_landmark(s) == 0


def test_the_true_mirror_draws_what_the_robots_model_says(task, comm_model):
    """`mirror`: her action, next subgoal and utterance are draws from the robot's complete model
    (the POMDP's own order), so her action frequencies in one state match pi_H."""
    from commplan_study.domains.kitchen.model_sampled import ModelSampledHuman
    from commplan_study.domains.kitchen.learning.model_file import default_human_model

    model = default_human_model()
    s = task.start
    f = int(model.features(np.array([s]), np.array([comm_model.initial]))[0])
    counts = np.zeros(5)
    n = 3000
    h = ModelSampledHuman(task, model, comm_model)
    h.reset(np.random.default_rng(0))
    for _ in range(n):
        h.x = 4  # heading for the pantry
        a, u = h.act(s, comm_model.initial, comm.NO_MESSAGE)
        counts[a] += 1
    assert np.allclose(counts / n, model.pi_H[f, 4], atol=0.03)


def test_mirror_presets_are_named_for_what_they_copy():
    from commplan_study.design.protocol import load_protocol, with_overrides

    proto = load_protocol("hri2020")
    assert with_overrides(proto, {"population.preset": "mirror"}).true_mirror
    copy = with_overrides(proto, {"population.preset": "model-response"})
    assert not copy.true_mirror and copy.population().p_c1.value == proto.settings.human_model.p_c1


def test_headroom_counts_her_pace_and_the_conflicts(tmp_path, capsys):
    """`headroom quick`: her own pace on the protocol's people, each condition's steps above it,
    and its conflicts (one JSON point)."""
    import json

    from commplan_study.cli import main

    assert main(["headroom", "quick", "--trials", "2", "--conditions", "Silent", "--json"]) == 0
    h = json.loads(capsys.readouterr().out)["points"][0]["headroom"]
    silent = h["conditions"]["Silent"]
    assert h["n"] == 2 and 100 < h["pace_steps"] < silent["steps"] + 5
    assert silent["above_pace"]["mean"] == pytest.approx(silent["steps"] - h["pace_steps"])
    assert set(silent) >= {"collisions", "safety_stops", "occlusion_stops", "commitment_penalties"}


def test_a_finished_person_near_the_refill_does_not_hold_the_arm_for_good(task, comm_model):
    """All four sandwiches done, she rests at L5 (2, 0), two cells from the end effector at the
    refill station L6 (2, 2), which still has to refill; her hand is lost on every step near it.
    The arm holds "until the human leaves" (Appendix D): she must step back within a few steps,
    as she does when the arm holds for her on her way."""
    refill = task.target_first_pos[REFILL_TARGET] + task.path_len[REFILL_TARGET] - 1
    s = _state(
        task,
        human_cell=task.landmark_cell["L5"],
        human_progress=4 * N_MEALS,
        robot_pos=refill,
        cups_mask=3,
        pitcher=0,
    )  # two cups poured, the pitcher empty
    h = SimulatedHuman(task, ParticipantParams(occlusion=1.0, motion_noise=0.0), comm_model)
    h.reset(np.random.default_rng(0))
    here = np.array(task.human_xy(s)).reshape(2)
    gap = int(np.abs(here - task.robot_xy(s)).sum())
    steps_away = 0
    for _ in range(20):
        a_h, _ = h.act(s, comm_model.initial, comm.NO_MESSAGE)
        assert h.hand_lost()
        steps_away += int(np.abs(here + HUMAN_MOVES[a_h] - task.robot_xy(s)).sum()) > gap
    assert steps_away > 0
