"""A recorded mover: the human of an earlier Movers trial log, replayed open-loop.

The Movers domain's `recorded_human` (`domain.Domain.recorded_human`), a
`humans.base.HumanSource` like the kitchen's: whatever the robot does or says, she does what the
recording did (`can_be_influenced = False`; the log records `human_source = "recorded"`).

Replay follows her recorded cells: while she is where the recording has her, the recorded action
is replayed as is, with the recorded utterance, so a replay against the same robot, seed and
protocol reproduces the trial step for step. A different robot can put her out of step (a box
she held does not rise without it; a carry goes the robot's way); then she walks towards the
cell the recording goes to next, by a shortest walk on the map, and picks the recording up again
where it meets her. When the recording runs out she stays, silent.
"""

from __future__ import annotations

import os
from collections import deque

import numpy as np

from commplan_study.humans.recording import Recording, from_log
from planner.movers import comm
from planner.movers.task import ACTIONS, DOWN, LEFT, RIGHT, STAY, SUBGOALS, UP, MoversTask

_ACTION = {name: i for i, name in enumerate(ACTIONS)}
_SUBGOAL = {name: i for i, name in enumerate(SUBGOALS)}
_UTTERANCE = {comm.utterance_text(k): k for k in range(len(SUBGOALS))}


def load_recording(path: str | os.PathLike) -> Recording:
    """Her track in a Movers trial log; BadInput naming the file and the field otherwise."""
    return from_log(path, "movers", actions=_ACTION, subgoals=_SUBGOAL, utterances=_UTTERANCE)


class RecordedMover:
    """Replays a `Recording` open-loop (module doc)."""

    source = "recorded"
    can_be_influenced = False

    def __init__(self, task: MoversTask, recording: Recording):
        self.task, self.recording = task, recording
        self._k = 0
        self.ran_out_at: int | None = None
        self._dist: dict[int, np.ndarray] = {}  # target cell -> walking steps from every cell

    def reset(self, rng: np.random.Generator) -> None:
        self._k = 0  # replay draws nothing: the recording is the randomness
        self.ran_out_at = None

    def _distances(self, target: int) -> np.ndarray:
        """Steps from every cell to `target` walking on the map (walls, edges, and the truck's
        cell, which a mover carrying nothing cannot enter; BFS)."""
        if target not in self._dist:
            task = self.task
            d = np.full(task.n_cells, np.iinfo(np.int64).max, dtype=np.int64)
            d[target], queue = 0, deque([target])
            while queue:
                c = queue.popleft()
                for a in (UP, DOWN, LEFT, RIGHT):
                    n = int(task.walk_to(c, a))
                    if d[n] > d[c] + 1:  # the map's moves are symmetric
                        d[n] = d[c] + 1
                        queue.append(n)
            self._dist[target] = d
        return self._dist[target]

    def _toward(self, here: int, goal) -> int:
        """The move from cell `here` that gets nearest to cell `goal` (stay when there)."""
        d = self._distances(int(self.task.cell(*goal)))
        moves = (STAY, UP, DOWN, LEFT, RIGHT)
        return min(moves, key=lambda a: (d[int(self.task.walk_to(here, a))], a))

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        rec, k = self.recording, self._k
        self._k += 1
        if k >= len(rec):
            if self.ran_out_at is None:
                self.ran_out_at = k
            return STAY, comm.NO_UTTERANCE
        here = int(self.task.human_cell[s])
        if np.array_equal(self.task.xy(here), rec.cells[k]):
            return int(rec.actions[k]), int(rec.utterances[k])
        goal = rec.cells[k + 1] if k + 1 < len(rec) else rec.cells[k]
        return self._toward(here, goal), int(rec.utterances[k])

    def true_subgoal(self) -> int | None:
        """Her recorded subgoal at the step just acted (None once the recording ran out)."""
        k = self._k - 1
        sub = self.recording.subgoals
        return sub[k] if 0 <= k < len(sub) else None

    def describe(self) -> dict:
        return {
            "source": self.source,
            "recording": self.recording.source,
            "steps": len(self.recording),
        }
