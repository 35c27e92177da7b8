"""Robot policies behind one interface, as the trial loop sees them.

A policy is reset once per trial, asked for a decision every step and told what happened:

    policy.reset(observation, rng)
    decision = policy.act(observation)        # (a_R, a_RC) within the policy's budget
    policy.update(observation)                # the next observation, incl. the human's a_H, a_HC

`Observation` carries what the robot senses: the task state s (fully observed, Sec. 3), its own
comm state s_RC, the human's last action and utterance. `true_subgoal` is filled in by the trial
loop for reference policies that are told x_H (the Oracle); the study conditions never read it.
"""

from __future__ import annotations

import numpy as np

from planner.kitchen import comm
from planner.planned import PlannedPolicy
from planner.robot import Decision, Observation, Policy  # noqa: F401 - read as policies.X too
from planner.kitchen.pomdp import message_legality
from planner.kitchen.task import (
    GO_CUP,
    GO_REFILL,
    HAVE_INGREDIENTS,
    L1,
    L2,
    L3,
    L4,
    L5,
    NEED_INGREDIENTS,
    KitchenTask,
)


class GreedyNoComm:
    """The `greedy` robot: the planner's default policy (`KitchenTask.greedy_action`) on its own,
    not one of the paper's conditions; it records the demonstrations the human model learns from.

    Fills the nearest unfilled cup whose landmark the human is not near, refills when the pitcher
    is empty, waits when every open cup is blocked. It never communicates and keeps no belief.
    """

    name = "greedy"
    search_budget_s = 0.0  # it decides at once: no search to leave time for

    def __init__(self, task: KitchenTask):
        self.task = task

    def reset(self, observation: Observation, rng: np.random.Generator) -> None:
        pass

    def update(self, observation: Observation) -> None:
        pass

    def skip(self, observation: Observation) -> None:
        pass

    def act(self, observation: Observation) -> Decision:
        return Decision(int(self.task.greedy_action[observation.state]))


