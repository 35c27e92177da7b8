"""A protocol's hypotheses (`[hypotheses]`): the one definition that `prereg` states, the mixed
models test (their contrasts: `analysis.mixed.lmm`, the Poisson and cumulative link models), the
TOST reads as equivalence, `prereg --predict` predicts and the results page judges.

    [hypotheses.H1]
    contrast = "CommPlan - Silent"            # A - B: two conditions the study runs
    measures = { shared_reward = "higher" }   # the measure(s) it is judged on, A's direction
    [hypotheses.H2]
    contrast = "CommPlan - Hand-crafted"
    measures = { shared_reward = "higher" }
    equivalence = true                        # its contrast also read as "equivalent within
                                              # +-margin" at [analysis] equivalence_margin

Without the table a protocol states the paper's (Sec. 8, `PAPER`: H1 CommPlan - Silent, H2
CommPlan - Hand-crafted, each on the shared reward, higher) over the conditions it runs: hri2020
and its relatives get H1 and H2, a protocol without Hand-crafted only H1. A stated table is taken
whole, and a hypothesis naming a condition the study does not run is refused (`check`). With
a fourth condition the contrasts are still these, never an unstated "last - other".

Every hypothesis's contrast is tested on each measure the analysis tests (the mixed model of
shared reward and task time alike); `measures` are those its support is judged on.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator


DIRECTIONS = ("higher", "lower")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def split_contrast(text: str) -> tuple[str, str]:
    """("A", "B") of "A - B" (condition names may hold "-", as Hand-crafted does)."""
    a, sep, b = text.partition(" - ")
    if not sep or not a.strip() or not b.strip() or " - " in b:
        raise ValueError(f'expected "A - B" (two conditions), got {text!r}')
    if a.strip() == b.strip():
        raise ValueError(f"{text!r} compares {a.strip()} with itself; expected two conditions")
    return a.strip(), b.strip()


class Hypothesis(BaseModel):
    """One named contrast "A - B", the measures it is judged on with A's expected direction, and
    whether its contrast is also read as an equivalence (TOST at `[analysis]`'s margin)."""

    # a protocol table's settings (design.protocol's sections: strict, no unknown key)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    contrast: str
    measures: dict[str, Literal["higher", "lower"]] = Field(min_length=1)
    equivalence: bool = False

    @field_validator("contrast")
    @classmethod
    def _contrast(cls, v: str) -> str:
        from commplan_study.vocabulary import CONDITIONS

        for name in split_contrast(v):
            if name not in CONDITIONS:
                raise ValueError(
                    f"unknown condition {name!r}; expected one of {', '.join(CONDITIONS)}"
                )
        return v

    @field_validator("measures")
    @classmethod
    def _measures(cls, v: dict[str, str]) -> dict[str, str]:
        from analysis.trials import FLUENCY_FIELDS, SUMMARY_MEASURES

        known = (*SUMMARY_MEASURES, *FLUENCY_FIELDS)
        for measure in v:
            if measure not in known:
                raise ValueError(f"{measure}: not a measure; expected one of {', '.join(known)}")
        return v

    @property
    def conditions(self) -> tuple[str, str]:
        return split_contrast(self.contrast)


#: the paper's hypotheses (Sec. 8): a robot that reasons about its communications (CommPlan)
#: gets a higher shared team reward than one that does not communicate (H1) and than one with a
#: developer's communication rules (H2); H2's contrast is the one read as equivalence too
PAPER = {
    "H1": Hypothesis(contrast="CommPlan - Silent", measures={"shared_reward": "higher"}),
    "H2": Hypothesis(
        contrast="CommPlan - Hand-crafted",
        measures={"shared_reward": "higher"},
        equivalence=True,
    ),
}


def check(stated: dict[str, Hypothesis], conditions: list[str] | None) -> None:
    """A stated table's names are plain and its hypotheses name only conditions the study runs
    (`conditions`; None: the study's own table is invalid, reported on its own): ValueError,
    which the protocol reports in one line as field hypotheses."""
    for name, h in stated.items():
        if not _NAME_RE.match(name):
            raise ValueError(f"{name!r} is not a plain name (letters, digits, '-', '_', '.')")
        for c in h.conditions if conditions is not None else ():
            if c not in conditions:
                raise ValueError(
                    f"{name}.contrast {h.contrast!r} names {c}, which the study does not run; "
                    f"expected conditions of study.conditions ({', '.join(conditions)})"
                )


def of_settings(settings) -> dict[str, Hypothesis]:
    """The hypotheses of a protocol's settings: its `[hypotheses]`, or the paper's over the
    conditions it runs (module doc)."""
    stated = getattr(settings, "hypotheses", None)
    if stated is not None:
        return dict(stated)
    run = set(settings.study.conditions)
    return {n: h for n, h in PAPER.items() if set(h.conditions) <= run}


def contrasts(hypotheses: dict[str, Hypothesis]) -> dict[str, tuple[str, str]]:
    """{name: (A, B)}: what `analysis` tests (it imports nothing of the study)."""
    return {n: h.conditions for n, h in hypotheses.items()}
