"""A kitchen protocol's tables as the kitchen's planner reads them: its task's `TaskParams`, the
communication model's `CommParams`, and a condition's robot (`RobotSettings`, with CommPlan's own
price of communication, `[planner.cost]`)."""

from __future__ import annotations

from planner.kitchen.comm import MESSAGE_KINDS, CommCost, CommParams
from planner.kitchen.human_model import HumanModelParams
from planner.kitchen.settings import RobotSettings
from planner.kitchen.task import TaskParams


def task_params(protocol) -> TaskParams:
    t = protocol.settings.task
    return TaskParams(timestep_s=t.timestep_s, steps_per_waypoint=t.steps_per_waypoint)


def comm_params(protocol) -> CommParams:
    c = protocol.settings.communication
    return CommParams(
        rho_a=c.rho_a,
        rho_b=c.rho_b,
        h_rc_s=c.h_rc_s,
        commitment_bonus=c.commitment_bonus,
        commitment_penalty=c.commitment_penalty,
    )


def robot_settings(protocol) -> RobotSettings:
    """The robot's settings (`planner.kitchen.settings.RobotSettings`, what
    conditions.make_policy takes): DESPOT's K, D, lambda, xi and budget (exactly one of
    `trials`, `time_s`), the discount, the root's margins, the Hand-crafted rules' threshold
    and switches, and the robot's human model parameters (p_c1, p_c2, p_r, p_t, p_a,
    listen_slowdown, untrained_prior)."""
    p = protocol.settings.planner
    return RobotSettings(
        despot=p.despot(),
        discount=p.discount,
        prefer_default=p.prefer_default,
        message_margin=p.message_margin,
        ambiguity=p.hand_crafted_ask_below,
        ask_once=p.hand_crafted_ask_once,
        inform_once=p.hand_crafted_inform_once,
        human_model=HumanModelParams(**protocol.settings.human_model.model_dump(exclude={"model"})),
        cost=planner_cost(protocol),
    )


def planner_cost(protocol) -> CommCost | None:
    """CommPlan's price of communication, `[planner.cost]` with `[communication]`'s values
    where it is silent; None without the table (the planner prices messages as the reward)."""
    pc, c = protocol.settings.planner.cost, protocol.settings.communication
    if pc is None:
        return None

    def given(value, default):
        return default if value is None else value

    return CommCost(
        rho_a=tuple(given(getattr(pc, k).rho_a, c.rho_a) for k in MESSAGE_KINDS),
        rho_b=tuple(given(getattr(pc, k).rho_b, c.rho_b) for k in MESSAGE_KINDS),
        h_rc_s=given(pc.h_rc_s, c.h_rc_s),
        commitment_bonus=given(pc.commitment_bonus, c.commitment_bonus),
        commitment_penalty=given(pc.commitment_penalty, c.commitment_penalty),
    )
