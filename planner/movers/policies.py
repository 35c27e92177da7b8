"""The Movers robots behind `planner.robot.Policy` (reset / act / skip / update).

    policy.reset(observation, rng)
    decision = policy.act(observation)       # (a_R, a_RC)
    policy.update(observation)               # the next observation, with her a_H and utterance

- `DefaultRobot`: the task's default robot (`MoversTask.default_action`), the robot of the
  demonstrations; it never talks and keeps no belief.
- `planner.planned.PlannedPolicy`: DESPOT on the derived POMDP with the exact belief over x_H:
  Silent plans with A_RC empty, CommPlan with all seven messages.
- `HandCrafted`: Silent's action and Movers' own rules (the paper's Sec. 8 rules, read for this
  task):
  - stay silent inside the interruption interval;
  - inform "I'm going for box k" when the robot has chosen a box: its action starts a walk
    toward box k (the box its move brings it nearest to, among those it gets closer to) that it
    has not announced since its last change of box;
  - ask "Which box are you going for?" when her intent is ambiguous (max Pr(x_H) below
    `ambiguity`, 0.5 here: four subgoals, the kitchen's 0.35 was of five) and she carries
    nothing, at most once per box delivered.
"""

from __future__ import annotations


import numpy as np

from planner.movers import comm
from planner.planned import PlannedPolicy
from planner.robot import Decision, Observation  # noqa: F401 - read as policies.X too
from planner.movers.pomdp import MoversPOMDP
from planner.movers.task import AT_PLACE, DOWN, LEFT, N_BOXES, RIGHT, UP, MoversTask
from planner.solver.despot import Despot
from planner.solver.settings import DespotSettings


class DefaultRobot:
    name = "default"
    search_budget_s = 0.0

    def __init__(self, task: MoversTask):
        self.task = task

    def reset(self, observation: Observation, rng: np.random.Generator) -> None:
        pass

    def act(self, observation: Observation) -> Decision:
        return Decision(int(self.task.default_action[observation.state]))

    def skip(self, observation: Observation) -> None:
        pass

    def update(self, observation: Observation) -> None:
        pass


class HandCrafted(PlannedPolicy):
    """Silent's action plus Movers' rules (module doc)."""

    def __init__(self, *args, ambiguity: float = 0.5, **kwargs):
        super().__init__(*args, **kwargs)
        self.ambiguity = float(ambiguity)
        self.legal = comm.message_legality(self.pomdp.task)

    def reset(self, observation, rng):
        super().reset(observation, rng)
        self._announced = None  # the box last announced
        self._asked_at = None  # boxes left when it last asked

    def heading(self, s: int, a_r: int) -> int:
        """The box the robot's move brings it nearest to, among the boxes at their place it gets
        closer to; -1 for no such move (a stay, a hold, carrying)."""
        task = self.pomdp.task
        if task.carrying[s] or a_r not in (UP, DOWN, LEFT, RIGHT):
            return -1
        r = int(task.robot_cell[s])
        to = int(task.walk_to(r, a_r))
        best, box = np.inf, -1
        for k in range(N_BOXES):
            if task.box_status[s, k] != AT_PLACE:
                continue
            d0, d1 = (
                task.walk_distance[r, task.box_cell[k]],
                task.walk_distance[to, task.box_cell[k]],
            )
            if d1 < d0 and d1 < best:
                best, box = d1, k
        return box

    def act(self, observation: Observation) -> Decision:
        a_r, _, stats = self._plan(observation)
        return self._decide(observation, a_r, self._rule(observation, a_r), stats)

    def _rule(self, observation: Observation, a_r: int) -> int:
        task, cm = self.pomdp.task, self.pomdp.comm
        s, s_rc = observation.state, observation.comm_state
        if cm.in_interruption_interval(s_rc):
            return comm.NO_MESSAGE
        box = self.heading(s, a_r)
        if box >= 0 and box != self._announced and self.legal[s, comm.INFORMS[box]]:
            return comm.INFORMS[box]
        left = int(task.at_place_mask[s])
        if (
            self.belief.max() < self.ambiguity
            and self._asked_at != left
            and self.legal[s, comm.ASK]
        ):
            return comm.ASK
        return comm.NO_MESSAGE

    def update(self, observation: Observation) -> None:
        super().update(observation)
        said = observation.message
        if said in comm.INFORMS:
            self._announced = comm.box_of(said)
        if said == comm.ASK and self._last is not None:
            self._asked_at = int(self.pomdp.task.at_place_mask[self._last[0]])


CONDITIONS = ("Silent", "Hand-crafted", "CommPlan")


def make_policy(
    condition: str,
    task: MoversTask,
    comm_model: comm.CommModel,
    human_model,
    settings: DespotSettings | None = None,
    *,
    ambiguity: float = 0.5,
    prefer_default: float = 0.0,
    message_margin: float = 0.0,
):
    """The Movers robot of `condition` ("default", or one of CONDITIONS) with the robot's model
    of her `human_model`, the solver's `settings` (K, D, budget), Hand-crafted's ask threshold
    `ambiguity`, and the root's margins: a task action must beat the default robot's by
    `prefer_default`, a message by `message_margin` (a message's cost is certain, its gain a
    K-scenario estimate; 0, 0: the reference's rule)."""
    if condition == "default":
        return DefaultRobot(task)
    if condition not in CONDITIONS:
        raise ValueError(f"unknown Movers condition {condition!r}; expected one of {CONDITIONS}")
    settings = settings or DespotSettings()
    messages = tuple(range(comm.N_MESSAGES)) if condition == "CommPlan" else ()
    pomdp = MoversPOMDP(task, comm_model, human_model, messages=messages)
    margin = [prefer_default] * pomdp.n_actions
    margin[len(margin) - len(messages) :] = [message_margin] * len(messages)
    solver = Despot(pomdp, settings, prefer_default=prefer_default, action_margin=margin)
    if condition == "Hand-crafted":
        return HandCrafted(condition, pomdp, solver, settings=settings, ambiguity=ambiguity)
    return PlannedPolicy(condition, pomdp, solver, settings=settings)
