"""The simulated mover and her population (commplan_study.domains.movers.simulated)."""

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from commplan_study.domains.movers.simulated import (
    DEFAULT_POPULATION,
    MoverParams,
    MoverPopulation,
    SimulatedMover,
)
from commplan_study.humans.distributions import FixedDist, uniform
from planner.movers import comm
from planner.movers.task import HOLD, TRUCK, MoversTask

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def task():
    return MoversTask.build()


@pytest.fixture(scope="module")
def cm():
    return comm.CommModel()


def run(task, cm, person, seed, messages=None, max_steps=400):
    """A no-communication trial with the task's default robot (or `messages[t]` said at t)."""
    human = SimulatedMover(task, person, cm)
    human.reset(np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    s, rc, trace = task.start, cm.initial, []
    for t in range(max_steps):
        msg = (messages or {}).get(t, comm.NO_MESSAGE)
        a_h, u = human.act(s, rc, msg)
        a_r = int(task.default_action[s])
        s2 = int(task.sample_next(s, a_h, a_r, rng.random()))
        trace.append((s, a_h, u, human.true_subgoal()))
        rc, _ = cm.step(rc, msg, int(task.picked_up[s, a_h, a_r, 0]))
        s = s2
        if task.done[s]:
            break
    return s, trace


def test_every_parameter_has_a_range_a_source_and_its_centre():
    defaults = MoverParams()
    for row in DEFAULT_POPULATION.table():
        d = getattr(DEFAULT_POPULATION, row["name"])
        assert d.source and d.range is not None, row["name"]
        low, high = d.range
        centre = (low + high) / 2
        assert getattr(defaults, row["name"]) == pytest.approx(centre), row["name"]
        if isinstance(d, FixedDist):
            assert d.value == pytest.approx(centre)
        else:
            assert d.support() == (low, high)
    names = {f.name for f in dataclasses.fields(MoverParams)}
    assert names == {f.name for f in dataclasses.fields(MoverPopulation)}


def test_people_are_drawn_per_parameter_stream():
    a = DEFAULT_POPULATION.participant(11, 3)
    assert a == DEFAULT_POPULATION.participant(11, 3)
    assert a != DEFAULT_POPULATION.participant(11, 4)
    other = dataclasses.replace(DEFAULT_POPULATION, speed=uniform(0.5, 0.6))
    b = other.participant(11, 3)
    assert b.speed != a.speed
    assert dataclasses.replace(b, speed=a.speed) == a  # no other draw moved


def test_she_finishes_with_the_default_robot_and_deterministically(task, cm):
    for k in range(4):
        person = DEFAULT_POPULATION.participant(5, k)
        s, trace = run(task, cm, person, seed=k)
        assert task.done[s], k
        assert task.steps_to_go[task.start] <= len(trace) < 120
        assert run(task, cm, person, seed=k)[1] == trace
        # carrying, her subgoal is the truck; otherwise a box at its place
        for s_t, _, _, x in trace:
            if task.carrying[s_t]:
                assert x == TRUCK
            elif x is not None and x != TRUCK:
                assert task.box_status[s_t, x] == 0


def test_a_command_is_followed_with_p_c1(task, cm):
    person = dataclasses.replace(MoverParams(), nearest_first=1.0, motion_noise=0.0)
    # without a message she goes for box 1 (nearest, the tie broken toward it in this seed)
    _, trace = run(task, cm, person, seed=0)
    first = trace[1][3]
    target = [k for k in range(3) if k != first][0]
    told = {1: comm.COMMANDS[target]}
    for p_c1, expected in ((1.0, target), (0.0, first)):
        p = dataclasses.replace(person, p_c1=p_c1)
        _, trace = run(task, cm, p, seed=0, messages=told)
        assert trace[2][3] == expected


def test_an_inform_is_joined_with_p_c2_and_an_ask_answered(task, cm):
    person = dataclasses.replace(MoverParams(), nearest_first=1.0, motion_noise=0.0)
    _, trace = run(task, cm, person, seed=0)
    first = trace[1][3]
    target = [k for k in range(3) if k != first][-1]
    p = dataclasses.replace(person, p_c2=1.0, p_r=1.0, p_t=1.0)
    _, trace = run(task, cm, p, seed=0, messages={1: comm.INFORMS[target], 20: comm.ASK})
    assert trace[2][3] == target
    assert trace[20][2] == trace[20][3]  # her answer is her subgoal
    silent = dataclasses.replace(person, p_r=0.0)
    _, trace = run(task, cm, silent, seed=0, messages={3: comm.ASK})
    assert trace[3][2] == comm.NO_UTTERANCE


def test_listening_costs_her_time(task, cm):
    person = dataclasses.replace(MoverParams(), motion_noise=0.0, resumption_lag_s=1.8)
    quiet = run(task, cm, person, seed=2)[1]
    talked = run(task, cm, person, seed=2, messages={t: comm.ASK for t in range(0, 40, 10)})[1]
    assert len(talked) > len(quiet)


def test_she_holds_on_her_box_until_the_robot_comes(task, cm):
    person = dataclasses.replace(MoverParams(), motion_noise=0.0)
    _, trace = run(task, cm, person, seed=3)
    holds = [a for s, a, _, x in trace if not task.carrying[s] and a == HOLD]
    assert holds  # she waited on her box at least once before a lift


def test_the_person_and_the_robots_model_never_import_each_other():
    sim = ROOT / "commplan_study/domains/movers/simulated.py"
    model = ROOT / "planner/movers/human_model.py"

    def imports(path):
        tree = ast.parse(path.read_text())
        out = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
        return out

    assert not any("human_model" in m for m in imports(sim))
    if model.exists():
        assert not any("commplan_study" in m for m in imports(model))
