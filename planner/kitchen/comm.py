"""Communication capability (Sec. 4), its cost (Sec. 6.1, Eq. 1) and the communication state s_RC.

A_RC is the six messages of Appendix D; the human's utterance is "I am going to L_k" (k = 1..5).
s_RC = (latest robot message, time since it t_RC, committed intent s_RI, pending command), one
integer:

    s_RC = (((last + 1) * (t_cap + 1) + t) * N_INTENTS + intent) * N_PENDING + pending

with `last` = -1 for none, `t` the steps since the latest message saturated at t_cap = the
interruption interval in steps (t_cap also stands for "no message yet": outside the interval),
intent in {none, L3, L4, L6} (the landmarks the robot can inform about) and pending in
{none, L1, L2}: the station of a command the human has not yet acted on.

Cost of a message sent with t_RC seconds since the previous one (Eq. 1):
    R_c = -rho_a * exp((1 - t_RC / h_RC) * log rho_b)   if t_RC < h_RC  (inside the interruption interval)
    R_c = -rho_a                                          otherwise
so at t_RC = 0 it is -rho_a * rho_b and it falls to -rho_a at h_RC.

Inform commits the robot to an activity (s_RI): finishing that activity earns `commitment_bonus`;
finishing a different pour or refill while committed costs `commitment_penalty` (and clears it).
A command stays pending in s_RC until the human has cooked the sandwich it was about (then it is
consumed), so its effect can last from before she reaches the pantry until she has chosen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner import communication
from planner.kitchen.task import L3, L4, L6, LANDMARKS, TaskParams

NO_MESSAGE = communication.NO_MESSAGE
ROBOT_MESSAGES = (
    "command-sandwich-L1",
    "command-sandwich-L2",
    "inform-L3",
    "inform-L4",
    "inform-L6",
    "ask-where",
)
MESSAGE_TEXT = (
    "Please make the next sandwich at location 1.",
    "Please make the next sandwich at location 2.",
    "I am going to location 3.",
    "I am going to location 4.",
    "I am going back to refill juice (location 6).",
    "Where are you going?",
)
COMMAND_L1, COMMAND_L2, INFORM_L3, INFORM_L4, INFORM_L6, ASK = range(6)


def speech_steps(message: int, timestep_s: float) -> int:
    """Timesteps that saying `message` takes (`planner.communication.speech_steps`)."""
    return communication.speech_steps(MESSAGE_TEXT[message], timestep_s)


COMMANDS = (COMMAND_L1, COMMAND_L2)
INFORMS = (INFORM_L3, INFORM_L4, INFORM_L6)
MESSAGE_TYPE = ("command", "command", "inform", "inform", "inform", "ask")
MESSAGE_KINDS = communication.MESSAGE_KINDS
assert set(MESSAGE_TYPE) == set(MESSAGE_KINDS)

SUBGOALS = LANDMARKS[:5]  # X_H (L1..L5), and the human's utterances "I am going to L_k"
N_SUBGOALS = len(SUBGOALS)
NO_UTTERANCE = communication.NO_UTTERANCE
# an utterance as a slot of the response model and of the observation: L1..L5, then silence
N_UTTERANCE_SLOTS = len(SUBGOALS) + 1
INTENTS = ("none", "L3", "L4", "L6")  # s_RI
INTENT_LANDMARK = (-1, L3, L4, L6)  # the landmark of each intent (LANDMARKS index)
N_INTENTS = len(INTENTS)
PENDING = ("none", "L1", "L2")  # station of a command not yet acted on
N_PENDING = len(PENDING)


def utterance_text(k: int) -> str:
    return f"I am going to location {k + 1}."


def utterance_slot(utterance):
    """The slot of an utterance (a SUBGOALS index, or NO_UTTERANCE) in N_UTTERANCE_SLOTS."""
    return communication.utterance_slot(utterance, len(SUBGOALS))


@dataclass(frozen=True)
class CommParams:
    rho_a: float = 1.0
    rho_b: float = 15.0
    h_rc_s: float = 3.0
    commitment_bonus: float = 0.5
    commitment_penalty: float = -5.0

    def __post_init__(self):
        if not (self.rho_a > 0 and self.rho_b >= 1 and self.h_rc_s > 0):
            raise ValueError("need rho_a > 0, rho_b >= 1, h_rc_s > 0")


def message_cost(t_rc_s, params: CommParams):
    """R_c of Eq. (1) for a message sent t_rc_s seconds after the previous one (negative)."""
    return communication.eq1(t_rc_s, params.rho_a, params.rho_b, params.h_rc_s)


@dataclass(frozen=True)
class CommCost:
    """The price of communication: Eq. (1)'s rho_a and rho_b per message kind (MESSAGE_KINDS:
    command, inform, ask), the interruption interval h_RC and the commitment bonus and penalty.

    `CommCost.of(params)` is the study's reward (one rho_a, rho_b for every kind, as the paper).
    A protocol's `[planner.cost]` gives CommPlan's planner another one: what the robot believes a
    message costs, apart from what the study reports (`CommModel(params, cost)`)."""

    rho_a: tuple[float, ...] = (1.0, 1.0, 1.0)  # per MESSAGE_KINDS
    rho_b: tuple[float, ...] = (15.0, 15.0, 15.0)
    h_rc_s: float = 3.0
    commitment_bonus: float = 0.5
    commitment_penalty: float = -5.0

    def __post_init__(self):
        for name in ("rho_a", "rho_b"):  # a record's lists, or a mapping by kind
            v = getattr(self, name)
            v = (
                tuple(float(v[k]) for k in MESSAGE_KINDS)
                if isinstance(v, dict)
                else tuple(float(x) for x in v)
            )
            if len(v) != len(MESSAGE_KINDS):
                raise ValueError(f"{name}: expected one value per kind {MESSAGE_KINDS}, got {v}")
            object.__setattr__(self, name, v)
        if not (min(self.rho_a) > 0 and min(self.rho_b) >= 1 and self.h_rc_s > 0):
            raise ValueError("need rho_a > 0, rho_b >= 1, h_rc_s > 0")

    @classmethod
    def of(cls, params: CommParams) -> "CommCost":
        n = len(MESSAGE_KINDS)
        return cls(
            rho_a=(params.rho_a,) * n,
            rho_b=(params.rho_b,) * n,
            h_rc_s=params.h_rc_s,
            commitment_bonus=params.commitment_bonus,
            commitment_penalty=params.commitment_penalty,
        )

    def record(self) -> dict:
        """As a trial log's `planner_settings` names it: rho_a and rho_b by kind."""
        return {
            "rho_a": dict(zip(MESSAGE_KINDS, self.rho_a)),
            "rho_b": dict(zip(MESSAGE_KINDS, self.rho_b)),
            "h_rc_s": self.h_rc_s,
            "commitment_bonus": self.commitment_bonus,
            "commitment_penalty": self.commitment_penalty,
        }


