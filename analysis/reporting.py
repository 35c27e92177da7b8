"""The participants paragraph of a paper, from the demographic form's answers: counts of every
choice of every field, and for an ordered choice such as the age group its median and range
(the paper: "15 participants (5 male, 10 female, median age 26 years), six with prior
experience with robots"). Given tables: the study package reads them (`runner.appendix`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

#: an answer that is no value of an ordered field (left out of its median and range)
NOT_SAID = ("Prefer not to say", "Prefer to self-describe", "")


def choice_counts(answers: pd.DataFrame, field: str, choices: list[str]) -> dict[str, int]:
    """How many participants gave each choice of ``field`` (in the form's order), and how many
    did not answer (``no answer``)."""
    values = answers[field] if field in answers else pd.Series([None] * len(answers))
    out = {c: int((values == c).sum()) for c in choices}
    out["no answer"] = int(values.isna().sum() + (~values.isna() & ~values.isin(choices)).sum())
    return out


def ordered_median(answers: pd.DataFrame, field: str, choices: list[str]) -> dict:
    """Median and range of an ordered choice (its choices in order; :data:`NOT_SAID` left out):
    the median is the choice at the lower middle (``np.median`` of the indices, rounded
    down, so that it is a choice someone gave), with the n it is of."""
    ordered = [c for c in choices if c not in NOT_SAID]
    idx = (
        answers[field].map({c: i for i, c in enumerate(ordered)}).dropna().to_numpy(int)
        if field in answers
        else np.array([], dtype=int)
    )
    if not idx.size:
        return {"n": 0, "median": None, "low": None, "high": None}
    return {
        "n": int(idx.size),
        "median": ordered[int(np.floor(np.median(idx)))],
        "low": ordered[int(idx.min())],
        "high": ordered[int(idx.max())],
    }


__all__ = ["choice_counts", "ordered_median", "NOT_SAID"]
