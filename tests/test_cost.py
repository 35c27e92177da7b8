"""`[planner.cost]`: CommPlan's price of a message, apart from the shared reward the study reports.

The separation test: a planner cost changes what CommPlan decides, never the reward a trial
reports, which stays Eq. (1) with `[communication]`'s values (checked step by step against the
paper's formula written out here, not against `comm.message_cost`).
"""

import math

import numpy as np
import pytest

from commplan_study import seeds
from commplan_study.domains.kitchen import models
from commplan_study.benchmarks.counted import _Steps
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.design.protocol import load_protocol, parse_protocol, with_overrides
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import SimulatedHuman
from commplan_study.trial.loop import run_trial
from planner.kitchen import comm
from planner.kitchen.comm import CommCost, CommModel, CommParams
from planner.kitchen.settings import RobotSettings
from commplan_study.domains.kitchen.settings import comm_params, robot_settings, task_params

# a planner that believes messages nearly free: far from the reward's rho_a 1, rho_b 15, h_RC 3 s
# (its commitment reward is the study's, so its bound tables are the paper robot's: a new
# commitment reward re-solves them, minutes; the tables' own test shows it is priced apart)
CHEAP = {
    "planner.cost.command.rho_a": 0.05,
    "planner.cost.inform.rho_a": 0.05,
    "planner.cost.ask.rho_a": 0.05,
    "planner.cost.command.rho_b": 1.0,
    "planner.cost.inform.rho_b": 1.0,
    "planner.cost.ask.rho_b": 1.0,
    "planner.cost.h_rc_s": 0.6,
}


def _paper_eq1(t_rc_s, c) -> float:
    """Eq. (1) of the paper, written out: -rho_a rho_b^(1 - t/h) inside h_RC, -rho_a after it."""
    if t_rc_s is None or t_rc_s >= c.h_rc_s:
        return -c.rho_a
    return -c.rho_a * c.rho_b ** (1.0 - t_rc_s / c.h_rc_s)


def _trial(proto, condition, k=1):
    task = models.default_task(task_params(proto))
    cm = models.default_comm(comm_params(proto))
    policy = make_policy(condition, task, cm, robot_settings(proto))
    human = SimulatedHuman(task, proto.population().participant(proto.settings.pilot.seed, k), cm)
    steps = _Steps()
    summary = run_trial(
        task,
        cm,
        policy,
        human,
        seeds.benchmark_seed(proto.settings.pilot.seed, k),
        writer=steps,
        max_steps=proto.study.max_steps,
    )
    return summary, steps.records, policy


