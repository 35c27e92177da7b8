"""A trial table -> everything ``analyze`` reports: descriptives, tests, order check, exclusions.

:func:`analyze` is the one place where the statistics are computed; tables, figures and the
Analysis JSON (ARCHITECTURE.md) only render its result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from commplan_study.errors import BadInput

from analysis import stats
from analysis.trials import Trials

#: tested by default (the paper's Sec. 8); Table 1 adds the number of robot communications
DEFAULT_MEASURES = ("shared_reward", "task_time_s")
TABLE1_MEASURES = ("shared_reward", "task_time_s", "n_robot_comm")


@dataclass
class MeasureResult:
    means: pd.DataFrame  # long: participant, condition, value (per-participant means)
    summary: pd.DataFrame  # stats.describe
    friedman: pd.DataFrame | None = None
    pairwise: pd.DataFrame | None = None
    order_effect: pd.DataFrame | None = None
    excluded: list[dict] = field(default_factory=list)


@dataclass
class Analysis:
    source: str
    conditions: list[str]
    n_participants: int
    excluded: list[dict]
    excluded_trials: pd.DataFrame
    measures: dict[str, MeasureResult]  # tested measures
    table1: dict[str, MeasureResult]  # descriptives of the Table 1 columns
    questionnaire: object | None = None  # analysis.questionnaire.QuestionnaireResult

    def to_json(self) -> dict:
        """The Analysis JSON of ARCHITECTURE.md (plus ``excluded_trials`` and ``order_effect``)."""
        measures = {}
        for name, res in self.measures.items():
            summary = {row["condition"]: {k: row[k] for k in ("n", "mean", "se", "sd", "median")}
                       for row in res.summary.to_dict("records")}
            f = res.friedman.to_dict("records")[0]
            entry = {
                "summary": summary,
                "friedman": {k: f[k] for k in ("n", "chi2", "df", "p", "kendall_w")},
                "pairwise": res.pairwise[["a", "b", "n", "n_nonzero", "V", "p", "p_holm",
                                          "method", "z", "r", "rbc"]].to_dict("records"),
                "excluded": res.excluded,
            }
            if res.order_effect is not None:
                entry["order_effect"] = res.order_effect.to_dict("records")[0]
            measures[name] = entry
        doc = {"source": self.source, "conditions": self.conditions,
               "n_participants": self.n_participants, "excluded": self.excluded,
               "excluded_trials": self.excluded_trials.to_dict("records"),
               "measures": measures}
        if self.questionnaire is not None:
            doc["questionnaire"] = self.questionnaire.to_json()
        return _plain(doc)


def _plain(obj):
    """JSON-safe: numpy scalars -> Python, NaN/inf -> null (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or obj is pd.NA or obj is pd.NaT:
        return None
    return obj


def default_measures(trials: Trials) -> list[str]:
    available = trials.measures
    chosen = [m for m in DEFAULT_MEASURES if m in available]
    # a CSV from another study: test what it measures
    return chosen or available


def analyze(trials: Trials, measures: list[str] | None = None,
            order_check: bool = True) -> Analysis:
    """Per-participant means, Friedman, pairwise Wilcoxon (Holm) and the order check.

    Raises ``BadInput`` when there is nothing to test: fewer than two conditions, fewer than two
    participants with every condition, or an unknown measure.
    """
    source = trials.source
    table = trials.table
    available = trials.measures
    measures = list(dict.fromkeys(measures or default_measures(trials)))
    for m in measures:
        if m not in table.columns:
            raise BadInput(f"{source}: no measure '{m}' (available: {', '.join(available)})")
        if m not in available:
            raise BadInput(f"{source}: field '{m}' is not a numeric measure")
    conditions = trials.conditions
    if len(conditions) < 2:
        raise BadInput(f"{source}: field 'condition': need at least 2 conditions, found "
                       f"{len(conditions)} ({', '.join(conditions) or 'none'})")

    excluded, table = _complete_participants(table, trials.excluded, conditions)
    n_participants = table["participant"].nunique()
    if n_participants < 2:
        raise BadInput(f"{source}: field 'participant': need at least 2 participants with every "
                       f"condition ({', '.join(conditions)}), found {n_participants}")

    results = {}
    for m in measures:
        res = _describe(table, m, conditions)
        if res.means["participant"].nunique() < 2:
            raise BadInput(f"{source}: field '{m}': need values for at least 2 participants in "
                           "every condition")
        res.friedman = stats.friedman(res.means, dv=m, within="condition", subject="participant")
        res.pairwise = stats.pairwise_wilcoxon(res.means, dv=m, within="condition",
                                               subject="participant", order=conditions)
        if order_check and "position" in table and table["position"].notna().any():
            res.order_effect = stats.order_effect(table, m)
        results[m] = res
        excluded.extend({**e, "measure": m} for e in res.excluded)

    table1_names = [m for m in TABLE1_MEASURES if m in available] or measures
    table1 = {m: results[m] if m in results else _describe(table, m, conditions)
              for m in table1_names}
    return Analysis(source=source, conditions=conditions, n_participants=n_participants,
                    excluded=excluded, excluded_trials=trials.excluded, measures=results,
                    table1=table1)


def _describe(table: pd.DataFrame, measure: str, conditions: list[str]) -> MeasureResult:
    means, excluded = stats.participant_means(table, measure, conditions)
    summary = stats.describe(means, measure, "condition", order=conditions)
    return MeasureResult(means=means, summary=summary, excluded=excluded)


def _complete_participants(table: pd.DataFrame, excluded_trials: pd.DataFrame,
                           conditions: list[str]) -> tuple[list[dict], pd.DataFrame]:
    """Drop participants without a usable trial of every condition, saying why."""
    excluded = []
    have = table.groupby("participant", sort=False)["condition"].agg(set)
    participants = list(pd.unique(pd.concat([table["participant"],
                                             excluded_trials.get("participant", pd.Series())])))
    for participant in participants:
        missing = [c for c in conditions if c not in have.get(participant, set())]
        if not missing:
            continue
        reason = f"no usable trial of condition {', '.join(missing)}"
        if len(excluded_trials):
            # why the trials of the missing conditions were not usable; training never counts
            mine = excluded_trials[(excluded_trials["participant"] == participant)
                                   & excluded_trials["condition"].isin(missing)
                                   & (excluded_trials["reason"] != "training")]
            if len(mine):
                reason += f" ({', '.join(sorted(set(mine['reason'])))})"
        excluded.append({"participant": participant, "reason": reason})
    dropped = {e["participant"] for e in excluded}
    return excluded, table[~table["participant"].isin(dropped)].reset_index(drop=True)
