"""A trial table -> everything ``analyze`` reports: descriptives, tests, order check, exclusions.

:func:`analyze` is the one place where the statistics are computed; tables, figures and the
Analysis JSON (ARCHITECTURE.md) only render its result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis.errors import BadInput

from analysis import bootstrap, glmm, mixed, stats
from analysis.trials import FLUENCY_FIELDS, Trials

#: tested by default (the paper's Sec. 8); Table 1 adds the number of robot communications
DEFAULT_MEASURES = ("shared_reward", "task_time_s")
TABLE1_MEASURES = ("shared_reward", "task_time_s", "n_robot_comm")
#: the fewest participants (with every condition) the Friedman and Wilcoxon tests are defined
#: for; a pilot with fewer gets its descriptives, and each measure says why it was not tested
MIN_TESTED = 2


@dataclass
class MeasureResult:
    means: pd.DataFrame  # long: participant, condition, value (per-participant means)
    summary: pd.DataFrame  # stats.describe
    friedman: pd.DataFrame | None = None
    pairwise: pd.DataFrame | None = None
    order_effect: pd.DataFrame | None = None
    excluded: list[dict] = field(default_factory=list)
    lmm: mixed.LmmResult | None = None  # the trial-level mixed model (``analyze --model lmm``)
    not_tested: str = ""  # why there are no tests (too few participants), if there are none

    @property
    def tested(self) -> bool:
        return self.friedman is not None

    @property
    def n(self) -> int:
        """Participants with a value in every condition (those the tests and Table 1 use)."""
        return int(self.means["participant"].nunique())


#: the columns an effect size's interval adds to ``friedman`` and ``pairwise``
CI_COLUMNS = {
    "kendall_w": ("kendall_w_ci_low", "kendall_w_ci_high"),
    "r": ("r_ci_low", "r_ci_high"),
    "rbc": ("rbc_ci_low", "rbc_ci_high"),
}


@dataclass
class Analysis:
    source: str
    conditions: list[str]
    n_participants: int
    excluded: list[dict]  # participants, with the reason (and the measure, if only one)
    excluded_trials: pd.DataFrame  # every trial of the source not analysed, with the reason
    measures: dict[str, MeasureResult]  # tested measures
    table1: dict[str, MeasureResult]  # descriptives of the Table 1 columns
    n_trials: int = 0  # in the source
    n_trials_analysed: int = 0
    censored: pd.DataFrame = field(default_factory=pd.DataFrame)  # trials that hit max_steps
    keep_censored: bool = False
    completion_known: bool = False
    seed: int = 0
    questionnaire: object | None = None  # analysis.questionnaire.QuestionnaireResult, if any
    warnings: list[str] = field(default_factory=list)  # e.g. simulated and live people pooled
    # ``analyze --model glmm``: the Poisson GLMM of each count (glmm.CountResult), and the
    # counts it could not fit, with why
    counts: dict = field(default_factory=dict)
    counts_failed: list[dict] = field(default_factory=list)

    @property
    def n_everybody(self) -> int:
        """Participants in the source, analysed or excluded."""
        return self.n_participants + len(
            {e["participant"] for e in self.excluded if "measure" not in e}
        )

    def to_json(self) -> dict:
        """The Analysis JSON (``stats.json``, ``analyze --json``): per measure the summary with
        quartiles, the Friedman and pairwise tests with effect-size intervals and R's warnings,
        the order effect; the exclusions, ``excluded_trials`` and ``censored``."""
        measures = {}
        for name, res in self.measures.items():
            summary = {
                row["condition"]: {
                    k: row[k] for k in ("n", "mean", "se", "sd", "median", "q1", "q3")
                }
                for row in res.summary.to_dict("records")
            }
            if not res.tested:
                measures[name] = {
                    "summary": summary,
                    "friedman": None,
                    "pairwise": [],
                    "excluded": res.excluded,
                    "not_tested": res.not_tested,
                }
                continue
            f = res.friedman.to_dict("records")[0]
            pairwise = []
            for row in res.pairwise.to_dict("records"):
                entry = {
                    k: row[k]
                    for k in (
                        "a",
                        "b",
                        "n",
                        "n_nonzero",
                        "V",
                        "p",
                        "p_holm",
                        "method",
                        "z",
                        "r",
                        "rbc",
                        "warnings",
                    )
                }
                entry.update({f"{k}_ci": _ci(row, k) for k in ("r", "rbc")})
                pairwise.append(entry)
            entry = {
                "summary": summary,
                "friedman": {
                    **{k: f[k] for k in ("n", "chi2", "df", "p", "kendall_w")},
                    "kendall_w_ci": _ci(f, "kendall_w"),
                },
                "pairwise": pairwise,
                "excluded": res.excluded,
            }
            if res.order_effect is not None:
                entry["order_effect"] = res.order_effect.to_dict("records")[0]
            if res.lmm is not None:
                entry["lmm"] = res.lmm.to_json()
            measures[name] = entry
        doc = {
            "source": self.source,
            "conditions": self.conditions,
            "n_participants": self.n_participants,
            "excluded": self.excluded,
            "n_trials": self.n_trials,
            "n_trials_analysed": self.n_trials_analysed,
            "excluded_trials": self.excluded_trials.to_dict("records"),
            "censored": {"kept": self.keep_censored, "trials": self.censored.to_dict("records")},
            "bootstrap": {"method": bootstrap.METHOD, "seed": self.seed},
            "measures": measures,
            "warnings": list(self.warnings),
        }
        if self.counts or self.counts_failed:
            doc["counts"] = {m: res.to_json() for m, res in self.counts.items()}
            doc["counts_not_fitted"] = list(self.counts_failed)
        if self.questionnaire is not None:
            doc["questionnaire"] = self.questionnaire.to_json()
        return _plain(doc)


def _ci(row: dict, effect: str) -> dict:
    low, high = CI_COLUMNS[effect]
    return {"low": row[low], "high": row[high]}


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


def measures_to_test(trials: Trials, requested: list[str] | None, fluency: bool) -> list[str]:
    """The measures asked for (default: :func:`default_measures`), plus Hoffman's fluency
    measures when ``fluency``."""
    chosen = list(requested or default_measures(trials))
    return list(dict.fromkeys(chosen + (list(FLUENCY_FIELDS) if fluency else [])))


#: the models ``analyze --model`` fits beside the rank tests: the linear mixed model of each
#: tested measure, the Poisson GLMM of each count, the cumulative link mixed model of each
#: questionnaire item and scale (fitted where the questionnaires are: `questionnaire.add_clmm`)
MODELS = ("lmm", "glmm", "clmm")


def analyze(
    trials: Trials,
    measures: list[str] | None = None,
    order_check: bool = True,
    seed: int = 0,
    model: str | list[str] | None = None,
    ddf: str = mixed.DDF[0],
    margins: dict[str, float] | None = None,
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> Analysis:
    """Per-participant means, Friedman, pairwise Wilcoxon (Holm), bootstrap intervals of the
    effect sizes (``seed`` seeds them) and the order check, on the participants with every
    condition (complete cases); with ``model`` ``"lmm"`` (or a list of :data:`MODELS`) also
    the trial-level linear mixed model of each tested measure on every analysable trial
    (:func:`analysis.mixed.lmm`: t tests with ``ddf`` degrees of freedom; a TOST of each
    contrast where ``margins`` gives the measure's equivalence margin), with ``"glmm"`` the
    Poisson GLMM of each count (:func:`analysis.glmm.counts`), on every analysable trial too.
    The models' contrasts are ``hypotheses`` (a protocol's, {name: (A, B)}; None, a table read
    alone: :func:`analysis.mixed.contrasts_to_test`'s).

    With fewer than ``MIN_TESTED`` participants with every condition (a pilot of one), the
    measures get their descriptives and no tests, each saying why (``not_tested``). Trials of
    different human sources (simulated, recorded, live) pooled in one analysis are warned about
    (``warnings``), naming each source's participants.

    Raises ``BadInput`` when there is nothing to describe: fewer than two conditions, no
    participant with every condition, or an unknown measure.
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
    models = [model] if isinstance(model, str) else list(model or [])
    for name in models:
        if name not in MODELS:
            raise BadInput(f"model: expected one of {', '.join(MODELS)}, not {name!r}")
    if ddf not in mixed.DDF:
        raise BadInput(f"ddf: expected one of {', '.join(mixed.DDF)}, not {ddf!r}")
    margins = dict(margins or {})
    conditions = trials.conditions
    if len(conditions) < 2:
        raise BadInput(
            f"{source}: field 'condition': need at least 2 conditions, found "
            f"{len(conditions)} ({', '.join(conditions) or 'none'})"
        )

    every_trial = table  # the mixed models' trials: every analysable one, missing at random
    excluded, table, excluded_trials = _complete_participants(
        table, trials.excluded, conditions, trials.excluded_participants
    )
    n_participants = table["participant"].nunique()
    if n_participants < 1:
        raise BadInput(
            f"{source}: field 'participant': need a participant with every "
            f"condition ({', '.join(conditions)}), found none"
        )

    results = {}
    # one stream per tested measure, in order: a measure's intervals do not depend on the others
    streams = np.random.SeedSequence(seed).spawn(len(measures))
    for m, stream in zip(measures, streams):
        res = _describe(table, m, conditions)
        if res.n < MIN_TESTED:
            res.not_tested = (
                f"not tested: {res.n} participant{'' if res.n == 1 else 's'} "
                f"{'has' if res.n == 1 else 'have'} values in every condition, "
                f"and the Friedman and Wilcoxon tests need at least {MIN_TESTED}"
            )
            results[m] = res
            excluded.extend({**e, "measure": m} for e in res.excluded)
            continue
        res.friedman = stats.friedman(res.means, dv=m, within="condition", subject="participant")
        res.pairwise = stats.pairwise_wilcoxon(
            res.means, dv=m, within="condition", subject="participant", order=conditions
        )
        _effect_intervals(res, m, conditions, np.random.default_rng(stream))
        if order_check and "position" in table and table["position"].notna().any():
            res.order_effect = mixed.order_effect(every_trial, m, ddf)
        if "lmm" in models:
            try:
                res.lmm = mixed.lmm(
                    every_trial,
                    m,
                    conditions,
                    ddf=ddf,
                    margin=margins.get(m),
                    hypotheses=hypotheses,
                )
            except np.linalg.LinAlgError as exc:
                raise BadInput(
                    f"{source}: field '{m}': the mixed model cannot be fitted ({exc})"
                ) from None
        results[m] = res
        excluded.extend({**e, "measure": m} for e in res.excluded)

    counts, counts_failed = {}, []
    if "glmm" in models:
        for m in [c for c in glmm.COUNT_MEASURES if c in every_trial.columns]:
            try:
                counts[m] = glmm.counts(every_trial, m, conditions, hypotheses=hypotheses)
            except (ValueError, np.linalg.LinAlgError) as exc:
                counts_failed.append({"measure": m, "reason": str(exc)})

    table1_names = [m for m in TABLE1_MEASURES if m in available] or measures
    table1 = {
        m: results[m] if m in results else _describe(table, m, conditions) for m in table1_names
    }
    for m, res in table1.items():  # a Table 1 column that lost a participant says whom
        if m not in results:
            excluded.extend({**e, "measure": m} for e in res.excluded)
    return Analysis(
        source=source,
        conditions=conditions,
        n_participants=n_participants,
        excluded=excluded,
        excluded_trials=excluded_trials,
        measures=results,
        table1=table1,
        n_trials=trials.n_trials,
        n_trials_analysed=len(table),
        censored=trials.censored,
        keep_censored=trials.keep_censored,
        completion_known=trials.completion_known,
        seed=seed,
        warnings=source_warnings(table),
        counts=counts,
        counts_failed=counts_failed,
    )


def source_warnings(table: pd.DataFrame) -> list[str]:
    """A warning when the analysed trials come from more than one human source (simulated,
    recorded, live: the manifest's `human_source`), naming each source's participants."""
    if "human_source" not in table.columns:
        return []
    sources = table["human_source"].fillna("unknown").astype(str)
    if sources.nunique() < 2:
        return []
    who = {
        src: sorted(pd.unique(table.loc[sources == src, "participant"]))
        for src in sorted(sources.unique())
    }
    named = "; ".join(f"{src}: {', '.join(ps)}" for src, ps in who.items())
    return [
        f"the analysed trials pool human sources ({named}); simulated and live people are "
        "different populations, so analyse them apart unless pooling is meant"
    ]


def _effect_intervals(
    res: MeasureResult, measure: str, conditions: list[str], rng: np.random.Generator
) -> None:
    """Add the bootstrap intervals of W, r and rbc (columns :data:`CI_COLUMNS`)."""
    wide = res.means.pivot(index="participant", columns="condition", values=measure)
    wide = wide.reindex(columns=conditions)
    idx = bootstrap.resample_indices(len(wide), rng)
    w = bootstrap.interval(bootstrap.kendall_w(wide.to_numpy(dtype=float), idx))
    res.friedman[list(CI_COLUMNS["kendall_w"])] = [[w["low"], w["high"]]]
    for i, row in res.pairwise.iterrows():
        d = (wide[row["a"]] - wide[row["b"]]).to_numpy(dtype=float)
        for effect, samples in zip(("r", "rbc"), bootstrap.signed_rank_effects(d, idx)):
            ci = bootstrap.interval(samples)
            low, high = CI_COLUMNS[effect]
            res.pairwise.loc[i, low], res.pairwise.loc[i, high] = ci["low"], ci["high"]


def _describe(table: pd.DataFrame, measure: str, conditions: list[str]) -> MeasureResult:
    means, excluded = stats.participant_means(table, measure, conditions)
    summary = stats.describe(means, measure, "condition", order=conditions)
    return MeasureResult(means=means, summary=summary, excluded=excluded)


PARTICIPANT_EXCLUDED = "participant excluded"


def _complete_participants(
    table: pd.DataFrame,
    excluded_trials: pd.DataFrame,
    conditions: list[str],
    by_rule: list[dict] = (),
) -> tuple[list[dict], pd.DataFrame, pd.DataFrame]:
    """Drop participants without a usable trial of every condition, saying why; their usable
    trials join the excluded trials, so that every trial is analysed or listed with a reason.
    `by_rule`: participants the source's own rules left out already (`Trials`), listed first
    with their reason."""
    excluded = [dict(e) for e in by_rule]
    ruled = {e["participant"] for e in by_rule}
    have = table.groupby("participant", sort=False)["condition"].agg(set)
    participants = list(
        pd.unique(
            pd.concat([table["participant"], excluded_trials.get("participant", pd.Series())])
        )
    )
    for participant in participants:
        missing = [c for c in conditions if c not in have.get(participant, set())]
        if not missing or participant in ruled:
            continue
        reason = f"no usable trial of condition {', '.join(missing)}"
        if len(excluded_trials):
            # why the trials of the missing conditions were not usable; training never counts
            mine = excluded_trials[
                (excluded_trials["participant"] == participant)
                & excluded_trials["condition"].isin(missing)
                & (excluded_trials["reason"] != "training")
            ]
            if len(mine):
                reason += f" ({', '.join(sorted(set(mine['reason'])))})"
        excluded.append({"participant": participant, "reason": reason})
    dropped = table["participant"].isin({e["participant"] for e in excluded})
    others = table.loc[dropped, [c for c in excluded_trials.columns if c in table.columns]]
    others = others.assign(reason=PARTICIPANT_EXCLUDED)
    all_excluded = (
        pd.concat([excluded_trials, others], ignore_index=True)
        if len(others)
        else excluded_trials.reset_index(drop=True)
    )
    return excluded, table[~dropped].reset_index(drop=True), all_excluded
