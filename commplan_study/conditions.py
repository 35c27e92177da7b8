"""The robot of each condition: the study conditions of Sec. 8, the Oracle, and the greedy robot.

    policy = make_policy("CommPlan", task, comm_model, settings)

`settings` are the planner settings a protocol can set (DESPOT, Sec. 7); the effort budget keeps
trials reproducible. Silent and Hand-crafted plan with A_RC empty, CommPlan plans actions and
messages jointly, the Oracle is told x_H (a reference, not a condition), and `greedy` is the
planner's default policy on its own (it records the demonstrations).
"""

from __future__ import annotations

from commplan_study.errors import BadInput
from commplan_study.learning.model_file import default_human_model
from planner.kitchen import comm
from planner.solver.despot import Despot
from planner.kitchen.policies import GreedyNoComm, HandCrafted, PlannedPolicy, Policy
from planner.kitchen.pomdp import KitchenPOMDP
from planner.kitchen.task import ROBOT_ACTIONS, KitchenTask, TaskParams

CONDITIONS = ("Silent", "Hand-crafted", "CommPlan", "Oracle", "greedy")

# planner settings a protocol can set (DESPOT, Sec. 7): the reference's K, D, lambda and xi; the
# effort budget keeps trials reproducible and is what a 0.3 s search achieves on this project's
# 2-core machine (the median over a trial's decisions, `bench planner`; hri2020.toml gives the runs)
DEFAULT_PLANNER = {"scenarios": 500, "depth": 90, "lam": 0.0, "xi": 0.95, "discount": 1.0,
                   "budget": {"trials": 300}, "ambiguity": 0.35, "prefer_default": 0.5,
                   "message_margin": 0.5, "ask_once": False, "inform_once": False}


def make_policy(condition: str, task: KitchenTask, comm_model: comm.CommModel,
                settings: dict | None = None, human_model=None, model_path=None) -> Policy:
    """The robot of `condition`. `settings` overrides DEFAULT_PLANNER; `human_model` is the robot's
    model of the human (default: the interim model at `model_path`, or the embedded default, with
    the compliance and response of `settings["human_model"]`)."""
    if condition == "greedy":
        return GreedyNoComm(task)
    if condition not in CONDITIONS:
        raise BadInput(f"unknown condition {condition!r}; expected one of {', '.join(CONDITIONS)}",
                       field="condition")
    cfg = {**DEFAULT_PLANNER, **(settings or {})}
    if human_model is None:
        human_model = default_human_model(tuple(sorted(cfg.get("human_model", {}).items())),
                                          None if model_path is None else str(model_path),
                                          None if task.params == TaskParams() else task.params)
    messages = tuple(range(len(comm.ROBOT_MESSAGES))) if condition == "CommPlan" else ()
    pomdp = KitchenPOMDP(task, comm_model, human_model, discount=cfg["discount"], messages=messages)
    # a message must beat the default (silent) action by `message_margin`, a task action by
    # `prefer_default`: a message's cost is certain, its gain a K-scenario estimate
    margin = [cfg["prefer_default"]] * len(ROBOT_ACTIONS) + [cfg["message_margin"]] * len(messages)
    solver = Despot(pomdp, n_scenarios=cfg["scenarios"], depth=cfg["depth"], lam=cfg["lam"],
                    xi=cfg["xi"], rollout_depth=0, prefer_default=cfg["prefer_default"],
                    action_margin=margin)
    kw = dict(budget=cfg["budget"], n_scenarios=cfg["scenarios"])
    if condition == "Hand-crafted":
        return HandCrafted(condition, pomdp, solver, ambiguity=cfg["ambiguity"],
                           ask_once=cfg["ask_once"], inform_once=cfg["inform_once"], **kw)
    return PlannedPolicy(condition, pomdp, solver, oracle=condition == "Oracle", **kw)
