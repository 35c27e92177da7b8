"""The settings of a condition's robot: DESPOT's (`planner.solver.settings.DespotSettings`), the
discount, the root's margins, the Hand-crafted rules' switches and the robot's model of the human.

One dataclass, read from a protocol's `[planner]` (with `[planner.cost]`) and `[human_model]` sections
(`design.protocol.Protocol.planner_settings`), given to `conditions.make_policy`, and written to
each trial log's metadata as `record()` (the log's `planner_settings`, whose key names are those
of the first logs: `scenarios` for K, `depth` for D, `ambiguity` for the Hand-crafted threshold).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from collections.abc import Mapping

from planner.kitchen.comm import CommCost
from planner.kitchen.human_model import HumanModelParams
from planner.solver.settings import Budget, DespotSettings


@dataclass(frozen=True)
class RobotSettings:
    # K = 500, D = 90 and the effort of 300 trials per decision (what a 0.3 s search reaches on
    # the project's 2-core machine: the median over a trial's decisions, `bench planner`)
    despot: DespotSettings = field(default_factory=DespotSettings)
    discount: float = 1.0  # gamma, the task MMDP's (Sec. 7)
    prefer_default: float = 0.5  # a task action must beat the default (silent) action by this
    message_margin: float = 0.5  # CommPlan: a message must beat the default action by this
    ambiguity: float = 0.35  # Hand-crafted: ask when max Pr(x_H) is below this (Sec. 8)
    ask_once: bool = False  # Hand-crafted: ask at most once a trial
    inform_once: bool = False  # Hand-crafted: announce each activity once a trial
    # the robot's model of the human's compliance and response (None: HumanModelParams(), and
    # the record does not name them, as a trial run without a protocol never did)
    human_model: HumanModelParams | None = None
    # CommPlan's price of communication (a protocol's [planner.cost]); None: the study's reward
    # (the trial's comm model) prices it, as the paper's robot, and the record does not name it
    cost: CommCost | None = None

    def record(self) -> dict:
        """The log's `planner_settings`."""
        d = self.despot
        out = {
            "scenarios": d.K,
            "depth": d.D,
            "lam": d.lam,
            "xi": d.xi,
            "discount": self.discount,
            "budget": d.budget.record(),
            "ambiguity": self.ambiguity,
            "prefer_default": self.prefer_default,
            "message_margin": self.message_margin,
            "ask_once": self.ask_once,
            "inform_once": self.inform_once,
        }
        if self.human_model is not None:
            out["human_model"] = dataclasses.asdict(self.human_model)
        if self.cost is not None:
            out["cost"] = self.cost.record()
        return out

    @classmethod
    def from_record(cls, record: Mapping) -> "RobotSettings":
        """The settings of a (possibly partial) `record()`: what is not given is the default."""
        r = dict(record)
        unknown = set(r) - set(cls().record()) - {"human_model", "cost"}
        if unknown:
            raise ValueError(f"unknown planner setting(s) {', '.join(sorted(unknown))}")
        budget = r.pop("budget", None)
        despot = {
            k: r.pop(v)
            for k, v in (("K", "scenarios"), ("D", "depth"), ("lam", "lam"), ("xi", "xi"))
            if v in r
        }
        if budget is not None:
            if set(budget) not in ({"trials"}, {"time_s"}):
                raise ValueError(f"budget must be {{'trials': N}} or {{'time_s': S}}, got {budget}")
            despot["budget"] = Budget(**budget)
        hm = r.pop("human_model", None)
        cost = r.pop("cost", None)
        return cls(
            despot=DespotSettings(**despot),
            human_model=None if hm is None else HumanModelParams(**hm),
            cost=None if cost is None else CommCost(**cost),
            **r,
        )
