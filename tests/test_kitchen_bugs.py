"""Issue 28's bugs, each pinned by a test that failed before its fix: Hand-crafted's messages obey
the legality rule CommPlan obeys; an activity is not finished by a step she did not mean (a wait
on a landmark she is not working at); `trial` and `bench` use the protocol's population."""

import numpy as np

from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.domains.kitchen.simulated import (
    DEFAULT_POPULATION,
    ParticipantParams,
    SimulatedHuman,
)
from planner.kitchen import comm
from planner.kitchen.policies import Observation
from planner.kitchen.pomdp import message_legality
from planner.kitchen.task import COOKED_AT_L1, GO_REFILL, HUMAN_WAIT

FAST = {"budget": {"trials": 2}, "scenarios": 10, "depth": 5}


def _state(task, **want):
    """The first reachable state whose factors are `want` (human_cell, robot_pos, ...)."""
    ok = np.ones(task.n_states, bool)
    for name, v in want.items():
        ok &= getattr(task, name) == v
    idx = np.flatnonzero(ok)
    assert idx.size, want
    return int(idx[0])


def test_hand_crafted_never_says_an_illegal_message(task, comm_model):
    """The pitcher at 1 and one cup left: a refill is not needed, so "I am going back to refill
    juice" is illegal (pomdp.message_legality) and its commitment could only be broken (-5). The
    rule announced it whenever the planner headed for L6."""
    pol = make_policy("Hand-crafted", task, comm_model, settings=FAST)
    s = _state(
        task,
        cups_mask=0b0111,
        pitcher=1,
        robot_pos=0,
        human_cell=task.landmark_cell["L3"],
        human_progress=COOKED_AT_L1,
    )
    assert not message_legality(task)[s, comm.INFORM_L6]
    obs = Observation(step=0, state=s, comm_state=comm_model.initial)
    pol.reset(obs, np.random.default_rng(0))
    pol.belief = np.array([0.0, 0.0, 1.0, 0.0, 0.0])  # she is going to L3: no reason to ask
    assert pol._rule(obs, GO_REFILL) == comm.NO_MESSAGE


def test_hand_crafted_messages_legal_over_trials(task, comm_model):
    """Every message Hand-crafted says in a few short trials is legal where it is said."""
    from commplan_study.benchmarks.counted import _Steps
    from commplan_study.trial.loop import run_trial

    legal = message_legality(task)
    for k in (1, 2, 3):
        pol = make_policy("Hand-crafted", task, comm_model, settings=FAST)
        h = SimulatedHuman(task, DEFAULT_POPULATION.participant(7117, k), comm_model)
        steps = _Steps()
        run_trial(task, comm_model, pol, h, k, writer=steps, max_steps=400)
        for r in steps.records:
            m = r["robot"]["message"]
            if m is not None:
                assert legal[r["state"]["index"], comm.ROBOT_MESSAGES.index(m)], (k, r["step"], m)


def test_a_wait_on_a_landmark_she_is_not_working_at_finishes_nothing(task, comm_model):
    """Dwelling at L1 after cooking, a random step takes her onto L3 (the wrapping station the
    stage needs). A wait there would wrap the sandwich without her wrapping dwell; she steps back
    to L1 instead, whatever the motion noise draws."""
    p = ParticipantParams(motion_noise=1.0, speed=1.0)
    h = SimulatedHuman(task, p, comm_model)
    h.reset(np.random.default_rng(3))
    s = _state(
        task,
        human_cell=task.landmark_cell["L3"],
        human_progress=COOKED_AT_L1,
        robot_pos=0,
        cups_mask=0,
        pitcher=task.params.pitcher_capacity,
    )
    waits = 0
    for _ in range(200):
        h.subgoal, h.dwell_left = "L1", 10.0
        a_h, _ = h.act(s, comm_model.initial, comm.NO_MESSAGE)
        waits += a_h == HUMAN_WAIT
    assert waits == 0


def _pool_protocol(tmp_path):
    """hri2020 with a population unlike the package's default one (speed fixed at 0.55)."""
    from commplan_study.design.protocol import builtin_path

    text = builtin_path("hri2020").read_text()
    head, tail = text.split("[population.speed]", 1)
    tail = tail.split("\n[", 1)[1]
    path = tmp_path / "slow.toml"
    path.write_text(head + '[population.speed]\nkind = "fixed"\nvalue = 0.55\n\n[' + tail)
    return path


def test_trial_uses_the_protocols_population(tmp_path):
    from commplan_study.cli.trial import one_trial
    from commplan_study.log import read_trial

    out = tmp_path / "t.mcap"
    one_trial(
        "greedy",
        1,
        out,
        participant=2,
        study_seed=9,
        max_steps=20,
        protocol=str(_pool_protocol(tmp_path)),
    )
    assert read_trial(out).metadata["human"]["speed"] == 0.55


def test_bench_pace_uses_the_protocols_population(tmp_path, monkeypatch):
    """`bench planner`'s her own pace and paired trials are the protocol's people."""
    from commplan_study.domains.kitchen import bench
    from commplan_study.design.protocol import load_protocol

    seen = []
    real = bench.her_own_pace
    monkeypatch.setattr(
        bench, "her_own_pace", lambda task, cm, params, *a, **k: seen.append(params.speed) or 250
    )
    monkeypatch.setattr(bench, "_pomdp_py_side_by_side", lambda *a, **k: None)
    out = bench.bench_planner(
        trials=2,
        time_budget=0.3,
        effort=1,
        seed=0,
        latency_steps=3,
        scenarios=5,
        workers=1,
        skip_latency=True,
        pomdp_py_trials=0,
        protocol=load_protocol(_pool_protocol(tmp_path)),
    )
    assert seen == [0.55, 0.55] and real is not None
    assert out["her_own_pace"]["mean_steps"] == 250
