"""The questionnaire scales of a study with people: each scale's per-participant score (the mean
of its items, reverse items reversed), its Cronbach's alpha over every questionnaire given, and
the same tests as the task measures (Friedman, pairwise Wilcoxon with Holm;
`analysis.report.analyze`), one per scale; beside them, every item and scale as ordinal answers
(cumulative logit, participant-clustered: `analysis.ordinal`; with ``analyze --model clmm`` also
the cumulative link mixed model, `analysis.clmm`: `add_clmm`). The scores are given: a study's come from its
manifest's answers and its own protocol's items (`commplan_study.runner.tables.questionnaire`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import pandas as pd

from analysis.errors import BadInput

from analysis import clmm, ordinal, stats
from analysis.trials import Trials


@dataclass
class QuestionnaireResult:
    scales: dict[str, list[str]]  # scale -> its item ids
    alpha: dict[str, float]  # Cronbach's alpha per scale
    n_responses: int  # questionnaires given (participant x condition)
    scores: pd.DataFrame  # participant, condition, one column per scale
    analysis: object | None = None  # analysis.report.Analysis of the scales, if testable
    not_tested: str = ""  # why not, otherwise
    points: int = 7
    excluded: list[dict] = field(default_factory=list)
    ordinal: ordinal.OrdinalResult | None = None  # cumulative logit of every item and scale
    items: pd.DataFrame | None = None  # participant, condition, one column per item (reversed)
    clmm: clmm.ClmmResult | None = None  # the cumulative link mixed models (``add_clmm``)

    def to_json(self) -> dict:
        doc = {
            "points": self.points,
            "n_responses": self.n_responses,
            "scales": {s: {"items": ids, "alpha": self.alpha[s]} for s, ids in self.scales.items()},
            "scores": self.scores.to_dict("records"),
            "not_tested": self.not_tested,
        }
        if self.analysis is not None:
            tested = self.analysis.to_json()
            for s in self.scales:
                doc["scales"][s].update(tested["measures"][s])
            doc["n_participants"] = tested["n_participants"]
            doc["excluded"] = tested["excluded"]
        if self.ordinal is not None:
            doc["ordinal"] = self.ordinal.to_json()
        if self.clmm is not None:
            doc["clmm"] = self.clmm.to_json()
        return doc


def analyze_scores(
    scores: pd.DataFrame,
    items: pd.DataFrame,
    scales: dict[str, list[str]],
    conditions: list[str],
    *,
    points: int = 7,
    source: str = "questionnaires",
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> QuestionnaireResult:
    """The questionnaire result of per-participant scale `scores` (participant, condition, one
    column per scale) and the reverse-scored `items` they are the means of (one column per item;
    `scales` maps a scale to its item columns); `hypotheses`: the protocol's contrasts, which the
    ordinal models test (None: `mixed.contrasts_to_test`'s)."""
    from analysis.report import analyze

    alpha = {s: stats.cronbach_alpha(items[ids].to_numpy()) for s, ids in scales.items()}
    result = QuestionnaireResult(
        scales=scales,
        alpha=alpha,
        n_responses=len(items),
        scores=scores,
        points=points,
        items=items,
    )
    known = scores[scores["condition"].isin(conditions)]
    try:
        result.analysis = analyze(
            Trials(table=known.reset_index(drop=True), source=source),
            list(scales),
            order_check=False,
        )
    except BadInput as exc:  # e.g. one participant so far: the scores, no test yet
        result.not_tested = str(exc)
    if known["participant"].nunique() >= 2:  # clusters: at least two participants
        result.ordinal = ordinal.analyze(items, scales, conditions, hypotheses)
    return result


def add_clmm(
    result: QuestionnaireResult,
    conditions: list[str],
    nagq: int = clmm.NAGQ,
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> None:
    """The cumulative link mixed model of every item and scale of ``result`` (``analyze --model
    clmm``), where at least two participants answered; its contrasts ``hypotheses``'."""
    known = result.items[result.items["condition"].isin(conditions)]
    if known["participant"].nunique() >= 2:
        result.clmm = clmm.analyze(result.items, result.scales, conditions, nagq, hypotheses)
