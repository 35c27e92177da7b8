"""A Movers trial of each condition against a simulated person: to the end, deterministically."""

import numpy as np
import pytest

from commplan_study.domains.movers.demonstrations import learned_model
from commplan_study.errors import BadInput
from commplan_study.domains.movers.simulated import DEFAULT_POPULATION, SimulatedMover
from commplan_study.domains.movers.trial import MoversEnv, run_trial
from planner.movers import comm
from planner.movers.policies import CONDITIONS, make_policy
from planner.movers.task import HOLD, MoversTask
from planner.solver.settings import Budget, DespotSettings

SMALL = DespotSettings(K=100, D=60, budget=Budget(trials=40))


@pytest.fixture(scope="module")
def world():
    task = MoversTask.build()
    cm = comm.CommModel()
    return task, cm, learned_model(task, cm)


def person(task, cm, k):
    return SimulatedMover(task, DEFAULT_POPULATION.participant(77, k), cm)


@pytest.mark.parametrize("condition", ("default", *CONDITIONS))
def test_a_trial_runs_to_the_end_deterministically(world, condition):
    task, cm, hm = world
    policy = make_policy(condition, task, cm, hm, SMALL)
    summary, records = run_trial(task, cm, policy, person(task, cm, 0), seed=5)
    assert summary["completed"] and records[-1]["terminated"]
    assert summary["steps"] >= task.steps_to_go[task.start]
    assert summary["shared_reward"] == pytest.approx(sum(r["reward"]["total"] for r in records))
    talked = sum(r["robot"]["message"] is not None for r in records)
    assert talked == summary["n_robot_comm"]
    if condition in ("default", "Silent"):
        assert talked == 0
    again = make_policy(condition, task, cm, hm, SMALL)
    summary2, records2 = run_trial(task, cm, again, person(task, cm, 0), seed=5)
    assert records2 == records
    assert {k: v for k, v in summary2.items() if k != "decision_s"} == {
        k: v for k, v in summary.items() if k != "decision_s"
    }


@pytest.mark.slow  # a timing benchmark: on a loaded machine a wall clock measures the load
def test_commplan_decides_within_a_wall_clock_budget(world):
    task, cm, hm = world
    settings = DespotSettings(K=500, D=90, budget=Budget(time_s=0.3))
    policy = make_policy("CommPlan", task, cm, hm, settings)
    summary, _ = run_trial(task, cm, policy, person(task, cm, 1), seed=2, max_steps=60)
    decisions = np.array(summary["decision_s"])
    assert np.median(decisions) < 0.3 and np.quantile(decisions, 0.99) < 0.3


def test_the_environment_refuses_an_illegal_step(world):
    task, cm, _ = world
    env = MoversEnv(task, cm, person(task, cm, 0), max_steps=10)
    env.reset(0)
    with pytest.raises(ValueError, match="hold is not legal"):
        env.step(HOLD)
    with pytest.raises(BadInput, match="integer >= 0"):
        env.reset(-1)
    assert np.isfinite(env.step(0)[1])
