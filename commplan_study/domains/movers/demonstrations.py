"""Demonstrations of Movers without communication, and the robot's model learned from them.

CommPlan's interim model is learned from people doing the task with a robot that does not talk
(Sec. 6.2). Here they are simulated demonstrators: people of the study's population drawn with a
seed of their own (`DEMONSTRATOR_SEED`, never a study's or a pilot's), each working one trial
with the task's default robot (`MoversTask.default_action`), her subgoal logged at every step as
the paper's labels are. `learned_model` fits the interim AMM on them (`planner.movers.human_model`)
and completes it with the compliance and response of the robot's model.
"""

from __future__ import annotations

import functools

import numpy as np

from commplan_study import vocabulary
from commplan_study.domains.movers.simulated import (
    DEFAULT_POPULATION,
    MoverPopulation,
    SimulatedMover,
)
from planner.amm import AMM
from planner.movers import comm
from planner.movers.human_model import (
    CompleteHumanModel,
    HumanModelParams,
    MoversFeatures,
    fit_interim,
)
from planner.movers.task import MoversTask

# the Movers demonstrators' seed: not the study's people (2020), not the kitchen's (1616)
DEMONSTRATOR_SEED = 4404
N_DEMONSTRATIONS = 48  # the paper had twelve; 784 features x 4 subgoals need more
MAX_STEPS = 600


def demonstrations(
    task: MoversTask,
    comm_model: comm.CommModel,
    population: MoverPopulation = DEFAULT_POPULATION,
    *,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """n trials of (task states, her actions, her subgoals), each up to the end of the task."""
    out = []
    for k in range(n):
        person = population.participant(seed, k)
        human = SimulatedMover(task, person, comm_model)
        human_rng, task_rng = np.random.default_rng([seed, k, vocabulary.PARTICIPANT]).spawn(2)
        human.reset(human_rng)
        s, states, actions, labels = task.start, [], [], []
        for _ in range(MAX_STEPS):
            a_h, _ = human.act(s, comm_model.initial, comm.NO_MESSAGE)
            states.append(s)
            actions.append(a_h)
            labels.append(human.true_subgoal())
            s = int(task.sample_next(s, a_h, int(task.default_action[s]), task_rng.random()))
            if task.done[s]:
                break
        out.append((np.array(states), np.array(actions), np.array(labels)))
    return out


@functools.lru_cache(maxsize=4)
def interim_model(
    task: MoversTask,
    comm_model: comm.CommModel,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
) -> AMM:
    """The interim AMM learned from `demonstrations` (cached per process)."""
    features = MoversFeatures(task)
    seqs = [features.sequence(*d) for d in demonstrations(task, comm_model, n=n, seed=seed)]
    return fit_interim(seqs, features)


@functools.lru_cache(maxsize=8)
def learned_model(
    task: MoversTask,
    comm_model: comm.CommModel,
    params: HumanModelParams | None = None,
    *,
    n: int = N_DEMONSTRATIONS,
    seed: int = DEMONSTRATOR_SEED,
) -> CompleteHumanModel:
    """The robot's complete model of her: the interim AMM, compliance and response (cached:
    one object per settings, so that the POMDP's bound tables are computed once)."""
    return CompleteHumanModel(
        interim_model(task, comm_model, n, seed),
        MoversFeatures(task),
        comm_model,
        params or HumanModelParams(),
    )
