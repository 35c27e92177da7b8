"""The kitchen's derived POMDP (Sec. 7): its tables for the generic `planner.pomdp.DerivedPOMDP`.

A_p = A_R u A_RC: actions 0..6 are the robot's task actions (silence), 7..12 the six messages; on
a step the robot spends talking, the arm carries on with what it was doing
(`task.continue_action`), since speaking does not stop it. The observation is (s', a_H,
utterance) (`encode_observation`).

Bounds hold for the whole state s_p = (s, s_RC, x_H) (`BoundTables`): the upper bound is the
optimal value over (s, x_H) of an MDP in which the robot sees x_H and may put her in any
communication context at no cost, plus the commitment bonus still to be had from (s, s_RC); the
lower bound is the exact value of the silent default policy over (s, committed intent, pending
command, x_H). Both are computed once per model and solver setting and cached on disk.
"""

from __future__ import annotations

import functools
import os

import numpy as np

from planner.kitchen import comm
from planner.kitchen.bounds import BoundTables
from planner.kitchen.task import HUMAN_ACTIONS, L3, L4, L6, POUR, ROBOT_ACTIONS, KitchenTask
from planner.pomdp import BoundLayout, CommTables, DerivedPOMDP, TaskTables

N_TASK_ACTIONS = len(ROBOT_ACTIONS)
N_HUMAN_ACTIONS = len(HUMAN_ACTIONS)
N_UTTER = comm.N_UTTERANCE_SLOTS


def encode_observation(next_state, human_action, utterance_slot):
    """The observation (s', a_H, utterance) as one integer (utterance as comm.utterance_slot),
    as the compiled step (`planner.pomdp._step`) encodes it from its tables' shapes."""
    return (next_state * N_HUMAN_ACTIONS + human_action) * N_UTTER + utterance_slot


def observed_task_state(observation):
    """s' of an encoded observation."""
    return observation // (N_HUMAN_ACTIONS * N_UTTER)


def message_legality(task: KitchenTask) -> np.ndarray:
    """(n_states, 6) bool: may the robot say message m in task state s?

    The robot informs only about an activity it still has to do (the cup at L3 or L4 unfilled; a
    refill still needed, i.e. more cups unfilled than the pitcher holds), and commands or asks
    only while she has sandwiches left. Without this rule "I am going to L3" after the L3 cup is
    full is a free lie that steers her away from L1, and the planner found and used it.
    While the arm is at a target whose pour (or refill) it has still to do, it informs only about
    that one: "I am going to L3" said mid-pour at L2 breaks itself when the L2 pour ends
    (commitment penalty), and a planner with 20 trials per decision did say it.
    """
    unfilled = np.array([bin(int(m) ^ 15).count("1") for m in range(16)])[task.cups_mask]
    cup_open = [(task.cups_mask >> k) & 1 == 0 for k in range(4)]
    busy = task.human_progress < task.human_progress.max()
    legal = np.empty((task.n_states, len(comm.ROBOT_MESSAGES)), dtype=bool)
    legal[:, comm.COMMAND_L1] = legal[:, comm.COMMAND_L2] = legal[:, comm.ASK] = busy
    legal[:, comm.INFORM_L3] = cup_open[2]
    legal[:, comm.INFORM_L4] = cup_open[3]
    legal[:, comm.INFORM_L6] = unfilled > task.pitcher
    at = task.robot_at_landmark(np.arange(task.n_states))
    mid_activity = task.legal_robot[:, POUR]
    for m, landmark in ((comm.INFORM_L3, L3), (comm.INFORM_L4, L4), (comm.INFORM_L6, L6)):
        legal[:, m] &= ~mid_activity | (at == landmark)
    return legal


@functools.lru_cache(maxsize=4)
def task_tables(task: KitchenTask) -> TaskTables:
    """The kitchen's MMDP in the generic POMDP's tables (cached per task: a study makes a robot
    per trial). The pour's lottery reads a_R only (p_finish[s, a_R], the same for every a_H);
    T_pc's event is (activity finished, she cooked), one index (finished + 1) * 2 + cooked of
    `comm_tables`'s flattened axis."""
    finished, cooked = task.step_events
    p_outcome = np.broadcast_to(task.p_finish[:, None, :], task.reward.shape)
    return TaskTables(
        task.next_state,
        np.ascontiguousarray(p_outcome, dtype=np.float64),
        task.reward,
        task.done,
        task.legal_robot,
        task.greedy_action,
        task.continue_action,
        ((finished.astype(np.int64) + 1) * 2 + cooked).astype(np.int8),
        tuple(ROBOT_ACTIONS),
    )


class KitchenPOMDP(DerivedPOMDP):
    """The kitchen's derived POMDP (`planner.pomdp.DerivedPOMDP`), with its `BoundTables`.

    `messages`: the subset of A_RC the robot may use (empty for Silent and Hand-crafted, whose
    actions are chosen with A_RC empty; all six for CommPlan).
    """

    def __init__(
        self,
        task: KitchenTask,
        comm_model: comm.CommModel,
        human_model,
        *,
        discount: float = 1.0,
        messages: tuple[int, ...] = tuple(range(6)),
        cache_dir: str | os.PathLike | None = None,
    ):
        self.cache_dir = cache_dir
        super().__init__(task, comm_model, human_model, discount=discount, messages=messages)

    def task_tables(self) -> TaskTables:
        return task_tables(self.task)

    def comm_tables(self) -> CommTables:
        cm = self.comm
        n_rc, width = cm.n_states, len(comm.ROBOT_MESSAGES) + 1
        return CommTables(
            cm.heard_table,
            cm.next_table.reshape(n_rc, width, -1),
            cm.bonus_table.reshape(n_rc, width, -1),
            cm.cost_table,
            np.array([comm.speech_steps(m, cm.timestep_s) for m in range(width - 1)]),
            message_legality(self.task),
            tuple(comm.ROBOT_MESSAGES),
        )

    def bound_layout(self) -> BoundLayout:
        self._bounds = BoundTables.load_or_build(
            self.task, self.comm, self.human_model, self.discount, self.cache_dir
        )
        upper, lower, bonus_left, intent_of_rc, ip_of_rc = self._bounds.data
        return BoundLayout(
            upper, bonus_left, intent_of_rc, lower, ip_of_rc, np.zeros(self.comm.n_states)
        )
