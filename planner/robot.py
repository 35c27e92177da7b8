"""What a robot of any domain sees, decides and is (Sec. 3, 7): `Observation`, `Decision`, and
the `Policy` interface the trial loop and the live planner process call, the same for the
kitchen's robots (`planner.kitchen.policies`) and Movers' (`planner.movers.policies`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from planner.communication import NO_MESSAGE, NO_UTTERANCE


@dataclass(frozen=True)
class Observation:
    """What the robot sees after a step: the task state and s_RC, her motion and utterance,
    and its own action and message; `true_subgoal` (x_H) is for the log and the Oracle only."""

    step: int
    state: int
    comm_state: int
    human_action: int | None = None
    utterance: int = NO_UTTERANCE
    robot_action: int | None = None
    message: int = NO_MESSAGE
    true_subgoal: int | None = None


@dataclass(frozen=True)
class Decision:
    robot_action: int
    message: int = NO_MESSAGE
    belief: np.ndarray | None = None  # Pr(x_H) over the subgoals after this step's update, if kept
    stats: dict = field(default_factory=dict)  # planner statistics: time_s, effort, ...
    # a typed model's posterior over the person type (`TypedHumanModel.theta_record`), else None
    theta_belief: dict | None = None


class Policy(Protocol):
    name: str

    def reset(self, observation: Observation, rng: np.random.Generator) -> None: ...

    def act(self, observation: Observation) -> Decision: ...

    def skip(self, observation: Observation) -> None: ...  # a step decided without it

    def update(self, observation: Observation) -> None: ...