class CommModel(communication.CommStates):
    """s_RC dynamics T_pc and the communication reward R_pc, batched over integer arrays.

    `params` fix s_RC (its memory of t_RC is `params.h_rc_s`) and, unless `cost` is given, the
    reward. `cost` (a planner's `[planner.cost]`) changes only the reward tables: s_RC and T_pc
    are the same as without it, so a planner priced apart reads the trial's s_RC as it is, and
    its h_RC may not exceed params.h_rc_s (s_RC does not remember t_RC beyond it)."""

    n_messages = len(ROBOT_MESSAGES)
    n_intents = N_INTENTS
    n_pending = N_PENDING

    def __init__(
        self,
        params: CommParams | None = None,
        cost: CommCost | None = None,
        *,
        timestep_s: float = TaskParams.timestep_s,
    ):
        """`timestep_s`: the task's step (TaskParams.timestep_s), in which t_RC is counted."""
        if not timestep_s > 0:
            raise ValueError(f"need timestep_s > 0, got {timestep_s}")
        self.params = p = params or CommParams()
        self.timestep_s = float(timestep_s)
        self.cost_params = c = cost or CommCost.of(p)
        if c.h_rc_s > p.h_rc_s + 1e-9:
            raise ValueError(
                f"cost h_rc_s {c.h_rc_s} exceeds s_RC's memory of t_RC, h_rc_s {p.h_rc_s}"
            )
        self._states(math.ceil(p.h_rc_s / self.timestep_s - 1e-9))
        # cost (t steps since the latest message, message) for a message sent now; t = t_cap is
        # "outside the interval, or no message yet"
        t_s = np.arange(self.t_cap + 1) * self.timestep_s
        kind = [MESSAGE_KINDS.index(k) for k in MESSAGE_TYPE]
        self.cost_by_t = np.stack(
            [communication.eq1(t_s, c.rho_a[j], c.rho_b[j], c.h_rc_s) for j in kind], axis=1
        )
        self.cost_by_t[self.t_cap] = [-c.rho_a[j] for j in kind]
        self._tabulate()

    def _apply_message(self, s_rc, message):  # the definition behind heard_table
        last, t, intent, pending = self.decode(s_rc)
        message = np.asarray(message)
        pending = np.select([message == COMMAND_L1, message == COMMAND_L2], [1, 2], pending)
        intent = np.select(
            [message == INFORM_L3, message == INFORM_L4, message == INFORM_L6], [1, 2, 3], intent
        )
        return self.encode(np.where(message >= 0, message, last), t, intent, pending)

    def _step(self, s_rc, message, activity_finished, human_cooked):  # behind next/bonus_table
        last, t, intent, pending = self.decode(s_rc)
        message = np.asarray(message)
        activity_finished = np.asarray(activity_finished)
        sent = message >= 0
        last2 = np.where(sent, message, last)
        # t counts steps since the latest message as seen at the next decision: one step after
        # sending, t_RC is one timestep
        t2 = np.where(sent, min(1, self.t_cap), np.minimum(t + 1, self.t_cap))
        pending2 = np.where(np.asarray(human_cooked), 0, pending)
        pending2 = np.select([message == COMMAND_L1, message == COMMAND_L2], [1, 2], pending2)
        intent_of_msg = np.select(
            [message == INFORM_L3, message == INFORM_L4, message == INFORM_L6], [1, 2, 3], 0
        )
        intent2 = np.where(intent_of_msg > 0, intent_of_msg, intent)
        intent_lm = np.array(INTENT_LANDMARK)[intent2]
        finished = (activity_finished >= 0) & (intent2 > 0)
        kept = finished & (activity_finished == intent_lm)
        reward = np.where(
            kept,
            self.cost_params.commitment_bonus,
            np.where(finished, self.cost_params.commitment_penalty, 0.0),
        )
        intent2 = np.where(finished, 0, intent2)
        return self.encode(last2, t2, intent2, pending2), reward

    def _tabulate(self):
        """T_pc, R_pc and the heard context as tables over every (s_RC, message, finished, cooked),
        from the definitions above: the planner's hot path then only indexes."""
        n, m = self.n_states, len(ROBOT_MESSAGES) + 1
        rc, msg, fin, ck = np.meshgrid(
            np.arange(n), np.arange(m) - 1, np.arange(7) - 1, np.arange(2), indexing="ij"
        )
        nxt, bonus = self._step(rc, msg, fin, ck.astype(bool))
        self.next_table = nxt.astype(np.int64)
        self.bonus_table = bonus.astype(np.float64)
        rc2, msg2 = np.meshgrid(np.arange(n), np.arange(m) - 1, indexing="ij")
        self.heard_table = self._apply_message(rc2, msg2).astype(np.int64)
        self.cost_table = self._cost_table()
        for arr in (self.next_table, self.bonus_table, self.heard_table, self.cost_table):
            arr.setflags(write=False)

    def step(self, s_rc, message, activity_finished, human_cooked):
        """T_pc and the commitment reward, for one step.

        `activity_finished`: landmark index (LANDMARKS order, L6 = 5) where the robot finished a
        pour or a refill during this step, else -1. `human_cooked`: the human cooked a sandwich
        during this step (consumes a pending command sent before this step).
        Returns (s_rc', commitment reward).
        """
        idx = (
            s_rc,
            np.asarray(message) + 1,
            np.asarray(activity_finished) + 1,
            np.asarray(human_cooked).astype(np.int64),
        )
        return self.next_table[idx], self.bonus_table[idx]

    def describe(self, s_rc) -> dict:
        return self._description(s_rc, ROBOT_MESSAGES, INTENTS.__getitem__, PENDING.__getitem__)
