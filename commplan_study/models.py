"""The default task and communication models of a process, built once, and their sizes."""

from __future__ import annotations

import functools

from planner.kitchen import comm
from planner.kitchen.task import HUMAN_ACTIONS, ROBOT_ACTIONS, KitchenTask, TaskParams


@functools.lru_cache(maxsize=4)
def default_task(params: TaskParams | None = None) -> KitchenTask:
    return KitchenTask.build(params or TaskParams())


@functools.lru_cache(maxsize=4)
def default_comm(
    params: comm.CommParams | None = None, timestep_s: float = TaskParams.timestep_s
) -> comm.CommModel:
    """The communication model, its t_RC counted in the task's steps of `timestep_s`."""
    return comm.CommModel(params or comm.CommParams(), timestep_s=timestep_s)


def model_info() -> dict:
    """Sizes of the task MMDP and of the derived POMDP s_p = (s, s_RC, x_H), A_p = A_R u A_RC."""
    task, cm = default_task(), default_comm()
    return {
        "mmdp_states": task.n_states,
        "comm_states": cm.n_states,
        "subgoals": len(comm.SUBGOALS),
        "pomdp_states": task.n_states * cm.n_states * len(comm.SUBGOALS),
        "human_actions": len(HUMAN_ACTIONS),
        "robot_actions": len(ROBOT_ACTIONS),
        "robot_messages": len(comm.ROBOT_MESSAGES),
        "pomdp_actions": len(ROBOT_ACTIONS) + len(comm.ROBOT_MESSAGES),
        "timestep_s": task.params.timestep_s,
    }
