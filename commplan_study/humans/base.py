"""`HumanSource`: what the trial asks of the human it runs with, whoever she is.

Each step of a trial (`commplan_study.domains.kitchen.trial.KitchenEnv`) goes: the robot decides (a_R, a_RC);
the environment asks the human for her action and utterance with `act`, given the task state and
the comm state as they were when the step began and the robot message said on this step; then the
task moves on. A source is

- simulated (`domains.kitchen.simulated`): the ground-truth person of a simulated study, drawn from a
  population; she reacts to the robot's messages;
- recorded (`domains.kitchen.recorded`): the human of an earlier trial, replayed open-loop;
- live (`domains.kitchen.live`: a person at a browser page, her key presses arriving from the web
  server, one step per 0.3 s): `act` returns the move key she held or last pressed during the
  step (wait if none; wait, too, while she holds Space through an activity) and her latest
  "I am going to L_k", if she said one; `true_subgoal` is None, as nobody knows it.

The robot never sees the source: it sees the task state and her actions and utterances, as with
a person. `true_subgoal` is for the log (and the Oracle reference), never for the study conditions.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class HumanSource(Protocol):
    source: str  # written to the log as `human_source`: simulated | recorded | live
    can_be_influenced: bool  # can the robot's messages change what she does?

    def reset(self, rng: np.random.Generator) -> None:
        """At the start of a trial; `rng` is the human's own stream of the trial seed."""

    def act(self, state: int, comm_state: int, message: int) -> tuple[int, int]:
        """(a_H, utterance) of this step: a HUMAN_ACTIONS index and a SUBGOALS index or
        comm.NO_UTTERANCE, for task state s and comm state s_RC at the start of the step and the
        robot's message of this step (comm.NO_MESSAGE for none)."""

    def true_subgoal(self) -> int | None:
        """Her subgoal x_H now (a SUBGOALS index), or None if finished or unknown."""

    def describe(self) -> dict:
        """What the log's metadata records about her (`human`)."""
