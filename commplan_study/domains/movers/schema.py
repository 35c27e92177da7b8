"""Movers' protocol tables: `[task]` (the carry lottery) and `[population]` (one distribution per
parameter of the simulated mover, `simulated.MoverPopulation`; a table left out is the
population's own, ranged and sourced)."""

from __future__ import annotations

import dataclasses
import math

from pydantic import Field, create_model, field_validator

from commplan_study.domains.movers import simulated
from commplan_study.design.section import HumanModelSectionBase, Section, TaskSectionBase
from commplan_study.humans.distributions import AnyDistribution


class TaskSection(TaskSectionBase):
    """Task MMDP parameters a protocol may set (planner.movers.task.MoversParams)."""

    # P(the robot's way) where the two movers' moves disagree while carrying (the lab's 0.5)
    lottery: float = Field(default=0.5, gt=0, lt=1)


HumanModelSection = HumanModelSectionBase  # the robot's model of her: the shared parameters


POPULATION_FIELDS = [f.name for f in dataclasses.fields(simulated.MoverPopulation)]


def _check_distribution(cls, d, info):
    lo, hi = d.support()
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"need finite low <= high, got low={lo} high={hi}")
    for what, (a, b) in (("the distribution", (lo, hi)), ("range", d.range or (lo, hi))):
        if info.field_name in simulated.MoverParams.NON_NEGATIVE:
            if a < 0:
                raise ValueError(f"must be >= 0, {what} reaches {a}")
        elif a < 0 or b > 1:
            raise ValueError(f"a probability: values must lie in [0, 1], {what} covers [{a}, {b}]")
    return d


PopulationSection = create_model(
    "MoversPopulationSection",
    __base__=Section,
    __validators__={
        "_distribution": field_validator(*POPULATION_FIELDS)(classmethod(_check_distribution))
    },
    **{
        name: (AnyDistribution, getattr(simulated.DEFAULT_POPULATION, name))
        for name in POPULATION_FIELDS
    },
)
