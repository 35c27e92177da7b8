"""One Movers trial: a robot policy and a person, step by step, to the end of the task.

    env = MoversEnv(task, comm_model, human, max_steps=600)
    observation, info = env.reset(seed)
    observation, reward, terminated, truncated, info = env.step(robot_action, message)

A step (CommPlan Sec. 3-6): she acts, `human.act(s, s_RC, a_RC) -> (a_H, a_HC)`; the task
moves on, s' ~ T(.|s, a_H, a_R) (the carry lottery drawn from the task's stream); the message
costs Eq. 1 and a lift settles an inform's commitment, s_RC' = T_pc. Randomness: one generator
from the trial seed, split into the task's, the person's and the policy's streams, so that a
robot that draws more or fewer numbers changes nothing that she or the task do.
`info["record"]` is the step as a log would record it.
"""

from __future__ import annotations

import numpy as np

from commplan_study.seeds import trial_streams
from planner.movers import comm
from planner.robot import Observation
from planner.movers.task import ACTIONS, BOX_STATUS, N_BOXES, SUBGOALS, MoversTask

DEFAULT_MAX_STEPS = 600  # 180 s: about fourteen times the 43 steps of the best team


class MoversEnv:
    def __init__(self, task: MoversTask, comm_model: comm.CommModel, human, *, max_steps: int):
        self.task, self.comm, self.human = task, comm_model, human
        self.max_steps = int(max_steps)
        self.legal_message = comm.message_legality(task)
        self.timestep_s = task.params.timestep_s

    @property
    def unwrapped(self):
        return self

    def reset(self, seed: int):
        self._task_rng, human_rng, policy_rng = trial_streams(seed)
        self.human.reset(human_rng)
        self.s, self.s_rc, self.t = self.task.start, self.comm.initial, 0
        return Observation(0, self.s, self.s_rc), {"policy_rng": policy_rng}

    def close(self) -> None:
        pass

    def step(self, robot_action: int, message: int = comm.NO_MESSAGE, robot: dict | None = None):
        """One step; `robot`: what the robot's decision adds to the record (its belief, its
        planner's figures), as the generic trial loop (`trial.loop.run_trial`) passes it."""
        task, cm = self.task, self.comm
        s, s_rc = self.s, self.s_rc
        if not task.legal_robot[s, robot_action]:
            raise ValueError(f"step {self.t}: {ACTIONS[robot_action]} is not legal here")
        if message != comm.NO_MESSAGE and not self.legal_message[s, message]:
            raise ValueError(f"step {self.t}: {comm.ROBOT_MESSAGES[message]} is not legal here")
        a_h, utterance = self.human.act(s, s_rc, message)
        subgoal = self.human.true_subgoal()
        u = self._task_rng.random()
        o = int(u < task.p_lottery[s, a_h, robot_action])
        s2 = int(task.next_state[s, a_h, robot_action, o])
        picked = int(task.picked_up[s, a_h, robot_action, o])
        r_task = float(task.reward[s, a_h, robot_action])
        r_cost = float(cm.cost(s_rc, message))
        s_rc2, bonus = cm.step(s_rc, message, picked)
        self.s, self.s_rc, self.t = s2, int(s_rc2), self.t + 1
        terminated = bool(task.done[s2])
        truncated = not terminated and self.t >= self.max_steps
        reward = r_task + r_cost + float(bonus)
        record = {
            "step": self.t - 1,
            "t_s": round((self.t - 1) * self.timestep_s, 9),
            "state": task.describe(s),
            "human": {
                "action": ACTIONS[a_h],
                "utterance": None
                if utterance == comm.NO_UTTERANCE
                else comm.utterance_text(utterance),
                "subgoal": None if subgoal is None else comm.SUBGOALS[subgoal],
            },
            "robot": {
                "action": ACTIONS[robot_action],
                "message": None if message == comm.NO_MESSAGE else comm.ROBOT_MESSAGES[message],
            },
            "next_state": s2,  # the MMDP state index, as the log schema's step record says
            "belief": _named((robot or {}).get("belief")),
            "planner": (robot or {}).get("planner") or {},
            "comm_state": cm.describe(s_rc),
            "reward": {"task": r_task, "comm": r_cost + float(bonus), "total": reward},
            "collision": False,  # movers share cells: Movers has no collisions
            "safety_stop": False,  # nor an arm that holds for her safety
            "terminated": terminated,
            "truncated": truncated,
        }
        observation = Observation(
            self.t, s2, self.s_rc, a_h, utterance, robot_action, message, subgoal
        )
        info = {
            "record": record,
            "message": message,
            "utterance": utterance,
            # the words, for a log's dialogue: a domain's own (the kitchen's wrappers index
            # the kitchen's message texts with the integers above)
            "message_text": None if message == comm.NO_MESSAGE else comm.MESSAGE_TEXT[message],
            "utterance_text": record["human"]["utterance"],
        }
        return observation, reward, terminated, truncated, info

    # --- the agents' view (`trial.parallel.ParallelTrialEnv`: a Movers trial as a PettingZoo
    # ParallelEnv); names and sizes from the models, nothing here draws

    @property
    def robot_action_names(self) -> tuple[str, ...]:
        """A_R u A_RC as the POMDP indexes them (`planner.movers.pomdp`): the robot's moves,
        then the messages."""
        return ACTIONS + comm.ROBOT_MESSAGES

    @property
    def human_action_names(self) -> tuple[str, ...]:
        return ACTIONS

    @property
    def utterance_names(self) -> tuple[str, ...]:
        """What she may answer "which box?" with: her subgoal."""
        return SUBGOALS

    def robot_action(self, index: int) -> tuple[int, int]:
        """(a_R, a_RC) of POMDP action `index` in the current state: while it speaks the robot
        mover does its default move (`task.default_action`), as in the POMDP."""
        n_task = len(ACTIONS)
        if index < n_task:
            return int(index), comm.NO_MESSAGE
        return int(self.task.default_action[self.s]), int(index) - n_task

    def human_action(self, action: int, utterance: int | None) -> tuple[int, int]:
        return int(action), comm.NO_UTTERANCE if utterance is None else int(utterance)

    def robot_action_mask(self) -> np.ndarray:
        """The robot's legal moves and the messages `message_legality` allows now."""
        return np.concatenate([self.task.legal_robot[self.s], self.legal_message[self.s]])

    def observation_sizes(self) -> dict[str, int]:
        """Each field of `observe` and how many values it takes (an action's, an utterance's
        and a message's last value is "none")."""
        task = self.task
        return {
            "step": self.max_steps + 1,
            "state": task.n_states,
            "human_cell": task.n_cells,
            "robot_cell": task.n_cells,
            **{f"box_{k + 1}": len(BOX_STATUS) for k in range(N_BOXES)},
            "comm_state": self.comm.n_states,
            "human_action": len(ACTIONS) + 1,
            "utterance": comm.N_UTTERANCE_SLOTS,
            "robot_action": len(ACTIONS) + 1,
            "message": comm.N_MESSAGES + 1,
        }

    def observe(self, observation: Observation) -> dict[str, int]:
        """What the robot senses: the task state (both cells, each box's status), s_RC, her
        move and answer, its own move and message of the step before. Never her box x_H."""
        task, s = self.task, int(observation.state)
        return {
            "step": int(observation.step),
            "state": s,
            "human_cell": int(task.human_cell[s]),
            "robot_cell": int(task.robot_cell[s]),
            **{f"box_{k + 1}": int(task.box_status[s, k]) for k in range(N_BOXES)},
            "comm_state": int(observation.comm_state),
            "human_action": len(ACTIONS)
            if observation.human_action is None
            else int(observation.human_action),
            "utterance": int(comm.utterance_slot(observation.utterance)),
            "robot_action": len(ACTIONS)
            if observation.robot_action is None
            else int(observation.robot_action),
            "message": comm.N_MESSAGES
            if observation.message == comm.NO_MESSAGE
            else int(observation.message),
        }


def _named(belief):
    """The belief over x_H as the log schema's record: {subgoal: probability}."""
    return None if belief is None else {g: float(p) for g, p in zip(SUBGOALS, belief)}


def run_trial(task, comm_model, policy, human, seed: int, *, max_steps: int = DEFAULT_MAX_STEPS):
    """Run one trial; returns its summary and its step records."""
    env = MoversEnv(task, comm_model, human, max_steps=max_steps)
    observation, info = env.reset(seed)
    policy.reset(observation, info["policy_rng"])
    records, total, n_comm, decision_s = [], 0.0, 0, []
    while True:
        decision = policy.act(observation)
        if decision.stats:
            decision_s.append(decision.stats["search_s"])
        observation, reward, terminated, truncated, info = env.step(
            decision.robot_action, decision.message, {"belief": decision.belief}
        )
        policy.update(observation)
        records.append(info["record"])
        total += reward
        n_comm += decision.message != comm.NO_MESSAGE
        if terminated or truncated:
            break
    return {
        "completed": terminated,
        "steps": len(records),
        "shared_reward": total,
        "n_robot_comm": int(n_comm),
        "decision_s": decision_s,
    }, records
