"""The live participant as a human source (the interface of `participants.SimulatedHuman`).

Each step the trial loop asks her for (a_H, a_HC): the move key she held (or last tapped) during
the step, and the latest "I am going to L_k" key. The task completes an activity with one `wait`
at its landmark (planner.kitchen.task); a person's activity takes time and attention, so here it starts
with that `wait` and then takes `LiveSection.*_steps` steps of holding the work key (Space), while
her moves are refused: she cannot watch the robot for free. The page shows the progress.

While the session is paused (her page disconnected or reloading, or the experimenter pressed
pause) `act` blocks: the trial's state does not change until she is back. What happened meanwhile
goes into the trial's log as events, when it happens (`log_event`, set by the trial: the pause
with its reason, her page lost and back, the resume with the seconds paused). Her keys come
through the `humans.channel.Channel` the web server writes.
"""

from __future__ import annotations

import time

import numpy as np

from commplan_study.humans.channel import Channel, TrialAborted
from planner.kitchen import comm
from planner.kitchen.task import (
    COOKED_AT_L1,
    COOKED_AT_L2,
    HAVE_INGREDIENTS,
    HUMAN_ACTIONS,
    NEED_INGREDIENTS,
    KitchenTask,
)

_ACTION = {name: i for i, name in enumerate(HUMAN_ACTIONS)}
WAIT = _ACTION["wait"]
# landmark -> (the stage at which her activity there is due, the activity)
ACTIVITIES = {
    "L5": (NEED_INGREDIENTS, "collect"),
    "L1": (HAVE_INGREDIENTS, "cook"),
    "L2": (HAVE_INGREDIENTS, "cook"),
    "L3": (COOKED_AT_L1, "wrap"),
    "L4": (COOKED_AT_L2, "wrap"),
}


class LiveHuman:
    source = "live"
    can_be_influenced = True

    def __init__(self, task: KitchenTask, channel: Channel, live):
        self.task, self.channel = task, channel
        self.steps = {
            "collect": live.collect_steps,
            "cook": live.cook_steps,
            "wrap": live.wrap_steps,
        }
        self._cell_landmark = {int(c): name for name, c in task.landmark_cell.items()}
        self.work: dict | None = None
        self.log_event = None  # (kind, at=monotonic, **fields): the trial log's, once it is open

    def reset(self, rng: np.random.Generator) -> None:
        self.work = None  # a person draws nothing: her keys are the randomness
        self.channel.clear_keys()
        self.channel.take_events()  # her page's comings and goings before the trial: not its own

    def event(self, kind: str, at: float | None = None, **fields) -> None:
        """Write an event of the step in progress into the trial's log (once it is open)."""
        if self.log_event is not None:
            self.log_event(kind, at=at, **fields)

    def _report(self) -> None:
        for kind, at in self.channel.take_events():
            self.event(kind, at=at)

    def _wait_while_paused(self) -> None:
        """Block while the session is paused, logging the pause and what happens in it."""
        ch = self.channel
        now = time.monotonic
        self._report()
        if ch.abort or not ch.paused(now()):
            return
        t0 = now()
        self.event("pause", at=t0, reason=ch.pause_reason())
        while True:
            ch.wait_for(lambda: ch.abort or not ch.paused(now()) or ch.has_events())
            self._report()
            if ch.abort:
                return
            if not ch.paused(now()):
                break
        self.event("resume", paused_s=round(now() - t0, 3))

    def due(self, s: int) -> tuple[str, str] | None:
        """(landmark, activity) if her hand is where her next activity is done."""
        name = self._cell_landmark.get(int(self.task.human_cell[s]))
        if name not in ACTIVITIES:
            return None
        stage, activity = ACTIVITIES[name]
        return (name, activity) if int(self.task.stage(s)) == stage else None

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        ch = self.channel
        self._wait_while_paused()
        if ch.abort:
            raise TrialAborted("aborted by the experimenter")
        move, work, utter = ch.take_keys()
        if self.work is None:
            due = self.due(s)
            if due is not None and (work or move is None):
                self.work = {
                    "landmark": due[0],
                    "activity": due[1],
                    "held": 0,
                    "needed": self.steps[due[1]],
                }
        if self.work is not None:  # working: the hand stays (the task's `wait`)
            self.work["held"] += bool(work)
            if self.work["held"] >= self.work["needed"]:
                self.work = None
            return WAIT, utter
        return (WAIT if move is None else _ACTION[move]), utter

    def true_subgoal(self) -> int | None:
        return None  # what a person intends is not observed

    def describe(self) -> dict:
        return {
            "source": self.source,
            "activity_steps": dict(self.steps),
            "utterances": list(comm.SUBGOALS),
        }