def test_no_planner_cost_is_the_paper_robot():
    proto = load_protocol("hri2020")
    assert proto.settings.planner.cost is None and robot_settings(proto).cost is None
    assert "cost" not in proto.planner_settings()  # the logs' planner_settings as before
    p = comm_params(proto)
    a, b = CommModel(p), CommModel(p, CommCost.of(p))
    for name in ("cost_table", "bonus_table", "next_table", "heard_table"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_an_empty_planner_cost_is_the_communication_section():
    raw = load_protocol("quick").raw + b"\n[planner.cost]\n"
    proto = parse_protocol(raw, "q.toml")
    assert robot_settings(proto).cost == CommCost.of(comm_params(proto))
    # the record round-trips, rho by kind
    rec = proto.planner_settings()
    assert rec["cost"]["rho_a"] == {"command": 1.0, "inform": 1.0, "ask": 1.0}
    assert RobotSettings.from_record(rec) == robot_settings(proto)


def test_a_planner_cost_prices_each_kind_and_keeps_s_rc():
    p = CommParams()
    cost = CommCost(
        rho_a=(2.0, 0.5, 1.0),
        rho_b=(3.0, 15.0, 1.0),
        h_rc_s=1.5,
        commitment_bonus=1.0,
        commitment_penalty=-2.0,
    )
    cm, priced = CommModel(p), CommModel(p, cost)
    for name in ("next_table", "heard_table"):  # s_RC and T_pc are the trial's
        assert np.array_equal(getattr(cm, name), getattr(priced, name))
    s = cm.initial
    for m in range(len(comm.ROBOT_MESSAGES)):
        j = comm.MESSAGE_KINDS.index(comm.MESSAGE_TYPE[m])
        assert priced.cost(s, m) == -cost.rho_a[j]  # no message yet: outside h_RC
    s, _ = cm.step(cm.initial, comm.ASK, -1, False)  # t_RC = 0.3 s at the next decision
    assert priced.cost(s, comm.COMMAND_L1) == pytest.approx(-2.0 * 3.0 ** (1 - 0.3 / 1.5))
    assert priced.cost(s, comm.INFORM_L3) == pytest.approx(-0.5 * 15.0 ** (1 - 0.3 / 1.5))
    assert priced.cost(s, comm.ASK) == pytest.approx(-1.0)
    for _ in range(4):  # t_RC = 1.5 s: past the planner's h_RC
        s, _ = cm.step(s, -1, -1, False)
    assert priced.cost(s, comm.COMMAND_L1) == -2.0 and cm.cost(s, comm.COMMAND_L1) < -1.0
    informed, _ = cm.step(cm.initial, comm.INFORM_L3, -1, False)
    assert priced.step(informed, -1, 2, False)[1] == 1.0  # the planner's bonus
    assert cm.step(informed, -1, 2, False)[1] == p.commitment_bonus
    with pytest.raises(ValueError, match="exceeds"):
        CommModel(p, CommCost(h_rc_s=4.0))


def test_planner_cost_h_rc_longer_than_s_rc_remembers_is_one_line():
    raw = load_protocol("quick").raw + b"\n[planner.cost]\nh_rc_s = 4.5\n"
    with pytest.raises(
        BadInput,
        match=r"q.toml: .*planner.cost.h_rc_s \(4.5 s\) is longer than "
        r"communication.h_rc_s \(3.0 s\)",
    ):
        parse_protocol(raw, "q.toml")
    with pytest.raises(BadInput, match="unknown field 'tell'"):
        parse_protocol(
            load_protocol("quick").raw + b"\n[planner.cost.tell]\nrho_a = 1.0\n", "q.toml"
        )


def test_a_planner_cost_changes_decisions_but_never_the_reward():
    """The separation test."""
    quick = load_protocol("quick")
    priced = with_overrides(quick, CHEAP)
    paper_s, paper_steps, paper_policy = _trial(quick, "CommPlan")
    cheap_s, cheap_steps, cheap_policy = _trial(priced, "CommPlan")
    said = [[r["robot"]["message"] for r in steps] for steps in (paper_steps, cheap_steps)]
    assert said[0] != said[1]  # the decisions changed
    n_said = [sum(m is not None for m in s) for s in said]
    assert n_said[1] > n_said[0], n_said  # nearly free messages: more of them
    # the planner's tables are its own, the trial's are the study's
    assert not np.array_equal(
        cheap_policy.pomdp.comm.cost_table, paper_policy.pomdp.comm.cost_table
    )
    c = quick.settings.communication
    assert priced.settings.communication == c
    checked = repriced = 0
    for steps, summary in ((paper_steps, paper_s), (cheap_steps, cheap_s)):
        total = 0.0
        for r in steps:
            reward = r["reward"]
            commitment = reward.get("commitment", 0.0)
            assert commitment in (0.0, c.commitment_bonus, c.commitment_penalty)
            if r["robot"]["message"] is None:
                assert reward["comm"] - commitment == 0.0
            else:
                expected = _paper_eq1(r["comm_state"]["t_rc_s"], c)
                assert reward["comm"] - commitment == pytest.approx(expected, abs=1e-9)
                checked += 1
                m = comm.ROBOT_MESSAGES.index(r["robot"]["message"])
                j = comm.MESSAGE_KINDS.index(comm.MESSAGE_TYPE[m])
                mine = _paper_eq1(
                    r["comm_state"]["t_rc_s"],
                    CommParams(
                        rho_a=CHEAP[f"planner.cost.{comm.MESSAGE_KINDS[j]}.rho_a"],
                        rho_b=CHEAP[f"planner.cost.{comm.MESSAGE_KINDS[j]}.rho_b"],
                        h_rc_s=CHEAP["planner.cost.h_rc_s"],
                    ),
                )
                repriced += not math.isclose(mine, expected)
            total += reward["total"]
            assert reward["total"] == pytest.approx(reward["task"] + reward["comm"])
        assert summary["shared_reward"] == pytest.approx(total)
    # the messages were checked, and the planner's price of them was another
    assert checked == sum(n_said) and repriced == n_said[0] + n_said[1]


def test_silent_and_hand_crafted_ignore_the_planner_cost():
    quick = load_protocol("quick")
    priced = with_overrides(quick, CHEAP)
    for condition in ("Silent", "Hand-crafted"):
        a, _, pa = _trial(quick, condition, k=2)
        b, _, pb = _trial(priced, condition, k=2)
        assert a == b, condition
        assert np.array_equal(pa.pomdp.comm.cost_table, pb.pomdp.comm.cost_table)
