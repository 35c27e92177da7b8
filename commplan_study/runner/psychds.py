"""A study directory as a Psych-DS dataset (`export STUDY --psych-ds DIR`): the open layout that
jsPsych, PsychoPy and Lookit move to.

    DIR/dataset_description.json     schema.org JSON-LD (@context, @type Dataset, name,
                                     description, variableMeasured: every column written)
    DIR/data/study-NAME_table-trials_data.csv          one row per planned trial
    DIR/data/study-NAME_table-questionnaire_data.csv   one row per questionnaire, if any
    DIR/data/study-NAME_table-demographics_data.csv    one row per participant, if any

File names are Psych-DS keyword names (``key-value`` pairs joined by ``_``, ending ``_data.csv``).
``variableMeasured`` is generated from the tables written: each column's description comes from
:data:`TRIAL_VARIABLES` or from the protocol's questionnaire (an item's text, a demographic
field's question), so the description cannot list a column that is not there nor miss one.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import pandas as pd

from commplan_study.runner.directory import PROTOCOL_COPY
from commplan_study.runner.manifest import MANIFEST, read_answers, read_trials

#: the Psych-DS version whose layout this follows
PSYCH_DS = "Psych-DS 0.1.0"
#: the trial table's columns and what they are (the manifest's and the trial summary's fields)
TRIAL_VARIABLES = {
    "participant": "participant id (P01, P02, ...)",
    "position": "the trial's place in the participant's session (1 = first)",
    "condition": "the robot's communication policy: Silent, Hand-crafted or CommPlan",
    "repetition": "repetition of the condition (the training trial is marked by training)",
    "training": "1 for the training trial, which the analysis leaves out",
    "seed": "the trial's random seed",
    "status": "planned, running, completed or failed (the manifest's status)",
    "human_source": "simulated, recorded or live",
    "completed": "1 if the team finished all four meals before the step limit",
    "steps": "timesteps of the trial (0.3 s each)",
    "shared_reward": "cumulative shared reward R(s, a) of the trial (task and communication)",
    "task_time_s": "task completion time in seconds",
    "n_robot_comm": "number of robot communications in the trial",
    "collisions": "number of human-robot collisions in the trial",
    "stop_steps": "timesteps the arm stood still for her safety (safety stops, from its log)",
    "attempts": "times the trial was started (more than 1: rerun after an abort or a crash)",
    "started_utc": "when its completed (or latest) attempt started, UTC",
    "finished_utc": "when it ended, UTC",
    "trial_s": "wall-clock seconds of the completed attempt, from its first step to its last",
    # a paced (live) trial's measured timing (the log summary's `timing`); blank otherwise
    "step_period_p50_s": "live: median wall-clock seconds between steps (not paused)",
    "step_period_p99_s": "live: 99th percentile of the step period",
    "decision_p99_s": "live: 99th percentile of the planner's decision time, seconds",
    "deadline_missed": "live: decisions later than the budget (the arm did the default action)",
    "pauses": "live: pauses of the trial (the experimenter's, or her page away)",
    "paused_s": "live: seconds the trial stood paused",
    "hold_warnings": "live: times her page told her to step back from the held arm",
    "retreats": "live: times the hold limit sent the arm home",
}
#: TRIAL_VARIABLES read from a live summary's `timing`: column -> path in it
TIMING_COLUMNS = {
    "step_period_p50_s": ("step_period_s", "p50"),
    "step_period_p99_s": ("step_period_s", "p99"),
    "decision_p99_s": ("decision_s", "p99"),
    "deadline_missed": ("deadline_missed",),
    "pauses": ("pauses", "n"),
    "paused_s": ("pauses", "total_s"),
    "hold_warnings": ("holds", "warnings"),
    "retreats": ("holds", "retreats"),
}


def _timing(summary: dict, path: tuple[str, ...]):
    v = summary.get("timing")
    for key in path:
        v = v.get(key) if isinstance(v, dict) else None
    return v


SUMMARY_COLUMNS = (
    "completed",
    "steps",
    "shared_reward",
    "task_time_s",
    "n_robot_comm",
    "collisions",
)


def _name(study_name: str, table: str) -> str:
    safe = "".join(ch if ch.isalnum() else "" for ch in study_name) or "study"
    return f"study-{safe}_table-{table}_data.csv"


def tables(study: Path) -> dict[str, tuple[pd.DataFrame, dict[str, str]]]:
    """``{table: (frame, {column: description})}`` of a study directory."""
    from commplan_study.design.protocol import load_protocol
    from commplan_study.design.questionnaire import QuestionnaireSection

    trials = read_trials(study / MANIFEST)
    summaries = [json.loads(s) if isinstance(s, str) else {} for s in trials["summary_json"]]
    frame = trials[[c for c in TRIAL_VARIABLES if c in trials.columns]].copy()
    for col in SUMMARY_COLUMNS:
        frame[col] = [s.get(col) for s in summaries]
    if any(s.get("timing") for s in summaries):  # live trials: their measured timing
        for col, path in TIMING_COLUMNS.items():
            frame[col] = [_timing(s, path) for s in summaries]
    frame["completed"] = frame["completed"].map({True: 1, False: 0})
    frame = frame.sort_values(["participant", "position"], kind="stable")
    out = {"trials": (frame.reset_index(drop=True), {c: TRIAL_VARIABLES[c] for c in frame.columns})}

    path = study / PROTOCOL_COPY
    section = (
        load_protocol(path).settings.questionnaire if path.is_file() else QuestionnaireSection()
    )
    answers = read_answers(study / MANIFEST)
    rows = [r for r in answers if r["form"] == "questionnaire"]
    if rows:
        items = {i.id: i for i in section.items}
        q = pd.DataFrame(
            [
                {
                    "participant": r["participant"],
                    "condition": r["condition"],
                    **{i: r["answers"].get(i) for i in items},
                }
                for r in rows
            ]
        )
        out["questionnaire"] = (
            q,
            {
                "participant": TRIAL_VARIABLES["participant"],
                "condition": "the condition the questionnaire is about",
                **{
                    i: f"{it.text} (1-{section.points}, "
                    + (
                        f"scale {it.scale}"
                        if it.expect is None
                        else f"an attention check expecting {it.expect}"
                    )
                    + (", reverse-scored" if it.reverse else "")
                    + "; the answer as given)"
                    for i, it in items.items()
                },
            },
        )
    rows = [r for r in answers if r["form"] == "demographics"]
    if rows:
        fields = {f.id: f for f in section.demographics}
        d = pd.DataFrame(
            [
                {"participant": r["participant"], **{f: r["answers"].get(f) for f in fields}}
                for r in rows
            ]
        )
        out["demographics"] = (
            d,
            {
                "participant": TRIAL_VARIABLES["participant"],
                **{
                    f: fd.text + (f" ({' / '.join(fd.choices)})" if fd.choices else "")
                    for f, fd in fields.items()
                },
            },
        )
    return out


def export(study: str | Path, out: str | Path) -> dict[str, bytes]:
    """``{relative path: bytes}`` of the Psych-DS dataset of ``study`` (written by the caller,
    all at once)."""
    from commplan_study.design.protocol import load_protocol

    study = Path(study)
    path = study / PROTOCOL_COPY
    name = load_protocol(path).settings.study.name if path.is_file() else study.name
    description = load_protocol(path).settings.study.description if path.is_file() else ""
    files, variables = {}, {}
    for table, (frame, described) in tables(study).items():
        buf = io.StringIO()
        frame.to_csv(buf, index=False, lineterminator="\n")
        files[f"data/{_name(name, table)}"] = buf.getvalue().encode("utf-8")
        for col in frame.columns:
            variables.setdefault(col, described[col])
    doc = {
        "@context": "https://schema.org/",
        "@type": "Dataset",
        "name": name,
        "description": (description or f"study {name}") + " (a CommPlan within-subject "
        "study: Unhelkar, Li, Shah, HRI 2020; exported by commplan-study)",
        "schemaVersion": PSYCH_DS,
        "variableMeasured": [
            {"@type": "PropertyValue", "name": col, "description": text}
            for col, text in variables.items()
        ],
    }
    files["dataset_description.json"] = (json.dumps(doc, indent=2) + "\n").encode("utf-8")
    return files
