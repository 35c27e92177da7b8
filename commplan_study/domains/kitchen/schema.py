"""The kitchen's protocol tables: `[task]` (its arm's speed), `[human_model]` (with its untrained
prior) and `[population]` (one distribution per parameter of the simulated person,
`domains.kitchen.simulated.Population`)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from pydantic import Field, create_model, field_validator

from commplan_study.design.section import HumanModelSectionBase, Section, TaskSectionBase
from commplan_study.domains.kitchen import simulated  # the population of simulated participants
from commplan_study.humans.distributions import AnyDistribution, FixedDist
from planner.kitchen.human_model import DEFAULT_UNTRAINED_PRIOR, UNTRAINED_PRIORS


class TaskSection(TaskSectionBase):
    """Task MMDP parameters a protocol may set (planner.kitchen.task.TaskParams)."""

    # the arm's speed: steps per waypoint of its path (planner.kitchen.task.TaskParams); 1: the old arm
    steps_per_waypoint: int = Field(default=1, ge=1, le=10)


class HumanModelSection(HumanModelSectionBase):
    """The robot's model of her (planner.kitchen.human_model.HumanModelParams)."""

    # how the interim model's rows that no demonstration reached are read (planner.kitchen.
    # human_model, UNTRAINED_PRIORS): "uniform" as learned, "landmark" the landmark-guided model
    untrained_prior: Literal[UNTRAINED_PRIORS] = DEFAULT_UNTRAINED_PRIOR


# --- the simulated population: one distribution per simulated.ParticipantParams field ------------


def _check_distribution(cls, d, info):
    lo, hi = d.support()
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError("bounds must be finite")
    if lo > hi:
        raise ValueError(f"need low <= high, got low={lo} high={hi}")
    # the values it draws, and the range a sensitivity analysis sweeps it over, alike
    for what, (a, b) in (("the distribution", (lo, hi)), ("range", d.range or (lo, hi))):
        if info.field_name in simulated.ParticipantParams.NON_NEGATIVE:  # steps, seconds, cells
            if a < 0:
                raise ValueError(f"must be >= 0, {what} reaches {a}")
        elif a < 0 or b > 1:
            raise ValueError(f"a probability: values must lie in [0, 1], {what} covers [{a}, {b}]")
    return d


POPULATION_FIELDS = [f.name for f in dataclasses.fields(simulated.Population)]
_OPTIONAL_FIELDS = (
    "hesitation",
    "misjudge",
    "occlusion",
    "intent_share",
    "resumption_lag_s",
    "breakpoint_lag_share",
    "breakpoint_window_s",
    "trust_loss",
)
# generated from simulated.Population so that a new participant parameter is asked for in
# every protocol at once, with no second list to keep in step. `preset = "model-response"` gives
# her the robot's model's compliance and response and no departures
# (simulated.Population.model_response); `preset = "mirror"` replaces her by the robot's complete
# model (domains.kitchen.model_sampled; `sweep` and `headroom`), whatever the distributions say.
PopulationSection = create_model(
    "PopulationSection",
    __base__=Section,
    __validators__={
        "_distribution": field_validator(*POPULATION_FIELDS)(classmethod(_check_distribution))
    },
    preset=(Literal["none", "model-response", "mirror"], "none"),
    **{name: (AnyDistribution, ...) for name in POPULATION_FIELDS if name not in _OPTIONAL_FIELDS},
    # the conflict parameters and the later costs of a message: absent, 0 (the participant
    # before them)
    **{name: (AnyDistribution, FixedDist(kind="fixed", value=0.0)) for name in _OPTIONAL_FIELDS},
)
