"""The base of every protocol table, and the part of `[task]` every domain shares.

Apart from `design.protocol` so that a domain's own tables (`domains/NAME/schema.py`) build on
them without importing the protocol that reads them.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Section(BaseModel):
    # strict: a TOML string "3" where a number belongs is a typo, not something to coerce
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TaskSectionBase(Section):
    """`[task]`: which domain the study's task is (`commplan_study.domains`), and the length of a
    step; a domain's own task settings extend it (the kitchen's: `domains.kitchen.schema`)."""

    domain: str = "kitchen"
    timestep_s: float = Field(gt=0)
