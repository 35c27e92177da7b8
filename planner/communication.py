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
