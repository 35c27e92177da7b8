"""A person moving boxes at a browser page (`web.session`, `Movers.live_*`).

Each step the trial asks her for (a_H, a_HC): the arrow key she held (or last tapped) during the
step moves her one cell; the hold key (Space or H) pressed during the step is her `hold`, which
lifts a box when the robot holds on the same step and drops it (at the truck: loads it) when
both hold again. Hold is a toggle in the MMDP, so a key held down counts once, on the step it
was pressed (`Channel.take_keys(held_work=False)`); no key is `stay`. Keys 1-4 answer "which
box?" at any time: "I'm going for box k." (1-3) or "I'm taking it to the truck." (4), her
subgoal x_H. Pauses, reloads and the experimenter's abort are `humans.channel.LiveSource`'s.
"""

from __future__ import annotations

from commplan_study.humans.channel import Channel, LiveSource
from planner.movers import comm
from planner.movers.task import ACTIONS, HOLD, STAY, SUBGOALS, MoversTask

_MOVE = {name: ACTIONS.index(name) for name in ("up", "down", "left", "right")}


class LiveMover(LiveSource):
    work = None  # no activity to hold a key through: her page's "work" bar stays empty

    def __init__(self, task: MoversTask, channel: Channel):
        super().__init__(channel)
        self.task = task

    def due(self, s: int):
        return None  # nothing is done at a place by her alone: a box needs both movers

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        self.wait_while_paused()
        move, hold, utter = self.channel.take_keys(held_work=False)
        if hold:
            return HOLD, utter
        return (STAY if move is None else _MOVE[move]), utter

    def describe(self) -> dict:
        return {
            "source": self.source,
            "keys": "arrows move, Space or H hold",
            "utterances": list(SUBGOALS),
        }


def page_config(task: MoversTask) -> dict:
    """The map her page draws (the task's `info`, MAP_MOVERS) and the robot's words."""
    info = task.info()
    return {
        **{k: info[k] for k in ("grid", "walls", "boxes", "truck", "human_start", "robot_start")},
        "messages": dict(zip(comm.ROBOT_MESSAGES, comm.MESSAGE_TEXT)),
    }


def page_state(task: MoversTask, s: int, message: str | None) -> dict:
    """Her page's view of state `s` and the robot's message of the step."""
    return {
        "movers": task.describe(s),
        "message": message,
        "message_text": None
        if message is None
        else comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(message)],
        "message_note": None,
    }
