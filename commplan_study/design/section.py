"""The base of every protocol table, and the part of `[task]` and `[human_model]` every domain
shares.

Apart from `design.protocol` so that a domain's own tables (`domains/NAME/schema.py`) build on
them without importing the protocol that reads them.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field


class Section(BaseModel):
    # strict: a TOML string "3" where a number belongs is a typo, not something to coerce
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TaskSectionBase(Section):
    """`[task]`: which domain the study's task is (`commplan_study.domains`), and the length of a
    step; a domain's own task settings extend it (the kitchen's: `domains.kitchen.schema`)."""

    domain: str = "kitchen"
    timestep_s: float = Field(gt=0)


Probability = Annotated[float, Field(ge=0.0, le=1.0)]  # a probability field


class HumanModelSectionBase(Section):
    """`[human_model]`: what the robot believes about the human (planner side, Sec. 6.2-6.3):
    compliance to command p_c1 and to inform p_c2, responsivity p_r, truthfulness p_t,
    anticipatory sharing p_a. Not the simulated participants: those are `population`. A
    domain's own settings of its model extend it (the kitchen's: `domains.kitchen.schema`)."""

    p_c1: Probability
    p_c2: Probability
    p_r: Probability
    p_t: Probability
    p_a: Probability
    # the pace she is believed to lose while a message is spoken, priced as a cost of the message;
    # 0: the paper's model, which has no such loss
    listen_slowdown: float = Field(default=0.0, ge=0, le=1)
    # the interim model file (from `learn`), relative to the protocol's folder; none: the embedded one
    model: str | None = None
