"""`MoversRobotSettings`: a Movers condition's robot, as a protocol's `[planner]` and
`[human_model]` give it; `record()` is what a log's `planner_settings` says of it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from planner.movers.human_model import HumanModelParams
from planner.solver.settings import DespotSettings


@dataclass(frozen=True)
class MoversRobotSettings:
    despot: DespotSettings = field(default_factory=DespotSettings)
    ambiguity: float = 0.5  # Hand-crafted asks when max Pr(x_H) is below it
    prefer_default: float = 0.0  # a task action must beat the default robot's by this
    message_margin: float = 0.0  # a message must beat the default action by this
    human_model: HumanModelParams = field(default_factory=HumanModelParams)

    def record(self) -> dict:
        d = self.despot
        return {
            "domain": "movers",
            "K": d.K,
            "D": d.D,
            "lam": d.lam,
            "xi": d.xi,
            "budget": d.budget.record(),
            "ambiguity": self.ambiguity,
            "prefer_default": self.prefer_default,
            "message_margin": self.message_margin,
            "human_model": dataclasses.asdict(self.human_model),
        }
