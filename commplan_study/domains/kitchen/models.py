"""The default task and communication models of a process, built once (their sizes:
`domains.kitchen.domain.Kitchen.model_info`)."""

from __future__ import annotations

import functools

from planner.kitchen import comm
from planner.kitchen.task import KitchenTask, TaskParams


@functools.lru_cache(maxsize=4)
def default_task(params: TaskParams | None = None) -> KitchenTask:
    return KitchenTask.build(params or TaskParams())


@functools.lru_cache(maxsize=4)
def default_comm(
    params: comm.CommParams | None = None, timestep_s: float = TaskParams.timestep_s
) -> comm.CommModel:
    """The communication model, its t_RC counted in the task's steps of `timestep_s`."""
    return comm.CommModel(params or comm.CommParams(), timestep_s=timestep_s)
