"""The robot's POMDP for Movers (CommPlan Sec. 7), derived from the task, comm and human models.

s_p = (s, s_RC, x_H): (K, 3) int64 particles. A_p = A_R u A_RC: actions 0..5 are the robot's
moves and hold (silence), 6.. the messages it may use; on a step the robot spends talking it
acts by the task's default robot (`MoversTask.default_action`): it walks on while it speaks.

T_p, R_p and the observation are the generic ones (`planner.pomdp.DerivedPOMDP`): the lottery is
the carry's (`MoversTask.p_lottery`), T_pc's event a box picked up (`MoversTask.picked_up`).

Bounds over the whole s_p: the upper bound is minus the fewest steps to the end over every
joint action (`MoversTask.steps_to_go`, a BFS), plus the commitment bonus of every box still to
lift: no robot with any person does better. The lower bound is the value of the default robot
with the silent model of her (context: no message) over (s, x_H) (`planner.pomdp.
default_policy_value`), by value iteration for `LOWER_SWEEPS` steps from -`LOWER_FLOOR` (a trial the default robot has not finished by then is
valued at the floor), plus the penalty of an open inform (it may be broken). Where a message is
pending the silent model's value is an estimate, not a bound.
"""

from __future__ import annotations

import functools

import numpy as np

from planner.movers import comm
from planner.movers.task import ACTIONS, N_ACTIONS, MoversTask
from planner.pomdp import (
    BoundLayout,
    CommTables,
    DerivedPOMDP,
    TaskTables,
    default_policy_value,
    flat_bounds,
    separable_features,
)

N_TASK_ACTIONS = N_ACTIONS
N_UTTER = comm.N_UTTERANCE_SLOTS
LOWER_SWEEPS = 600  # steps of the lower bound's value iteration (the task takes 43 at best)
LOWER_FLOOR = 1000.0


def encode_observation(next_state, human_action, utterance_slot):
    """The observation (s', a_H, utterance slot) as one integer (as `planner.pomdp._step`)."""
    return (next_state * N_ACTIONS + human_action) * N_UTTER + utterance_slot


def observed_task_state(observation):
    return observation // (N_ACTIONS * N_UTTER)


@functools.lru_cache(maxsize=8)
def bound_tables(task: MoversTask, comm_model: comm.CommModel, human_model) -> BoundLayout:
    """The bounds of the module doc, computed once per model objects: a study makes a robot per
    trial, and the lower bound's value iteration takes a second."""
    p = comm_model.params
    at_place = (task.box_status == 0).sum(1)
    upper = (-task.steps_to_go + p.commitment_bonus * at_place).astype(np.float64)
    fs, _ = separable_features(task, comm_model, human_model)
    lower = default_policy_value(
        task.next_state,
        task.p_lottery,
        np.ascontiguousarray(task.reward),
        task.done,
        np.ascontiguousarray(task.default_action),
        fs,
        np.ascontiguousarray(human_model.pi_H),
        np.ascontiguousarray(human_model.T_X),
        LOWER_SWEEPS,
        LOWER_FLOOR,
    )
    _, _, intent, _ = comm_model.decode(np.arange(comm_model.n_states))
    open_penalty = np.where(intent > 0, p.commitment_penalty, 0.0)
    layout = flat_bounds(upper, lower, open_penalty)
    for arr in layout:
        arr.setflags(write=False)
    return layout


class MoversPOMDP(DerivedPOMDP):
    """Movers' derived POMDP (`planner.pomdp.DerivedPOMDP`). `messages`: the subset of A_RC the
    robot may use (empty for Silent and Hand-crafted, all seven for CommPlan)."""

    def __init__(
        self,
        task: MoversTask,
        comm_model: comm.CommModel,
        human_model,
        *,
        discount: float = 1.0,
        messages: tuple[int, ...] = tuple(range(comm.N_MESSAGES)),
    ):
        super().__init__(task, comm_model, human_model, discount=discount, messages=messages)

    def task_tables(self) -> TaskTables:
        task = self.task
        return TaskTables(
            task.next_state,
            task.p_lottery,
            task.reward,
            task.done,
            task.legal_robot,
            task.default_action,
            task.default_action,  # it walks on while it speaks
            (task.picked_up + 1).astype(np.int8),
            tuple(ACTIONS),
        )

    def comm_tables(self) -> CommTables:
        cm = self.comm
        return CommTables(
            cm.heard_table,
            cm.next_table,
            cm.bonus_table,
            cm.cost_table,
            np.array([comm.speech_steps(m, cm.timestep_s) for m in range(comm.N_MESSAGES)]),
            comm.message_legality(self.task),
            tuple(comm.ROBOT_MESSAGES),
        )

    def bound_layout(self) -> BoundLayout:
        return bound_tables(self.task, self.comm, self.human_model)
