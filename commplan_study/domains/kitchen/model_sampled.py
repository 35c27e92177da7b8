"""The true mirror: a participant who *is* the robot's complete model of the human.

At each step she draws what the robot's model (planner.kitchen.human_model.CompleteHumanModel: the
interim AMM, compliance and response) says a person does, in the order the POMDP's step does
(planner.kitchen.pomdp): features of (s, s_RC after the message), a_H ~ pi_H[f, x_H],
x_H' ~ T_X[f, x_H, a_H], her utterance ~ response(message)[x_H']. So a planner meets exactly the
person it plans for: the sanity end of the scale of model mismatch (`population.preset =
"mirror"`). The preset `model-response` keeps the simulated participant (domains.kitchen.simulated) and
copies only the model's five compliance and response numbers into her.

The model is handed in by the caller (the robot's, built by domains.kitchen.learning.model_file), so this module
imports nothing of the study's rooms below it; it is a HumanSource (humans.base).
"""

from __future__ import annotations

import numpy as np

from planner.kitchen import comm


def _draw(p: np.ndarray, u: float) -> int:
    c = np.cumsum(p)
    return int(min(np.searchsorted(c, u * c[-1], side="right"), len(p) - 1))


class ModelSampledHuman:
    """A HumanSource sampled from a CompleteHumanModel (module doc)."""

    source = "simulated"
    can_be_influenced = True

    def __init__(self, task, human_model, comm_model: comm.CommModel):
        self.task, self.model, self.comm = task, human_model, comm_model

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.x = _draw(np.asarray(self.model.b_x0, float), rng.random())

    def act(self, s: int, s_rc: int, message: int) -> tuple[int, int]:
        u = self.rng.random(3)
        heard = int(self.comm.apply_message(np.array([s_rc]), np.array([message]))[0])
        f = int(self.model.features(np.array([s]), np.array([heard]))[0])
        a_h = _draw(self.model.pi_H[f, self.x], u[0])
        self.x = _draw(self.model.T_X[f, self.x, a_h], u[1])
        slot = _draw(self.model.response(np.array([message]))[0, self.x], u[2])
        return a_h, comm.NO_UTTERANCE if slot == len(comm.SUBGOALS) else slot

    def true_subgoal(self) -> int | None:
        return int(self.x)

    def describe(self) -> dict:
        return {"source": self.source, "model": "the robot's complete human model (true mirror)"}