class HandCrafted(PlannedPolicy):
    """Silent's action selection plus the four rules of Sec. 8:

    - ask when the human's intent is ambiguous (max Pr(x_H) < ambiguity, 0.35 in the paper);
    - inform when the robot has selected its next activity (for the activities that have a
      message: the cups at L3, L4 and the refill at L6);
    - command if the robot anticipates interference and the human is at the pantry: her likeliest
      station is on the side (L1/L3 or L2/L4) where the robot is going, so ask for the other one;
    - stay silent inside the interruption interval.

    Two limits the paper does not state are switches (off: the four rules alone): `ask_once`, ask
    at most once a trial (the belief blurs at every hand-over, pantry to station, station to
    wrapping, where the learned model has seen few people, and the rule asks at each of them);
    `inform_once`, announce each activity once a trial (the arm may switch targets back and forth
    while it waits, which is not a new plan, and Silent's planner tops the pitcher up whenever the
    cups are blocked, which is not a second refill to announce).
    """

    INFORM_FOR_TARGET = {
        GO_CUP + 2: comm.INFORM_L3,
        GO_CUP + 3: comm.INFORM_L4,
        GO_REFILL: comm.INFORM_L6,
    }  # go-cup-L3, go-cup-L4, go-refill-L6
    TARGET_OF_INFORM = {m: a for a, m in INFORM_FOR_TARGET.items()}
    # the side of the kitchen of each cup (a cup's target index is its landmark's): L1 and L3 are
    # on the left
    SIDE_OF_CUP = {L1: "left", L3: "left", L2: "right", L4: "right"}

    def __init__(
        self,
        *args,
        ambiguity: float = 0.35,
        ask_once: bool = False,
        inform_once: bool = False,
        **kwargs,
    ):
        super().__init__(*args, **kwargs)
        self.ambiguity = float(ambiguity)
        self.ask_once, self.inform_once = bool(ask_once), bool(inform_once)
        # the rule CommPlan's messages obey (pomdp.message_legality): no inform about an activity
        # already done or not needed (a refill with the pitcher holding what the cups need),
        # which could only be broken and paid for with the commitment penalty
        self.legal = message_legality(self.pomdp.task)

    def reset(self, observation, rng):
        super().reset(observation, rng)
        self._announced = set()  # the robot targets announced so far
        self._asked = False  # the robot has asked this trial
        self._last_going = None  # the messaged target the robot was last heading for
        self._watching = False  # this step's rule looked for a new activity (not silenced first)
        self._decided = comm.NO_MESSAGE  # the message this step's rule chose

    def act(self, observation: Observation) -> Decision:
        a_r, _, stats = self._plan(observation)
        return self._decide(observation, a_r, self._rule(observation, a_r), stats)

    def _rule(self, observation, a_r) -> int:
        self._watching = False
        self._decided = self._rule_message(observation, a_r)
        return self._decided

    def _rule_message(self, observation, a_r) -> int:
        task, cm = self.pomdp.task, self.pomdp.comm
        s, s_rc = observation.state, observation.comm_state
        if cm.in_interruption_interval(s_rc):
            return comm.NO_MESSAGE
        target = task.robot_pos_target[task.robot_pos[s]]
        going = a_r if a_r in self.INFORM_FOR_TARGET else None
        at_pantry = task.human_cell[s] == task.landmark_cell["L5"]
        if at_pantry and int(task.stage(s)) in (NEED_INGREDIENTS, HAVE_INGREDIENTS):
            robot_side = self.SIDE_OF_CUP.get(
                a_r - GO_CUP if GO_CUP <= a_r < GO_CUP + 4 else int(target)
            )
            # her likely station: the belief over L1/L2, or, while she is still at the pantry
            # (x_H = L5), where the model says she goes from there
            # (a typed model: summed over the latent values of each subgoal)
            hm = self.human_model
            f = hm.features(np.array([s]), np.array([s_rc]))[0]
            sub, marg = hm.subgoal_of, self.subgoal_belief
            at_l5 = np.where(sub == L5, self.belief, 0.0)
            p_l1 = marg[L1] + at_l5 @ hm.T_px[f][:, sub == L1].sum(1)
            p_l2 = marg[L2] + at_l5 @ hm.T_px[f][:, sub == L2].sum(1)
            likely = "left" if p_l1 > p_l2 else "right" if p_l2 > p_l1 else None
            _, _, _, pending = cm.decode(s_rc)
            command = comm.COMMAND_L2 if robot_side == "left" else comm.COMMAND_L1
            if (
                robot_side is not None
                and robot_side == likely
                and int(pending) == 0
                and self.legal[s, command]
            ):
                return command
        # the robot has selected a new activity: a target other than the one it pursued last step
        self._watching = True
        if (
            going is not None
            and going != self._last_going
            and not (self.inform_once and going in self._announced)
            and self.legal[s, self.INFORM_FOR_TARGET[going]]
        ):
            return self.INFORM_FOR_TARGET[going]
        if (
            self.subgoal_belief.max() < self.ambiguity
            and not (self.ask_once and self._asked)
            and self.legal[s, comm.ASK]
        ):
            return comm.ASK
        return comm.NO_MESSAGE

    def update(self, observation: Observation) -> None:
        # the rules' memory follows what the robot did and said, not what it decided: a live
        # step's decision that missed its deadline was never said (web.planner_process)
        super().update(observation)
        a_r, said = observation.robot_action, observation.message
        if said == comm.ASK:
            self._asked = True
        if said in self.TARGET_OF_INFORM:
            self._announced.add(self.TARGET_OF_INFORM[said])
        # a new activity is seen once the rule's decision for it was carried out (an inform that
        # was dropped is still owed)
        if self._watching and said == self._decided and a_r in self.INFORM_FOR_TARGET:
            self._last_going = a_r
        self._watching = False
