"""The kitchen as an environment, in the manner of Gymnasium:

    env = KitchenEnv(task, comm_model, human, max_steps=1500)
    observation, info = env.reset(seed)
    observation, reward, terminated, truncated, info = env.step(robot_action, message)

The human source (`humans.base.HumanSource`) is inside the environment: the robot acts, she acts,
the task moves on. One step (Sec. 3-6):

    human.act(s, s_RC, a_RC) -> (a_H, a_HC)
    task: s' ~ T(.|s, a_H, a_R); task reward, collision, safety stop
    comm: the cost of a_RC (Eq. 1), the commitment reward, s_RC' = T_pc(s_RC, a_RC, ...)

`observation` is what the robot senses (`planner.kitchen.policies.Observation`); `reward` is the shared
reward of the step (task + communication); `terminated`: all four meals are done; `truncated`: the
step limit was reached first (then the trial is not completed). `info["record"]` is the step as
the log records it (schema v1, ARCHITECTURE.md). The agents' view (`robot_action_names` ...
`observe`, at the end of the class) names the actions and observed fields from the models, for
`trial.parallel`'s PettingZoo environment; it draws nothing.

Randomness: one generator from the trial seed, split into independent streams for the task, the
human and the policy (`trial_streams`), so a policy that draws more or fewer numbers cannot change
what the human or the task do. Common random numbers for the arm, as for the participant: the
n-th pour or refill of a trial draws its per-step finishing uniforms from its own stream (the task
stream's n-th child), so in every condition it finishes after the same number of steps of work.
With one shared stream a pour's geometric duration (mean 24, sd 23.5 steps) was drawn afresh per
condition and swamped the paired differences.
"""

from __future__ import annotations

import functools

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.humans.base import HumanSource
from commplan_study.seeds import trial_streams
from planner.kitchen import comm
from planner.kitchen.policies import Observation
from planner.kitchen.pomdp import message_legality
from planner.kitchen.task import (
    HUMAN_ACTIONS,
    HUMAN_WAIT,
    L5,
    L6,
    LANDMARKS,
    N_CUPS,
    N_PROGRESS,
    POUR,
    ROBOT_ACTIONS,
    WAIT,
    KitchenTask,
)

DEFAULT_MAX_STEPS = 1500  # 450 s: three times the paper's slowest mean task time


def _never() -> bool:
    return False


def retreated(task: KitchenTask, s: int, s2: int) -> int | None:
    """State `s2` (the step from `s` with the arm held) with the arm one waypoint back toward
    home instead (the hold limit's retreat), or None where that would put the end effector in
    her hand's cell before or after her move, or is not a state of the task."""
    rpos = int(task.robot_pos[s2])
    if rpos == 0:
        return None  # home already
    back = 0 if int(task.robot_pos_index[rpos]) == 0 else rpos - 1
    x, y = (int(v) for v in task.robot_pos_xy[back])
    cell = int(task.human_cell[s2])
    if y * task.nx + x in (cell, int(task.human_cell[s])):
        return None
    sizes = (
        task.n_cells,
        N_PROGRESS,
        task.n_robot_pos,
        1 << N_CUPS,
        task.params.pitcher_capacity + 1,
    )
    prod = np.ravel_multi_index(
        (cell, int(task.human_progress[s2]), back, int(task.cups_mask[s2]), int(task.pitcher[s2])),
        sizes,
    )
    i = int(np.searchsorted(task.prod_ids, prod))
    return i if i < task.prod_ids.size and task.prod_ids[i] == prod else None


