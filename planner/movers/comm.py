"""Movers' communication (CommPlan Sec. 4-6.1): the robot's messages, s_RC and Eq. 1's cost.

A_RC is seven messages: command "Let's take box k." (k = 1..3), inform "I'm going for box k."
(which commits the robot to box k, s_RI) and ask "Which box are you going for?". Her utterance
names her subgoal x_H: "I'm going for box k." or, carrying, "I'm taking it to the truck."

s_RC = (latest robot message, steps since it t, committed intent s_RI, pending command), one
integer:

    s_RC = (((last + 1) * (t_cap + 1) + t) * N_INTENTS + intent) * N_PENDING + pending

`last` = -1 for none; t saturates at t_cap = the interruption interval in steps (t_cap also
stands for "no message yet"); intent and pending are 0 for none, else 1 + the box. The state in
which she acts on a step (`apply_message`, what her model's features read) has t = 0 when the
robot spoke on that step: "heard now", which a stored s_RC never has (a step after a message,
t is 1), so a message's effect on the step it is heard is a context of its own.

Eq. 1 (the paper's cost; the kitchen's is the same formula): a message sent t_RC seconds after
the previous one costs
    R_c = -rho_a * exp((1 - t_RC / h_RC) * log rho_b)   if t_RC < h_RC,   else -rho_a.

Commitment, settled when a box is lifted (the team's next activity has begun): an open inform
about that box earns `commitment_bonus`, about another box `commitment_penalty`; either way it
closes. A command stays pending until a box is lifted (a command said on that very step stays).

Legality (`message_legality`): no command or inform about a box that is not at its place (on
the truck, or carried), no ask while she carries (her subgoal is the truck) and nothing once the
task is done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner import communication
from planner.movers.task import AT_PLACE, N_BOXES, SUBGOALS, TRUCK, MoversParams, MoversTask

NO_MESSAGE = communication.NO_MESSAGE
ROBOT_MESSAGES = (
    *(f"command-box-{k + 1}" for k in range(N_BOXES)),
    *(f"inform-box-{k + 1}" for k in range(N_BOXES)),
    "ask-which-box",
)
MESSAGE_TEXT = (
    *(f"Let's take box {k + 1}." for k in range(N_BOXES)),
    *(f"I'm going for box {k + 1}." for k in range(N_BOXES)),
    "Which box are you going for?",
)
COMMANDS = tuple(range(N_BOXES))
INFORMS = tuple(range(N_BOXES, 2 * N_BOXES))
ASK = 2 * N_BOXES
N_MESSAGES = len(ROBOT_MESSAGES)
MESSAGE_TYPE = ("command",) * N_BOXES + ("inform",) * N_BOXES + ("ask",)
MESSAGE_KINDS = communication.MESSAGE_KINDS
NO_UTTERANCE = communication.NO_UTTERANCE
N_UTTERANCE_SLOTS = len(SUBGOALS) + 1  # her subgoals, then silence
N_INTENTS = N_PENDING = 1 + N_BOXES  # none, box 1..3


def box_of(message: int) -> int:
    """The box a command or an inform is about, else -1."""
    return message % N_BOXES if 0 <= message < 2 * N_BOXES else -1


def utterance_text(k: int) -> str:
    return "I'm taking it to the truck." if k == TRUCK else f"I'm going for box {k + 1}."


def utterance_slot(utterance):
    """The slot of an utterance (a SUBGOALS index, or NO_UTTERANCE) in N_UTTERANCE_SLOTS."""
    return communication.utterance_slot(utterance, len(SUBGOALS))


def speech_steps(message: int, timestep_s: float) -> int:
    """Timesteps that saying `message` takes (`planner.communication.speech_steps`)."""
    return communication.speech_steps(MESSAGE_TEXT[message], timestep_s)


@dataclass(frozen=True)
class CommParams:
    """Eq. 1's rho_a, rho_b and h_RC (the paper's values for its kitchen: 1, 15, 3 s) and the
    commitment bonus and penalty of an inform (the paper's, Sec. 6.1)."""

    rho_a: float = 1.0
    rho_b: float = 15.0
    h_rc_s: float = 3.0
    commitment_bonus: float = 0.5
    commitment_penalty: float = -5.0

    def __post_init__(self):
        if not (self.rho_a > 0 and self.rho_b >= 1 and self.h_rc_s > 0):
            raise ValueError("need rho_a > 0, rho_b >= 1, h_rc_s > 0")
        if self.commitment_bonus < 0 or self.commitment_penalty > 0:
            raise ValueError("need commitment_bonus >= 0 and commitment_penalty <= 0")


def message_legality(task: MoversTask) -> np.ndarray:
    """(n_states, N_MESSAGES) bool: may the robot say message m in task state s (module doc)?"""
    legal = np.zeros((task.n_states, N_MESSAGES), bool)
    live = ~task.done
    for k in range(N_BOXES):
        open_box = live & (task.box_status[:, k] == AT_PLACE)
        legal[:, COMMANDS[k]] = legal[:, INFORMS[k]] = open_box
    legal[:, ASK] = live & ~task.carrying
    legal.setflags(write=False)
    return legal


class CommModel(communication.CommStates):
    """T_pc and R_pc as tables over (s_RC, message, box lifted this step); the heard context."""

    n_messages = N_MESSAGES
    n_intents = N_INTENTS
    n_pending = N_PENDING

    def __init__(self, params: CommParams | None = None, *, timestep_s: float | None = None):
        self.params = p = params or CommParams()
        self.timestep_s = float(MoversParams.timestep_s if timestep_s is None else timestep_s)
        if not self.timestep_s > 0:
            raise ValueError(f"need timestep_s > 0, got {timestep_s}")
        self._states(max(1, math.ceil(p.h_rc_s / self.timestep_s - 1e-9)))
        t_s = np.arange(self.t_cap + 1) * self.timestep_s
        self.cost_by_t = np.repeat(
            communication.eq1(t_s, p.rho_a, p.rho_b, p.h_rc_s)[:, None], N_MESSAGES, 1
        )
        self.cost_by_t[self.t_cap] = -p.rho_a  # outside the interval, or no message yet
        self._tabulate()

    def _heard(self, s_rc, message):
        """s_RC as she acts on this step: the message's command or inform taken in, t = 0."""
        last, t, intent, pending = self.decode(s_rc)
        message = np.asarray(message)
        box = np.where((message >= 0) & (message < 2 * N_BOXES), message % N_BOXES, -1)
        is_command = (message >= 0) & (message < N_BOXES)
        is_inform = (message >= N_BOXES) & (message < 2 * N_BOXES)
        pending = np.where(is_command, box + 1, pending)
        intent = np.where(is_inform, box + 1, intent)
        sent = message >= 0
        return self.encode(np.where(sent, message, last), np.where(sent, 0, t), intent, pending)

    def _step(self, s_rc, message, picked):
        last, t, intent, pending = self.decode(s_rc)
        message, picked = np.asarray(message), np.asarray(picked)
        sent = message >= 0
        last2 = np.where(sent, message, last)
        t2 = np.where(sent, 1, np.minimum(t + 1, self.t_cap))
        is_command = (message >= 0) & (message < N_BOXES)
        is_inform = (message >= N_BOXES) & (message < 2 * N_BOXES)
        pending2 = np.where(picked >= 0, 0, pending)
        pending2 = np.where(is_command, message % N_BOXES + 1, pending2)
        intent2 = np.where(is_inform, message % N_BOXES + 1, intent)
        settled = (picked >= 0) & (intent2 > 0)
        kept = settled & (picked == intent2 - 1)
        p = self.params
        reward = np.where(kept, p.commitment_bonus, np.where(settled, p.commitment_penalty, 0.0))
        intent2 = np.where(settled, 0, intent2)
        return self.encode(last2, t2, intent2, pending2), reward

    def _tabulate(self):
        n, m = self.n_states, N_MESSAGES + 1
        rc, msg, pk = np.meshgrid(
            np.arange(n), np.arange(m) - 1, np.arange(N_BOXES + 1) - 1, indexing="ij"
        )
        nxt, bonus = self._step(rc, msg, pk)
        self.next_table = nxt.astype(np.int64)
        self.bonus_table = bonus.astype(np.float64)
        rc2, msg2 = np.meshgrid(np.arange(n), np.arange(m) - 1, indexing="ij")
        self.heard_table = self._heard(rc2, msg2).astype(np.int64)
        self.cost_table = self._cost_table()
        for arr in (self.next_table, self.bonus_table, self.heard_table, self.cost_table):
            arr.setflags(write=False)

    def step(self, s_rc, message, picked):
        """(s_RC', commitment reward) of one step; `picked`: the box lifted in it, else -1."""
        idx = (s_rc, np.asarray(message) + 1, np.asarray(picked) + 1)
        return self.next_table[idx], self.bonus_table[idx]

    def describe(self, s_rc) -> dict:
        def box(k):
            return SUBGOALS[k - 1]

        return self._description(s_rc, ROBOT_MESSAGES, box, box)
