"""What every domain's communication model shares (CommPlan, Sec. 5): Eq. 1's cost of a message,
and how long the robot takes to say one. A domain's `comm` module (`planner.kitchen.comm`,
`planner.movers.comm`) has its own messages, s_RC and legality, and prices them with these.
"""

from __future__ import annotations

import math

import numpy as np

# the kinds of a robot's message (Sec. 5): it commands her, informs her of its own intent, or
# asks hers; every domain's messages are of these kinds
MESSAGE_KINDS = ("command", "inform", "ask")

# no message this step (a_RC empty), no utterance of hers: every domain's index of "none"
NO_MESSAGE = -1
NO_UTTERANCE = -1


def utterance_slot(utterance, n_subgoals: int):
    """The slot of an utterance (a subgoal's index, or NO_UTTERANCE) among n_subgoals + 1: the
    subgoals, then silence (the response model's last column)."""
    u = np.asarray(utterance)
    return np.where(u == NO_UTTERANCE, n_subgoals, u)


# words per second of the robot's speech: conversational English runs at about 150 words a minute
# (Yuan, Liberman & Cieri 2006, "Towards an integrated understanding of speaking rate in conversation")
SPEAKING_RATE_WPS = 2.5


def eq1(t_rc_s, rho_a: float, rho_b: float, h_rc_s: float):
    """R_c of Eq. (1) for a message sent t_rc_s seconds after the previous one (negative):
    -rho_a * rho_b^(1 - t_RC / h_RC) within the interruption interval h_RC, -rho_a after it."""
    t = np.asarray(t_rc_s, dtype=float)
    r = -rho_a * np.exp((1.0 - t / h_rc_s) * math.log(rho_b))
    return np.where(t < h_rc_s, r, -rho_a)


def speech_steps(text: str, timestep_s: float) -> int:
    """Timesteps that saying `text` takes (its word count at SPEAKING_RATE_WPS), at least 1: a
    fact of the robot's own speech, which the simulated person hears and its model can price."""
    return max(1, math.ceil(len(text.split()) / SPEAKING_RATE_WPS / timestep_s - 1e-9))


class CommStates:
    """s_RC of every domain (Sec. 5): (latest robot message, steps since it t, committed intent,
    pending command) as one integer,

        s_RC = (((last + 1) * (t_cap + 1) + t) * n_intents + intent) * n_pending + pending,

    `last` = -1 for none; t saturates at t_cap, the interruption interval in steps (t_cap also
    stands for "no message yet"); intent and pending 0 for none. A domain's `CommModel` says what
    its messages do to s_RC (its `heard_table`, `next_table` and `bonus_table`) and prices them
    (`cost_by_t`, Eq. 1 per message); this base holds the encoding and the lookups every domain
    shares. `_states(t_cap)` sets the sizes; `_cost_table()` tabulates Eq. 1 over (s_RC,
    message)."""

    n_messages: int
    n_intents: int
    n_pending: int

    def _states(self, t_cap: int) -> None:
        self.t_cap = int(t_cap)
        self.n_states = (self.n_messages + 1) * (self.t_cap + 1) * self.n_intents * self.n_pending
        self.initial = int(self.encode(NO_MESSAGE, self.t_cap, 0, 0))

    def encode(self, last, t, intent, pending):
        s = (np.asarray(last) + 1) * (self.t_cap + 1) + np.asarray(t)
        return (s * self.n_intents + np.asarray(intent)) * self.n_pending + np.asarray(pending)

    def decode(self, s_rc):
        """(last message, steps since it, intent, pending command) of s_rc."""
        s_rc = np.asarray(s_rc)
        pending = s_rc % self.n_pending
        rest = s_rc // self.n_pending
        intent = rest % self.n_intents
        rest = rest // self.n_intents
        return rest // (self.t_cap + 1) - 1, rest % (self.t_cap + 1), intent, pending

    def t_rc_s(self, s_rc):
        """Seconds since the latest message, or inf when there was none."""
        last, t, _, _ = self.decode(s_rc)
        return np.where(last < 0, np.inf, t * self.timestep_s)

    def in_interruption_interval(self, s_rc):
        last, t, _, _ = self.decode(s_rc)
        return (last >= 0) & (t < self.t_cap)

    def _cost_table(self) -> np.ndarray:
        """Eq. 1's cost (n_states, n_messages + 1) of each message said in each s_RC (column 0:
        silence, 0), from `cost_by_t` (t steps since the latest message, message): t = t_cap is
        "outside the interval, or no message yet"."""
        rc, msg = np.meshgrid(
            np.arange(self.n_states), np.arange(self.n_messages + 1) - 1, indexing="ij"
        )
        last, t, _, _ = self.decode(rc)
        m = np.maximum(msg, 0)
        c = np.where(last < 0, self.cost_by_t[self.t_cap, m], self.cost_by_t[t, m])
        return np.where(msg >= 0, c, 0.0).astype(np.float64)

    def cost(self, s_rc, message):
        """R_pc: Eq. (1) for the message said in comm state s_rc (0 for silence)."""
        return self.cost_table[s_rc, np.asarray(message) + 1]

    def apply_message(self, s_rc, message):
        """s_RC with this step's message heard (pending command, committed intent) but before
        time moves on: the communication context in which she acts on this step (s_F)."""
        return self.heard_table[s_rc, np.asarray(message) + 1]

    def _description(self, s_rc, messages, intent_name, pending_name) -> dict:
        last, t, intent, pending = (int(v) for v in self.decode(s_rc))
        return {
            "last_message": None if last < 0 else messages[last],
            "t_rc_s": None if last < 0 else round(t * self.timestep_s, 6),
            "in_interruption_interval": bool(last >= 0 and t < self.t_cap),
            "committed_intent": None if intent == 0 else intent_name(intent),
            "pending_command": None if pending == 0 else pending_name(pending),
        }
