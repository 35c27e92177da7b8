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

import re

import numpy as np

from commplan_study.humans.channel import Channel, LiveSource, TrialAborted
from planner.kitchen import comm
from planner.kitchen.task import (
    COOKED_AT_L1,
    COOKED_AT_L2,
    HAVE_INGREDIENTS,
    HUMAN_ACTIONS,
    N_MEALS as N_SANDWICHES,  # her four sandwiches (Sec. 3)
    NEED_INGREDIENTS,
    KitchenTask,
)

__all__ = ["Channel", "LiveHuman", "TrialAborted", "page_state", "page_text", "command_note"]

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


class LiveHuman(LiveSource):
    def __init__(self, task: KitchenTask, channel: Channel, live):
        super().__init__(channel)
        self.task = task
        self.steps = {
            "collect": live.collect_steps,
            "cook": live.cook_steps,
            "wrap": live.wrap_steps,
        }
        self._cell_landmark = {int(c): name for name, c in task.landmark_cell.items()}
        self.work: dict | None = None

    def reset(self, rng: np.random.Generator) -> None:
        self.work = None
        super().reset(rng)

    def due(self, s: int) -> tuple[str, str] | None:
        """(landmark, activity) if her hand is where her next activity is done."""
        name = self._cell_landmark.get(int(self.task.human_cell[s]))
        if name not in ACTIVITIES:
            return None
        stage, activity = ACTIVITIES[name]
        return (name, activity) if int(self.task.stage(s)) == stage else None

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        self.wait_while_paused()
        move, work, utter = self.channel.take_keys()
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

    def describe(self) -> dict:
        return {
            "source": self.source,
            "activity_steps": dict(self.steps),
            "utterances": list(comm.SUBGOALS),
        }


# --- her page (`web.session`: the kitchen's `Domain.live_*`) -----------------------------------


def page_text(message: str) -> str:
    """The robot's sentence as her page shows it: the paper's words (Appendix D, spoken as they
    are and priced as they are), with the board's label beside each location's number, since the
    board says "L3" where the robot says "location 3"."""
    text = comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(message)]
    text = re.sub(r"\(location (\d)\)", r"(location \1, L\1)", text)
    return re.sub(r"location (\d)(?!, L)", r"location \1 (L\1)", text)


def command_note(message: str, kitchen: dict) -> str | None:
    """Which sandwich a command's "the next sandwich" is, for her page: the one whose
    ingredients she carries, else the next she fetches (None: not a command, or none left)."""
    if comm.MESSAGE_TYPE[comm.ROBOT_MESSAGES.index(message)] != "command":
        return None
    stage = kitchen["human_stage"]
    n = kitchen["sandwiches_done"] + (1 if stage in ("need-ingredients", "have-ingredients") else 2)
    if n > N_SANDWICHES:
        return None
    which = (
        "the one whose ingredients you are carrying"
        if stage == "have-ingredients"
        else "the next one you cook"
    )
    return f"That is sandwich {n} of {N_SANDWICHES}: {which}."


def page_state(task: KitchenTask, s: int, message: str | None) -> dict:
    """Her page's view of state `s` and the robot's message of the step."""
    kitchen = task.describe(s)
    return {
        "kitchen": kitchen,
        "message": message,
        "message_text": None if message is None else page_text(message),
        "message_note": None if message is None else command_note(message, kitchen),
    }
