"""A study directory's tables for the analysis (which imports nothing of the study): the trial
table from the manifest's rows and the logs (`analysis.trials.Trials`), and the questionnaire
scores from its answers and its protocol (`analysis.questionnaire`).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.questionnaire import QuestionnaireResult, analyze_scores
from analysis.trials import FLUENCY_FIELDS, Trials, check_summary, fluency, from_csv, split
from commplan_study.design.protocol import load_protocol
from commplan_study.design.questionnaire import (
    QuestionnaireSection,
    attention_failures,
    scale_scores,
)
from commplan_study.errors import BadInput
from commplan_study.files import write_text
from commplan_study.log import SUMMARY_MEASURES
from commplan_study.runner.directory import PROTOCOL_COPY
from commplan_study.runner.manifest import (
    MANIFEST,
    read_answers,
    read_returned,
    read_trials,
    stored_forms,
)

FLUENCY_CACHE = ".fluency-cache.json"
#: the manifest's count of the arm's safety-stop steps of a trial (analysis.glmm's count)
STOP_STEPS = "stop_steps"


def load(path: str | os.PathLike, fluency: bool = False, keep_censored: bool = False) -> Trials:
    """A study directory or a tidy CSV file, whichever ``path`` is."""
    path = Path(path)
    if path.is_dir():
        return from_study(path, fluency=fluency, keep_censored=keep_censored)
    if path.is_file():
        return from_csv(path, keep_censored=keep_censored)
    raise BadInput(f"{path}: no such study directory or CSV file")


def from_study(
    path: str | os.PathLike, fluency: bool = False, keep_censored: bool = False
) -> Trials:
    """A study directory: the manifest ``study.sqlite`` (table ``trials``) and its logs.

    Summaries come from the manifest (``summary_json``), so reading the summaries of 10,000 trials
    takes seconds; a completed row without a stored summary falls back to
    ``commplan_study.log.read_summary`` on its log. With ``fluency=True`` every log's steps are
    read (``commplan_study.log.read_trial``), the stored summary is checked against the steps, and
    the fluency measures are cached by log sha256 in ``STUDY/results/.fluency-cache.json`` so that
    a second analysis reads no steps.

    A row left ``running`` by a driver that died (none holds the study now) is excluded as
    ``status interrupted``, not ``running``.
    """
    path = Path(path)
    manifest = path / MANIFEST
    if not manifest.is_file():
        raise BadInput(f"{path}: not a study directory (no {MANIFEST}) and not a CSV file")
    rows = read_trials(manifest)
    required = {
        "participant",
        "position",
        "condition",
        "repetition",
        "training",
        "log_path",
        "status",
        "summary_json",
    }
    missing = sorted(required - set(rows.columns))
    if missing:
        raise BadInput(f"{manifest}: table 'trials' lacks column(s) {', '.join(missing)}")

    rows["training"] = rows["training"].fillna(0).astype(int).astype(bool)
    from commplan_study.runner.integrity import driver_running

    if (rows["status"] == "running").any() and driver_running(path) is False:
        rows.loc[rows["status"] == "running", "status"] = "interrupted"
    records = []
    for row in rows.itertuples(index=False):
        rec = {
            "participant": str(row.participant),
            "condition": str(row.condition),
            "repetition": row.repetition,
            "position": row.position,
            "training": bool(row.training),
            "status": row.status,
            "log_path": row.log_path,
            "sha256": getattr(row, "sha256", None),
            "human_source": getattr(row, "human_source", None),
        }
        summary = None
        if row.status == "completed":
            summary = _stored_summary(row, manifest, path)
        rec["completed"] = bool(summary.get("completed", False)) if summary else False
        rec["steps"] = summary.get("steps") if summary else None
        for name in SUMMARY_MEASURES:
            value = summary.get(name) if summary else None
            rec[name] = float(value) if value is not None else np.nan
        stops = getattr(row, STOP_STEPS, None)  # the runner's count (runner.study.stop_steps)
        rec[STOP_STEPS] = float(stops) if summary and pd.notna(stops) else np.nan
        records.append(rec)
    df = pd.DataFrame.from_records(records)
    if df.empty:
        raise BadInput(f"{manifest}: field 'trials': the manifest lists no trials")
    for column in ("repetition", "position"):
        df[column] = pd.to_numeric(df[column], errors="coerce")

    trials = split(df, str(path), keep_censored)
    if trials.table.empty:
        counts = df["status"].value_counts().to_dict()
        described = ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
        raise BadInput(f"{manifest}: field 'status': no completed non-training trial ({described})")
    _leave_out(trials, rule_exclusions(path, rows))
    if trials.table.empty:
        who = "; ".join(f"{e['participant']}: {e['reason']}" for e in trials.excluded_participants)
        raise BadInput(
            f"{path / PROTOCOL_COPY}: field exclusions: every participant with a completed "
            f"trial is excluded ({who})"
        )
    if trials.table[STOP_STEPS].isna().any():  # an older study: not a count of every trial
        trials.table = trials.table.drop(columns=STOP_STEPS)
    if fluency:
        _add_fluency(trials.table, path)
    return trials


def rule_exclusions(study: str | Path, rows=None) -> list[dict]:
    """The participants the protocol's `[exclusions]` rules leave out of every test, in order:
    {participant, reason} (each rule she meets, with its figures, and the rule's name).
    `rows`: table `trials` as read (read here when None)."""
    study = Path(study)
    path = study / PROTOCOL_COPY
    if not path.is_file():
        return []
    protocol = load_protocol(path)
    rules = protocol.settings.exclusions
    manifest = study / MANIFEST
    if rows is None:
        rows = read_trials(manifest)
    reasons: dict[str, list[str]] = {}
    if rules.returned:
        for p, r in read_returned(manifest).items():
            how = "quit the study on her page" if r["how"] == "page" else "returned on the panel"
            reasons.setdefault(p, []).append(
                f"returned ({how}, {r['returned_utc']}; exclusions.returned)"
            )
    if rules.attention_failed is not None:
        answers = read_answers(manifest)
        for p, (failed, asked) in attention_failures(protocol.questionnaire, answers).items():
            if failed >= rules.attention_failed:
                reasons.setdefault(p, []).append(
                    f"failed {failed} of {asked} attention checks "
                    f"(exclusions.attention_failed = {rules.attention_failed})"
                )
    if rules.incomplete:
        from commplan_study.runner.phases import forms_owed

        stored = stored_forms(manifest)
        owed = forms_owed(rows, stored)
        for p, mine in rows.groupby(rows["participant"].astype(str), sort=True):
            started = (mine["status"] != "planned").any() or p in stored
            if not started:
                continue  # not enrolled (yet): nobody to exclude
            left = int((mine["status"] != "completed").sum())
            forms = len(owed.get(p, []))
            if left or forms:
                what = [f"{left} of {len(mine)} trials not completed"] if left else []
                what += [f"{forms} form(s) not stored"] if forms else []
                reasons.setdefault(p, []).append(
                    f"incomplete session ({', '.join(what)}; exclusions.incomplete)"
                )
    return [{"participant": p, "reason": "; ".join(r)} for p, r in sorted(reasons.items())]


def _leave_out(trials: Trials, excluded: list[dict]) -> None:
    """Move the trials of `excluded` participants from the analysed table to the excluded
    ones (reason: the rule's), and name them in `trials.excluded_participants`."""
    if not excluded:
        return
    why = {e["participant"]: e["reason"] for e in excluded}
    out = trials.table["participant"].isin(list(why))
    moved = trials.table.loc[out, [c for c in trials.excluded.columns if c != "reason"]]
    moved = moved.assign(reason=[f"participant excluded: {why[p]}" for p in moved["participant"]])
    trials.excluded = pd.concat([trials.excluded, moved], ignore_index=True)
    trials.table = trials.table[~out].reset_index(drop=True)
    trials.excluded_participants = list(excluded)


def _stored_summary(row, manifest: Path, study: Path) -> dict:
    if isinstance(row.summary_json, str) and row.summary_json.strip():  # NULL reads as NaN
        try:
            summary = json.loads(row.summary_json)
        except json.JSONDecodeError:
            raise BadInput(
                f"{manifest}: field 'summary_json' of {row.participant} position "
                f"{row.position} is not JSON"
            ) from None
        if not isinstance(summary, dict):
            raise BadInput(
                f"{manifest}: field 'summary_json' of {row.participant} position "
                f"{row.position} is not an object"
            )
        return summary
    log = study / str(row.log_path)
    _, summary = _log_reader().read_summary(_listed_log(log))
    return summary or {}


def _log_reader():
    """`commplan_study.log`, looked up when a log is read (the tests read fake logs)."""
    from commplan_study import log

    return log


def _listed_log(log: Path) -> Path:
    if not log.is_file():
        raise BadInput(f"{log}: log file listed in the manifest is missing")
    return log


def _add_fluency(table: pd.DataFrame, study: Path) -> None:
    cache_path = study / "results" / FLUENCY_CACHE
    try:
        cache = json.loads(cache_path.read_text()) if cache_path.is_file() else {}
    except (OSError, json.JSONDecodeError):
        cache = {}  # a damaged cache is only lost time: recompute
    changed = False
    values = []
    for row in table.itertuples(index=False):
        # keyed by content only: a log without sha256 may change under the same name
        key = row.sha256 if isinstance(row.sha256, str) and row.sha256 else None
        if key is None or key not in cache:
            log = study / str(row.log_path)
            trial = _log_reader().read_trial(_listed_log(log))
            if trial.summary:
                check_summary(trial.summary, trial.steps, log)
            measures = fluency(trial.steps)
            if key is not None:
                cache[key] = measures
                changed = True
        else:
            measures = cache[key]
        values.append(measures)
    for name in FLUENCY_FIELDS:
        table[name] = [float(v[name]) if v.get(name) is not None else np.nan for v in values]
    if changed:
        write_text(cache_path, json.dumps(cache, sort_keys=True))


def questionnaire(study: str | Path, conditions: list[str]) -> QuestionnaireResult | None:
    """The questionnaire result of a study directory, or None if it stored no questionnaire: its
    answers scored with the items and scales of its own protocol (`STUDY/protocol.toml`)."""
    study = Path(study)
    rows = [r for r in read_answers(study / MANIFEST) if r["form"] == "questionnaire"]
    # the protocol's exclusions hold for every test: the scales' too
    left_out = rule_exclusions(study)
    rows = [r for r in rows if r["participant"] not in {e["participant"] for e in left_out}]
    if not rows:
        return None
    path = study / PROTOCOL_COPY
    section = load_protocol(path).questionnaire if path.is_file() else QuestionnaireSection()
    scores, items = scale_scores(section, rows)
    scales = {s: [i.id for i in its] for s, its in section.scales().items()}
    result = analyze_scores(
        scores,
        items,
        scales,
        conditions,
        points=section.points,
        source=f"{study} (questionnaires)",
        hypotheses=study_hypotheses(study),
    )
    result.excluded = left_out + result.excluded
    return result


def study_hypotheses(source: str | Path) -> dict[str, tuple[str, str]] | None:
    """The contrasts of a study's hypotheses (its protocol's, `design.hypotheses`), which every
    model of its analysis tests; None for a CSV or a directory without its protocol (the
    analysis then tests `analysis.mixed.contrasts_to_test`'s)."""
    from commplan_study.design import hypotheses

    path = Path(source) / PROTOCOL_COPY
    if not path.is_file():
        return None
    return hypotheses.contrasts(hypotheses.of_settings(load_protocol(path).settings))


def result_files(
    result, study: Path | None = None, prereg: str | os.PathLike | None = None
) -> dict[str, bytes]:
    """Every file of an analysis, rendered (nothing written): the tables (Markdown, LaTeX, CSV,
    APA sentences, stats.json) and figures, and for a study directory its deviations.md (against
    `prereg`, if given) and appendix.md. `analyze` and the pipeline's analysis stage write this
    same set into the one results folder, STUDY/results/."""
    from analysis import figures, tables
    from commplan_study.runner.appendix import report as appendix
    from commplan_study.runner.deviations import report as deviations

    files = {**tables.files(result), **figures.render(result)}
    if study is not None:
        files["deviations.md"] = deviations(study, result, prereg).encode("utf-8")
        files["appendix.md"] = appendix(study, result).encode("utf-8")
    return files