class KitchenEnv:
    """The kitchen task with its communication and a human in it (module doc)."""

    def __init__(
        self,
        task: KitchenTask,
        comm_model: comm.CommModel,
        human: HumanSource,
        *,
        max_steps: int = DEFAULT_MAX_STEPS,
        hold_retreat_steps: int | None = None,
    ):
        if max_steps < 1:
            raise BadInput(f"expected an integer >= 1, got {max_steps}", field="max_steps")
        if hold_retreat_steps is not None and hold_retreat_steps < 1:
            raise BadInput(
                f"expected an integer >= 1, got {hold_retreat_steps}", field="hold_retreat_steps"
            )
        self.task, self.comm_model, self.human = task, comm_model, human
        self.max_steps = int(max_steps)
        self.hold_retreat_steps = hold_retreat_steps
        self.timestep_s = task.params.timestep_s
        self._working_cells = {task.landmark_cell[k] for k in LANDMARKS[: L5 + 1]}

    @property
    def unwrapped(self) -> "KitchenEnv":
        return self

    def reset(self, seed: int) -> tuple[Observation, dict]:
        """Start trial `seed`; the info holds the policy's stream of it (`policy_rng`)."""
        task_rng, human_rng, policy_rng = trial_streams(seed)
        self._task_rng = task_rng
        self._arm_streams: list[np.random.Generator] = []
        self._n_finished = 0
        self.k = 0
        self.held = 0  # consecutive safety-stop steps so far (the hold limit's count)
        self._retreating = False
        self.state, self.comm_state = self.task.start, self.comm_model.initial
        self.human.reset(human_rng)
        return Observation(
            step=0,
            state=self.state,
            comm_state=self.comm_state,
            true_subgoal=self.human.true_subgoal(),
        ), {"policy_rng": policy_rng}

    def _arm_uniform(self, s: int, a_r: int) -> float:
        """The uniform that decides whether the arm's pour or refill finishes on this step."""
        if self.task.p_finish[s, a_r] <= 0:
            return 1.0  # not working on a pour or refill: nothing can finish
        while len(self._arm_streams) <= self._n_finished:
            self._arm_streams.extend(self._task_rng.spawn(1))
        return self._arm_streams[self._n_finished].random()

    def step(self, robot_action: int, message: int, robot: dict | None = None):
        """One step. `robot` is what the robot adds to the step's record: its `belief` (a
        distribution over SUBGOALS, or None), its `planner` statistics and, a typed robot's,
        `theta_belief` (`planner.kitchen.typed_model.TypedHumanModel.theta_record`)."""
        task, cm, k = self.task, self.comm_model, self.k
        s, s_rc = self.state, self.comm_state
        a_r, msg = int(robot_action), int(message)
        subgoal = self.human.true_subgoal()
        a_h, utter = self.human.act(s, s_rc, msg)
        # an occlusion stop (a simulated person's `hand_lost`): the arm stays static, as `pour`
        # that cannot finish leaves it (no motion, no pour progress), whatever the robot chose
        lost = bool(getattr(self.human, "hand_lost", _never)())
        a_move = POUR if lost else a_r
        u = 1.0 if lost else self._arm_uniform(s, a_r)
        s2 = int(
            task.sample_next(np.array([s]), np.array([a_h]), np.array([a_move]), np.array([u]))[0]
        )
        stopped = bool(task.safety_stop[s, a_r]) and not lost
        retreat = False
        if stopped and self.hold_retreat_steps is not None:
            self._retreating |= self.held >= self.hold_retreat_steps
            if self._retreating and not task.collision[s, a_h, a_move]:
                s_back = retreated(task, s, s2)
                retreat = s_back is not None
                s2 = s_back if retreat else s2
        elif not stopped:
            self._retreating = False
        if retreat and int(task.robot_pos[s2]) == 0:
            self._retreating = False  # home: the robot's actions again
        self.held = 0 if retreat or not stopped else self.held + 1
        finished = int(task.activity_finished(s, s2))
        self._n_finished += finished >= 0
        cost = float(cm.cost(s_rc, msg))
        s_rc2, bonus = cm.step(s_rc, msg, finished, bool(task.cooked(s, s2)))
        s_rc2 = int(s_rc2)
        r_task = float(task.reward[s, a_h, a_move])
        r_comm = cost + float(bonus)
        terminated = bool(task.done[s2])
        truncated = not terminated and k + 1 >= self.max_steps
        robot = robot or {}
        belief = robot.get("belief")
        record = {
            "step": k,
            "t_s": round(k * self.timestep_s, 9),
            "state": task.describe(s),
            "next_state": s2,
            "human": {
                "action": HUMAN_ACTIONS[a_h],
                "utterance": None if utter == comm.NO_UTTERANCE else comm.SUBGOALS[utter],
                "subgoal": None if subgoal is None else comm.SUBGOALS[subgoal],
                "activity": self._human_activity(s, s2, a_h),
            },
            "robot": {
                "action": ROBOT_ACTIONS[a_r],
                "message": None if msg == comm.NO_MESSAGE else comm.ROBOT_MESSAGES[msg],
                "activity": "retreating"
                if retreat
                else self._robot_activity(s, s2, WAIT if lost else a_r),
            },
            "comm_state": cm.describe(s_rc),
            "belief": None
            if belief is None
            else {g: float(p) for g, p in zip(comm.SUBGOALS, belief)},
            "reward": {
                "task": r_task,
                "comm": r_comm,
                "total": r_task + r_comm,
                "commitment": float(bonus),
            },
            "collision": bool(task.collision[s, a_h, a_move]),
            "safety_stop": stopped and not retreat,
            "occlusion_stop": lost,
            "terminated": terminated,
            "truncated": truncated,
            "planner": robot.get("planner", {}),
        }
        if retreat:  # the hold limit's retreat (module doc); absent on every other step
            record["retreat"] = True
        if robot.get("theta_belief") is not None:
            # a typed robot's posterior over her type (log schema: optional, so an untyped
            # robot's records are what they were)
            record["theta_belief"] = robot["theta_belief"]
        self.k, self.state, self.comm_state = k + 1, s2, s_rc2
        observation = Observation(
            step=k + 1,
            state=s2,
            comm_state=s_rc2,
            human_action=a_h,
            utterance=utter,
            robot_action=a_r,
            message=msg,
            true_subgoal=self.human.true_subgoal(),
        )
        info = {
            "record": record,
            "message": msg,
            "utterance": utter,
            # the words, for the log's dialogue (`trial.wrappers.TrialLogging`)
            "message_text": None if msg == comm.NO_MESSAGE else comm.MESSAGE_TEXT[msg],
            "utterance_text": None if utter == comm.NO_UTTERANCE else comm.utterance_text(utter),
        }
        return observation, r_task + r_comm, terminated, truncated, info

    def close(self) -> None:
        pass

    # --- the agents' view, what `trial.parallel` builds its spaces from: names and sizes read
    # from the models, so a second domain's environment provides its own; nothing here draws

    @property
    def robot_action_names(self) -> tuple[str, ...]:
        """A_R u A_RC, indexed as the POMDP's actions (`planner.kitchen.pomdp`): the task actions,
        then the messages."""
        return ROBOT_ACTIONS + comm.ROBOT_MESSAGES

    @property
    def human_action_names(self) -> tuple[str, ...]:
        return HUMAN_ACTIONS

    @property
    def utterance_names(self) -> tuple[str, ...]:
        """What she may say, "I am going to L_k": one per subgoal."""
        return comm.SUBGOALS

    def robot_action(self, index: int) -> tuple[int, int]:
        """(a_R, a_RC) of POMDP action `index` in the current state: while it speaks the arm
        carries on with what it was doing (`task.continue_action`), as in the POMDP."""
        n_task = len(ROBOT_ACTIONS)
        if index < n_task:
            return int(index), comm.NO_MESSAGE
        return int(self.task.continue_action[self.state]), int(index) - n_task

    def human_action(self, action: int, utterance: int | None) -> tuple[int, int]:
        """(a_H, utterance) as `HumanSource.act` returns them; `utterance` an index of
        `utterance_names`, or None when she says nothing."""
        return int(action), comm.NO_UTTERANCE if utterance is None else int(utterance)

    @functools.cached_property
    def _message_legal(self) -> np.ndarray:
        return message_legality(self.task)

    def robot_action_mask(self) -> np.ndarray:
        """Which of `robot_action_names` the robot may choose now: the task's legal robot
        actions (`task.legal_robot`) and the messages `message_legality` allows (the rule
        CommPlan's and Hand-crafted's messages obey)."""
        s = self.state
        return np.concatenate([self.task.legal_robot[s], self._message_legal[s]])

    def observation_sizes(self) -> dict[str, int]:
        """Each field of `observe`'s dict and how many values it takes (for her action and
        utterance, the robot's action and message, the last value is "none": the first step,
        or silence)."""
        task = self.task
        return {
            "step": self.max_steps + 1,
            "state": task.n_states,
            "human_cell": task.n_cells,
            "human_progress": N_PROGRESS,
            "robot_position": task.n_robot_pos,
            "cups_filled": 1 << N_CUPS,
            "pitcher": task.params.pitcher_capacity + 1,
            "comm_state": self.comm_model.n_states,
            "human_action": len(HUMAN_ACTIONS) + 1,
            "utterance": comm.N_UTTERANCE_SLOTS,
            "robot_action": len(ROBOT_ACTIONS) + 1,
            "message": len(comm.ROBOT_MESSAGES) + 1,
        }

    def observe(self, observation: Observation) -> dict[str, int]:
        """`observation` as the integers of `observation_sizes`: what the robot senses (Sec. 3),
        the task state (its index and its factors: her cell and progress, the arm's position,
        the filled cups as a bit mask, the pitcher), s_RC, her motion and utterance and the
        robot's own action and message of the step before. Never her subgoal x_H."""
        task, s = self.task, int(observation.state)
        none_h, none_r = len(HUMAN_ACTIONS), len(ROBOT_ACTIONS)
        return {
            "step": int(observation.step),
            "state": s,
            "human_cell": int(task.human_cell[s]),
            "human_progress": int(task.human_progress[s]),
            "robot_position": int(task.robot_pos[s]),
            "cups_filled": int(task.cups_mask[s]),
            "pitcher": int(task.pitcher[s]),
            "comm_state": int(observation.comm_state),
            "human_action": none_h
            if observation.human_action is None
            else int(observation.human_action),
            "utterance": int(comm.utterance_slot(observation.utterance)),
            "robot_action": none_r
            if observation.robot_action is None
            else int(observation.robot_action),
            "message": len(comm.ROBOT_MESSAGES)
            if observation.message == comm.NO_MESSAGE
            else int(observation.message),
        }

    def _human_activity(self, s: int, s2: int, a_h: int) -> str:
        task = self.task
        if task.human_cell[s2] != task.human_cell[s]:
            return "moving"
        return (
            "working"
            if a_h == HUMAN_WAIT and int(task.human_cell[s]) in self._working_cells
            else "idle"
        )

    def _robot_activity(self, s: int, s2: int, a_r: int) -> str:
        task = self.task
        if a_r == POUR and task.p_finish[s, a_r] > 0:
            return "refilling" if task.robot_at_landmark(s) == L6 else "pouring"
        return "moving" if task.robot_pos[s2] != task.robot_pos[s] else "idle"
