"""The questionnaire scales of a study with people: each scale's per-participant score (the mean
of its items, reverse items reversed; `commplan_study.design.questionnaire.scale_scores`), its
Cronbach's alpha over every questionnaire given, and the same tests as the task measures
(Friedman, pairwise Wilcoxon with Holm; `analysis.report.analyze`), one per scale.

The items and scales are those of the study's own protocol (`STUDY/protocol.toml`); answers come
from the manifest's table `answers`. A study without answers has no questionnaire result.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from commplan_study.errors import BadInput
from commplan_study.design.questionnaire import QuestionnaireSection, read_answers, scale_scores

from analysis import stats
from analysis.trials import Trials


@dataclass
class QuestionnaireResult:
    scales: dict[str, list[str]]      # scale -> its item ids
    alpha: dict[str, float]           # Cronbach's alpha per scale
    n_responses: int                  # questionnaires given (participant x condition)
    scores: pd.DataFrame              # participant, condition, one column per scale
    analysis: object | None = None    # analysis.report.Analysis of the scales, if testable
    not_tested: str = ""              # why not, otherwise
    points: int = 7
    excluded: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        doc = {"points": self.points, "n_responses": self.n_responses,
               "scales": {s: {"items": ids, "alpha": self.alpha[s]} for s, ids in self.scales.items()},
               "scores": self.scores.to_dict("records"), "not_tested": self.not_tested}
        if self.analysis is not None:
            tested = self.analysis.to_json()
            for s in self.scales:
                doc["scales"][s].update(tested["measures"][s])
            doc["n_participants"] = tested["n_participants"]
            doc["excluded"] = tested["excluded"]
        return doc


def _section(study: Path) -> QuestionnaireSection:
    from commplan_study.design.protocol import load_protocol
    from commplan_study.runner.directory import PROTOCOL_COPY

    path = study / PROTOCOL_COPY
    return load_protocol(path).questionnaire if path.is_file() else QuestionnaireSection()


def analyze_study(study: str | Path, conditions: list[str]) -> QuestionnaireResult | None:
    """The questionnaire result of a study directory, or None if it stored no questionnaire."""
    from analysis.report import analyze

    study = Path(study)
    from commplan_study.runner.manifest import MANIFEST

    rows = [r for r in read_answers(study / MANIFEST) if r["form"] == "questionnaire"]
    if not rows:
        return None
    section = _section(study)
    scores, items = scale_scores(section, rows)
    scales = {s: [i.id for i in its] for s, its in section.scales().items()}
    alpha = {s: stats.cronbach_alpha(items[ids].to_numpy()) for s, ids in scales.items()}
    result = QuestionnaireResult(scales=scales, alpha=alpha, n_responses=len(items),
                                 scores=scores, points=section.points)
    known = scores[scores["condition"].isin(conditions)]
    try:
        result.analysis = analyze(Trials(table=known.reset_index(drop=True),
                                         source=f"{study} (questionnaires)"),
                                  list(scales), order_check=False)
    except BadInput as exc:  # e.g. one participant so far: the scores, no test yet
        result.not_tested = str(exc)
    return result
