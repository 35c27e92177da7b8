"""The robot of each condition: the study conditions of Sec. 8, the Oracle, and the greedy robot.

    policy = make_policy("CommPlan", task, comm_model, settings)

`settings` are the robot's settings a protocol can set (`planner.kitchen.settings.RobotSettings`:
DESPOT's K, D, lambda, xi and budget, Sec. 7); the effort budget keeps trials reproducible.
Silent and Hand-crafted plan with A_RC empty, CommPlan plans actions and messages jointly, the
Oracle is told x_H (a reference, not a condition), Oracle-params is CommPlan told her true
compliance, response and preference (simulated people only: `human_model` must be given, built
from her parameters by `domains.kitchen.learning.personalise`), and `greedy` is the planner's default policy
on its own (it records the demonstrations).
"""

from __future__ import annotations

from collections.abc import Mapping

from commplan_study.errors import BadInput
from commplan_study.vocabulary import CONDITION_REGISTRY, CONDITIONS, NEEDS_TRUE_PARAMS
from commplan_study.domains.kitchen.learning.model_file import default_human_model
from planner.kitchen import comm
from planner.kitchen.policies import GreedyNoComm, HandCrafted, Policy
from planner.planned import PlannedPolicy
from planner.kitchen.pomdp import KitchenPOMDP
from planner.kitchen.settings import RobotSettings
from planner.kitchen.task import ROBOT_ACTIONS, KitchenTask, TaskParams
from planner.solver.despot import Despot


def check_condition(condition: str) -> None:
    """BadInput unless `condition` is one a trial can run (before any slow work)."""
    if condition not in CONDITIONS:
        raise BadInput(
            f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}",
            field="condition",
        )


def make_policy(
    condition: str,
    task: KitchenTask,
    comm_model: comm.CommModel,
    settings: RobotSettings | Mapping | None = None,
    human_model=None,
    model_path=None,
) -> Policy:
    """The robot of `condition`. `settings`: the robot's settings (a mapping is read as a partial
    `RobotSettings.record()`; None: the defaults); `human_model` is the robot's model of the
    human (default: the interim model at `model_path`, or the embedded default, with the
    compliance and response of `settings.human_model`)."""
    check_condition(condition)
    kind = CONDITION_REGISTRY[condition]
    if kind.robot == "greedy":
        return GreedyNoComm(task)
    cfg = (
        settings
        if isinstance(settings, RobotSettings)
        else RobotSettings.from_record(settings or {})
    )
    if human_model is None and condition in NEEDS_TRUE_PARAMS:
        raise BadInput(
            f"{condition} needs a simulated person's own parameters (her robot's model); "
            "expected a simulated human",
            field="condition",
        )
    if human_model is None:
        human_model = default_human_model(
            cfg.human_model,
            None if model_path is None else str(model_path),
            None if task.params == TaskParams() else task.params,
        )
    messages = tuple(range(len(comm.ROBOT_MESSAGES))) if kind.talks else ()
    if messages and cfg.cost is not None:
        # CommPlan plans with its own price of a message ([planner.cost]); the trial still
        # reports Eq. 1 with `comm_model`'s. Silent and Hand-crafted plan with A_RC empty and
        # keep the study's tables (their bounds too), so a planner cost cannot move them
        comm_model = comm.CommModel(comm_model.params, cfg.cost, timestep_s=comm_model.timestep_s)
    pomdp = KitchenPOMDP(task, comm_model, human_model, discount=cfg.discount, messages=messages)
    # a message must beat the default (silent) action by `message_margin`, a task action by
    # `prefer_default`: a message's cost is certain, its gain a K-scenario estimate
    margin = [cfg.prefer_default] * len(ROBOT_ACTIONS) + [cfg.message_margin] * len(messages)
    solver = Despot(
        pomdp, cfg.despot, rollout_depth=0, prefer_default=cfg.prefer_default, action_margin=margin
    )
    if kind.robot == "hand-crafted":
        return HandCrafted(
            condition,
            pomdp,
            solver,
            ambiguity=cfg.ambiguity,
            ask_once=cfg.ask_once,
            inform_once=cfg.inform_once,
        )
    return PlannedPolicy(condition, pomdp, solver, oracle=kind.robot == "oracle")


def make_probe_policy(
    condition: str,
    task: KitchenTask,
    comm_model: comm.CommModel,
    settings: RobotSettings | Mapping | None,
    script,
    human_model=None,
    model_path=None,
) -> Policy:
    """The training trial's robot as a probe: `condition`'s robot (the protocol's
    training_condition) with the scripted messages of `script` (domains.kitchen.learning.personalise)."""
    from commplan_study.domains.kitchen.learning.personalise import ProbePolicy

    inner = make_policy(condition, task, comm_model, settings, human_model, model_path)
    return ProbePolicy(inner, task, script)
