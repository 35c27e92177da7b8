"""A recorded human: the `HumanSource` (`humans.base`) of an earlier trial, replayed.

`RecordedHuman` replays the human of a recorded trial open-loop: whatever the robot does or says,
she goes where the recording went and says what it said. So communication cannot influence her
(`can_be_influenced = False`), which the log records as `human_source = "recorded"`. A recording
is a trial log of this package (MCAP) or a CSV with one row per step:

    human_x, human_y, action[, subgoal][, utterance]       (header required; `step` optional)

Replay follows the recorded *cells*: while she is where the recording has her, the recorded action
is replayed as is (so a replay against the same robot, seed and policy reproduces the trial step
for step); if the robot made her lose a step (a collision keeps the hand in place), she steps
towards where the recording goes next and so catches up. When the recording runs out she waits.

A trial of a study replays `recording_for(PATH, log name)`: the file PATH, or the log of the same
name in the directory PATH (e.g. a previous study's `logs/P03/`).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.humans.recording import Recording, from_log, index_of
from planner.kitchen import comm
from planner.kitchen.task import HUMAN_ACTIONS, HUMAN_MOVES, HUMAN_WAIT, KitchenTask

_ACTION_INDEX = {name: i for i, name in enumerate(HUMAN_ACTIONS)}
_SUBGOAL_INDEX = {name: i for i, name in enumerate(comm.SUBGOALS)}


def load_recording(path: str | os.PathLike) -> Recording:
    """A trial log (MCAP) or a per-step CSV; BadInput naming file and field if it is neither."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _from_csv(path)
    return _from_log(path)


def _from_log(path: Path) -> Recording:
    return from_log(
        path, "kitchen", actions=_ACTION_INDEX, subgoals=_SUBGOAL_INDEX, utterances=_SUBGOAL_INDEX
    )


def _from_csv(path: Path) -> Recording:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise BadInput(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise BadInput(
            f"{path}: no rows (expected a header human_x,human_y,action[,subgoal]"
            "[,utterance] and one row per step)"
        )
    missing = [c for c in ("human_x", "human_y", "action") if c not in rows[0]]
    if missing:
        raise BadInput(
            f"{path}: missing column(s) {', '.join(missing)} (have {', '.join(rows[0])})"
        )
    cells, actions, subgoals, utters = [], [], [], []
    for line, row in enumerate(rows, start=2):
        where = f"{path}: line {line}"
        try:
            cells.append((int(row["human_x"]), int(row["human_y"])))
        except (TypeError, ValueError):
            raise BadInput(
                f"{where}: human_x/human_y must be integers, got "
                f"{row['human_x']!r}, {row['human_y']!r}"
            ) from None
        actions.append(index_of(_ACTION_INDEX, (row["action"] or "").strip(), where, "action"))
        subgoals.append(
            index_of(_SUBGOAL_INDEX, (row.get("subgoal") or "").strip(), where, "subgoal", True)
        )
        u = index_of(_SUBGOAL_INDEX, (row.get("utterance") or "").strip(), where, "utterance", True)
        utters.append(comm.NO_UTTERANCE if u is None else u)
    return Recording(
        str(path),
        np.array(cells, dtype=np.int64),
        np.array(actions, dtype=np.int64),
        tuple(subgoals),
        np.array(utters, dtype=np.int64),
    )


class RecordedHuman:
    """Replays a `Recording` open-loop (see the module docstring)."""

    source = "recorded"
    can_be_influenced = False

    def __init__(self, task: KitchenTask, recording: Recording):
        self.task = task
        self.recording = recording
        self._k = 0
        self.ran_out_at: int | None = None  # the step at which the recording ran out, if it did

    def reset(self, rng: np.random.Generator) -> None:
        self._k = 0  # replay draws nothing: the recording is the randomness
        self.ran_out_at = None

    @staticmethod
    def _toward(here: np.ndarray, goal: np.ndarray) -> int:
        """One grid step from `here` towards `goal` (x first), or wait when there."""
        d = np.sign(goal - here)
        step = np.array([d[0], 0]) if d[0] else np.array([0, d[1]])
        return int(np.flatnonzero((HUMAN_MOVES == step).all(axis=1))[0])

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        rec, k = self.recording, self._k
        self._k += 1
        if k >= len(rec):
            if self.ran_out_at is None:
                self.ran_out_at = k
            return HUMAN_WAIT, comm.NO_UTTERANCE  # the recording ran out: she waits, silent
        here = np.array(self.task.human_xy(s)).reshape(2)
        if np.array_equal(here, rec.cells[k]):
            a_h = int(rec.actions[k])
        else:  # out of step with the recording: head for where it goes next
            target = rec.cells[k + 1] if k + 1 < len(rec) else rec.cells[k]
            a_h = self._toward(here, target)
        return a_h, int(rec.utterances[k])

    def true_subgoal(self) -> int | None:
        sub = self.recording.subgoals
        if not sub:
            return None
        return sub[min(self._k, len(sub) - 1)]

    def describe(self) -> dict:
        return {
            "source": self.source,
            "recording": self.recording.source,
            "steps": len(self.recording),
        }
