"""The trial table: one row per trial, from a tidy CSV or from the rows a study's manifest and
logs give (`commplan_study.runner.tables` reads a study directory; this package imports nothing of
the study).

Columns: participant, condition, repetition, position, training, completed, shared_reward,
task_time_s, n_robot_comm, collisions, and, when asked for (they need every step of every log),
the objective fluency measures of Hoffman (IEEE THMS 2019), each a share of task time in [0, 1]:

* ``human_idle`` (H-IDLE): share of timesteps in which the human's activity is ``idle``.
* ``robot_idle`` (R-IDLE): share of timesteps in which the robot's activity is ``idle``.
* ``concurrent_activity`` (C-ACT): share of timesteps in which both are active (not idle).
* ``functional_delay`` (F-DEL): share of timesteps in which both are idle after the first and
  before the last activity of the trial, i.e. the time between one agent ending an activity and
  the other starting one, when neither works; overlaps (negative delays) count as zero, as in
  Hoffman's definition. Waiting before anybody has started or after everybody has finished is not
  delay between agents and is left out.

Timesteps have a fixed duration in this package (0.3 s), so shares of steps are shares of time.

Training trials and trials that did not run to the end (manifest status other than
``completed``) are not in the table that the tests use; they are returned in ``Trials.excluded``
with the reason. A trial that ran to the end without finishing the task (summary ``completed``
false) reached the protocol's ``max_steps``: its task time is censored at the limit. Such trials
are listed in ``Trials.censored`` and, by default, excluded with the reason "reached max_steps";
with ``keep_censored`` they stay in the table (column ``censored``) with the values they have.

A tidy CSV is accepted instead of a study, so data from any within-subject study can be analysed:
``participant``, ``condition``, optionally ``repetition``, ``position``, ``training`` and
``completed`` (false: the trial stopped at a step or time limit before the task was done), and
any number of numeric measure columns.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.errors import BadInput

#: the conditions of the CommPlan study, in the paper's order (Table 1)
PAPER_CONDITIONS = ("Silent", "Hand-crafted", "CommPlan")
FLUENCY_FIELDS = ("human_idle", "robot_idle", "concurrent_activity", "functional_delay")
#: the measures a study's trial table has from each trial's summary (a CSV may have others)
SUMMARY_MEASURES = ("shared_reward", "task_time_s", "n_robot_comm", "collisions")
#: CSV columns that describe a trial rather than measure it
ID_COLUMNS = (
    "participant",
    "condition",
    "repetition",
    "position",
    "training",
    "completed",
    "censored",
)
#: extra manifest-like columns a CSV exported from a study may carry; not measures
_BOOKKEEPING = (
    "seed",
    "log_path",
    "status",
    "sha256",
    "study",
    "steps",
    "excluded",
    "human_source",
)


@dataclass
class Trials:
    """Trials that enter the analysis (``table``) and those that do not (``excluded``)."""

    table: pd.DataFrame
    excluded: pd.DataFrame = field(
        default_factory=lambda: pd.DataFrame(
            columns=["participant", "condition", "repetition", "position", "reason"]
        )
    )
    source: str = ""
    #: trials that reached max_steps (kept in ``table`` or in ``excluded``, as asked)
    censored: pd.DataFrame = field(
        default_factory=lambda: pd.DataFrame(
            columns=["participant", "condition", "repetition", "position", "steps"]
        )
    )
    keep_censored: bool = False
    #: whether the source says which trials finished the task (a study does; a CSV may not)
    completion_known: bool = False
    #: participants a study's own rules leave out ({participant, reason}), their trials among
    #: ``excluded`` (a study's `[exclusions]`: commplan_study.runner.tables.rule_exclusions)
    excluded_participants: list[dict] = field(default_factory=list)

    @property
    def conditions(self) -> list[str]:
        """Conditions present, the paper's three first in the paper's order, then the others in
        order of appearance."""
        present = list(pd.unique(self.table["condition"]))
        paper = [c for c in PAPER_CONDITIONS if c in present]
        return paper + [c for c in present if c not in PAPER_CONDITIONS]

    @property
    def measures(self) -> list[str]:
        """Numeric measure columns."""
        skip = set(ID_COLUMNS) | set(_BOOKKEEPING)
        return [
            c
            for c in self.table.columns
            if c not in skip and pd.api.types.is_numeric_dtype(self.table[c])
        ]

    @property
    def n_trials(self) -> int:
        """Every trial of the source, analysed or not."""
        return len(self.table) + len(self.excluded)


# --------------------------------------------------------------------------- CSV


def from_csv(path: str | os.PathLike, keep_censored: bool = False) -> Trials:
    """A tidy CSV: one row per trial (or per participant and condition).

    Every column other than participant, condition, repetition, position, training, completed
    (and manifest bookkeeping such as seed, log_path, status, sha256) is a measure and must be
    numeric; empty cells are missing values.
    """
    path = Path(path)
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: not a readable CSV file ({str(exc).splitlines()[0]})") from None
    for column in ("participant", "condition"):
        if column not in df.columns:
            raise BadInput(
                f"{path}: missing column '{column}' (a tidy CSV needs participant, "
                f"condition and numeric measure columns; found {', '.join(map(str, df.columns))})"
            )
    df["participant"] = df["participant"].astype(str)
    df["condition"] = df["condition"].astype(str)
    if "repetition" not in df.columns:
        df["repetition"] = df.groupby(["participant", "condition"], sort=False).cumcount() + 1
    for column in ("repetition", "position"):
        if column in df.columns:
            df[column] = _numeric(df[column], path, column)
    for column in ("training", "completed"):
        if column in df.columns:
            df[column] = _boolean(df[column], path, column)
    skip = set(ID_COLUMNS) | set(_BOOKKEEPING)
    measures = [c for c in df.columns if c not in skip]
    if not measures:
        raise BadInput(
            f"{path}: no measure column (expected numeric columns besides "
            "participant and condition)"
        )
    for column in measures:
        df[column] = _numeric(df[column], path, column)
    return split(df, str(path), keep_censored)


def _numeric(series: pd.Series, path: Path, column: str) -> pd.Series:
    if pd.api.types.is_numeric_dtype(series) and not pd.api.types.is_bool_dtype(series):
        return series.astype(float)
    converted = pd.to_numeric(series, errors="coerce")
    bad = series[converted.isna() & series.notna()]
    if len(bad):
        row = int(bad.index[0]) + 2  # 1-based, after the header line
        raise BadInput(f"{path}: column '{column}' must be numeric, line {row} has {bad.iloc[0]!r}")
    return converted.astype(float)


_TRUE = {"1", "true", "yes", "t", "y", "1.0"}
_FALSE = {"0", "false", "no", "f", "n", "0.0", ""}


def _boolean(series: pd.Series, path: Path, column: str) -> pd.Series:
    if pd.api.types.is_bool_dtype(series):
        return series
    text = series.fillna("").astype(str).str.strip().str.lower()
    bad = text[~text.isin(_TRUE | _FALSE)]
    if len(bad):
        raise BadInput(
            f"{path}: column '{column}' must be true/false or 1/0, line "
            f"{int(bad.index[0]) + 2} has {series.loc[bad.index[0]]!r}"
        )
    return text.isin(_TRUE)


MAX_STEPS_REASON = "reached max_steps"


def split(df: pd.DataFrame, source: str, keep_censored: bool = False) -> Trials:
    """Separate training, unfinished and (unless kept) censored trials from those the tests
    use."""
    reason = pd.Series("", index=df.index, dtype=object)
    if "training" in df.columns:
        reason[df["training"].astype(bool)] = "training"
    if "status" in df.columns:  # a manifest row that never completed says why
        bad_status = (reason == "") & (df["status"] != "completed")
        reason[bad_status] = "status " + df.loc[bad_status, "status"].astype(str)
    censored = pd.Series(False, index=df.index)
    if "completed" in df.columns:
        censored = (reason == "") & ~df["completed"].astype(bool)
        if not keep_censored:
            reason[censored] = MAX_STEPS_REASON
    keep = reason == ""
    ids = [c for c in ("participant", "condition", "repetition", "position") if c in df.columns]
    excluded = df.loc[~keep, ids].copy()
    excluded["reason"] = reason[~keep]
    table = df.loc[keep].copy()
    table["censored"] = censored[keep]
    listed = df.loc[censored, ids + [c for c in ("steps",) if c in df.columns]]
    return Trials(
        table=table.reset_index(drop=True),
        excluded=excluded.reset_index(drop=True),
        source=source,
        censored=listed.reset_index(drop=True),
        keep_censored=keep_censored,
        completion_known="completed" in df.columns,
    )


# --------------------------------------------------------------------------- fluency


def fluency(steps: pd.DataFrame) -> dict[str, float]:
    """Hoffman's objective fluency measures of one trial from its steps (see the module doc).

    >>> s = pd.DataFrame({"human.activity": ["idle", "moving", "idle", "idle", "working", "idle"],
    ...                   "robot.activity": ["idle", "idle", "idle", "pouring", "pouring", "idle"]})
    >>> fluency(s)
    {'human_idle': 0.6666666666666666, 'robot_idle': 0.6666666666666666, 'concurrent_activity': 0.16666666666666666, 'functional_delay': 0.16666666666666666}
    """
    n = len(steps)
    if n == 0:
        return {name: float("nan") for name in FLUENCY_FIELDS}
    human_idle = steps["human.activity"].fillna("idle").to_numpy() == "idle"
    robot_idle = steps["robot.activity"].fillna("idle").to_numpy() == "idle"
    both_idle = human_idle & robot_idle
    active = np.flatnonzero(~both_idle)
    between = np.zeros(n, dtype=bool)
    if active.size:
        between[active[0] : active[-1] + 1] = True
    return {
        "human_idle": float(human_idle.mean()),
        "robot_idle": float(robot_idle.mean()),
        "concurrent_activity": float((~human_idle & ~robot_idle).mean()),
        "functional_delay": float((both_idle & between).mean()),
    }


def check_summary(summary: dict, steps: pd.DataFrame, log: Path) -> None:
    """Refuse a log whose stored summary disagrees with its steps (log schema v1)."""
    recomputed = {"steps": len(steps)}
    if "reward.total" in steps:
        recomputed["shared_reward"] = float(steps["reward.total"].sum())
    if "robot.message" in steps:
        messages = steps["robot.message"]
        recomputed["n_robot_comm"] = int((messages.notna() & (messages.astype(str) != "")).sum())
    if "collision" in steps:
        recomputed["collisions"] = int(steps["collision"].fillna(False).astype(bool).sum())
    for name, value in recomputed.items():
        stored = summary.get(name)
        if stored is not None and not np.isclose(float(stored), value, rtol=1e-9, atol=1e-6):
            raise BadInput(f"{log}: field 'summary.{name}' is {stored} but the steps give {value}")
