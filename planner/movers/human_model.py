"""The robot's model of the mover (CommPlan Sec. 6.2, 6.3): interim features, the AMM learned from
demonstrations without communication, compliance and response.

This is what the robot believes about people; it never looks at the study's simulated mover
(`commplan_study.domains.movers.simulated`). X_H is `task.SUBGOALS` (box 1..3, the truck), A_H
the task's six actions; the AMM and its Bayesian learning are `planner.amm`'s.

Interim features s_F = g(s) (no communication): her cell, which boxes are at their place (a
3-bit mask) and whether she carries: 49 x 8 x 2 = 784 features (`MoversFeatures`). The robot's
cell is not in them: whom she goes for is her choice; where the robot is shows in the task state.

Rows no demonstration reached are read from the goal-guided model (`goal_guided_model`), what a
Dirichlet prior centred on it gives a row without data: toward her subgoal's cell along a
shortest walk (carrying: a shortest carry), holding on it; a subgoal kept, or left for one the
features allow (a box at its place; the truck while carrying); the drop at the truck chooses
among the boxes left evenly.

Complete model (`CompleteHumanModel`): the interim model in every communication context c of
s_RC as she hears it (`comm.CommModel.apply_message`): (pending command, open inform, what was
said this very step: nothing, a command, an inform), 4 x 4 x 3 = 48 contexts. Compliance q_c
acts on the subgoal marginal P(x' | x, f) and keeps P(a | x, f, x') (Sec. 6.2: the indirect
influence):
- a command "Let's take box k." heard while she goes for a box: x' = k with p_c1, else as
  without it; an inform "I'm going for box k." likewise with p_c2 (she joins the robot: the box
  needs both, so an inform's effect here is to converge, not the kitchen's avoidance);
- carrying (x = the truck), the choice of her next box at the drop follows a pending command
  with p_c1, else an open inform with p_c2;
- a message about a box not at its place changes nothing; an ask changes no behaviour.
The response model P(utterance | x', a_RC) is the paper's (Sec. 6.3): asked, she answers with
p_r, truthfully with p_t (else another subgoal, evenly); unasked she says x' with p_a.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.amm import AMM, DirichletPrior, Sequence, fill_rows, fit_labelled, normalize
from planner.amm import untrained_rows
from planner.human_model import ContextHumanModel
from planner.movers import comm
from planner.movers.task import (
    AT_PLACE,
    HOLD,
    N_ACTIONS,
    N_BOXES,
    N_SUBGOALS,
    TRUCK,
    MoversTask,
)

N_MASKS = 1 << N_BOXES
N_NOW = 3  # what was said on this very step: nothing, a command, an inform
N_CONTEXTS = comm.N_PENDING * comm.N_INTENTS * N_NOW
# the goal-guided model (assumptions, not fitted): a move that gains a cell toward the subgoal
# is e^2 = 7.4 times likelier; a subgoal left with 0.02 a step (a box is about 10 steps away)
GUIDE_SHARPNESS = 2.0
GUIDE_SWITCH = 0.02
GUIDE_HOLD = 0.9  # P(hold) on her subgoal's cell
# the prior of the learned rows, chosen by held-out action log-likelihood on demonstrators of
# another seed (alpha, stickiness in (1, 1), (0.2, 5), (0.1, 10), (0.05, 20): -0.91, -0.70,
# -0.69, -0.71 nats a step with 48 demonstrations): with alpha 1 a row seen once keeps x with
# only 1/2 and its action with 2/7, and the model's person took 123 steps (real: about 48)
DEFAULT_PRIOR = DirichletPrior(alpha=0.1, stickiness=10.0)


class MoversFeatures:
    """g(s): (her cell, boxes at their place, carrying) as one index (module doc)."""

    def __init__(self, task: MoversTask):
        self.task = task
        self.n_features = task.n_cells * N_MASKS * 2
        self.of_task_state = self.index(task.human_cell, task.at_place_mask, task.carrying)
        self.of_task_state.setflags(write=False)
        f = np.arange(self.n_features)
        self.cell_of, self.mask_of, self.carrying_of = f // (2 * N_MASKS), f // 2 % N_MASKS, f % 2

    def index(self, cell, mask, carrying) -> np.ndarray:
        return ((np.asarray(cell) * N_MASKS + np.asarray(mask)) * 2 + np.asarray(carrying)).astype(
            np.int64
        )

    def allowed(self) -> np.ndarray:
        """(n_features, X): the subgoals a feature allows (a box at its place; the truck while
        carrying)."""
        ok = np.zeros((self.n_features, N_SUBGOALS), bool)
        for k in range(N_BOXES):
            ok[:, k] = ((self.mask_of >> k) & 1).astype(bool) & (self.carrying_of == 0)
        ok[:, TRUCK] = self.carrying_of == 1
        return ok

    def goal_guided_model(
        self,
        sharpness: float = GUIDE_SHARPNESS,
        switch: float = GUIDE_SWITCH,
        hold: float = GUIDE_HOLD,
    ) -> AMM:
        """The hand-made AMM of the untrained rows (module doc)."""
        task = self.task
        F, X, A = self.n_features, N_SUBGOALS, N_ACTIONS
        cell, mask, carrying = self.cell_of, self.mask_of, self.carrying_of.astype(bool)
        allowed = self.allowed()
        pi = np.full((F, X, A), 1.0 / A)
        status = np.where(((mask[:, None] >> np.arange(N_BOXES)) & 1) == 1, AT_PLACE, 1)
        for x in range(X):
            if x == TRUCK:
                dist_now = task.carry_distance[mask, cell]
                after = np.stack(
                    [task.carry_distance[mask, task.carry_to(cell, a, status)] for a in range(A)], 1
                )
                goal = task.truck_cell
            else:
                goal = int(task.box_cell[x])
                dist_now = task.walk_distance[cell, goal]
                after = np.stack(
                    [task.walk_distance[task.walk_to(cell, a), goal] for a in range(A)], 1
                )
            reachable = np.isfinite(after) & np.isfinite(dist_now)[:, None]
            gain = np.where(reachable, dist_now[:, None] - np.where(reachable, after, 0.0), -1.0)
            w = np.exp(sharpness * gain)
            w[:, HOLD] = 0.0  # a hold away from the goal is a stay: the stay's weight is enough
            moving = normalize(w)[0]
            at_goal = cell == goal
            on = np.full(A, (1.0 - hold) / (A - 1))
            on[HOLD] = hold
            rows = np.where(at_goal[:, None], on[None, :], moving)
            pi[:, x] = np.where(allowed[:, x, None], rows, pi[:, x])
        # T_X: keep an allowed subgoal, or switch to another allowed one; leave a disallowed one
        T = np.zeros((F, X, A, X))
        n_allowed = allowed.sum(1, keepdims=True)
        spread = np.where(n_allowed > 0, allowed / np.maximum(n_allowed, 1), 1.0 / X)  # (F, X')
        for x in range(X):
            keep = np.eye(X)[x][None, :]
            others = allowed & (np.arange(X) != x)[None, :]
            n_o = others.sum(1, keepdims=True)
            other_spread = np.where(n_o > 0, others / np.maximum(n_o, 1), keep)
            kept = (1 - switch) * keep + switch * other_spread
            T[:, x] = np.where(allowed[:, x, None], kept, spread)[:, None, :]
        # the drop at the truck (carrying, her cell the truck's, hold): her next box, evenly
        boxes_left = np.zeros((F, X), bool)
        boxes_left[:, :N_BOXES] = ((mask[:, None] >> np.arange(N_BOXES)) & 1) == 1
        n_left = boxes_left.sum(1, keepdims=True)
        drop = carrying & (cell == task.truck_cell) & (n_left[:, 0] > 0)
        T[drop, TRUCK, HOLD] = (boxes_left / np.maximum(n_left, 1))[drop]
        # a hold on her box's cell may be the lift: the truck next, or the box still
        for k in range(N_BOXES):
            on_box = allowed[:, k] & (cell == task.box_cell[k])
            T[on_box, k, HOLD] = 0.5 * np.eye(X)[k] + 0.5 * np.eye(X)[TRUCK]
        return AMM(np.array([1.0 / N_BOXES] * N_BOXES + [0.0]), pi, T)

    def sequence(self, states, actions, labels) -> Sequence:
        """A demonstration (task states, her actions, her subgoals) as the AMM's data."""
        return Sequence(
            self.of_task_state[np.asarray(states)],
            np.asarray(actions, dtype=np.int64),
            np.asarray(labels, dtype=np.int64),
        )


def fit_interim(
    sequences: list[Sequence], features: MoversFeatures, prior: DirichletPrior = DEFAULT_PRIOR
) -> AMM:
    """The interim model: the labelled posterior mean (planner.amm), its rows without data read
    from the goal-guided model."""
    amm = fit_labelled(
        sequences, features.n_features, prior, n_subgoals=N_SUBGOALS, n_actions=N_ACTIONS
    )
    pi_rows, T_rows = untrained_rows(amm, prior)
    return fill_rows(amm, features.goal_guided_model(), pi_rows, T_rows)


@dataclass(frozen=True)
class HumanModelParams:
    """Compliance and response of the robot's model. p_r, p_t, p_a are the paper's (Sec. 6.3);
    p_c1 and p_c2 the kitchen protocol's (the paper gives none)."""

    p_c1: float = 0.9
    p_c2: float = 0.8
    p_r: float = 0.9
    p_t: float = 0.9
    p_a: float = 0.01
    # the pace she is believed to lose while a message is spoken (0: the paper's model); priced
    # by the POMDP as listen_slowdown x the message's speech steps
    listen_slowdown: float = 0.0

    def __post_init__(self):
        for name in ("p_c1", "p_c2", "p_r", "p_t", "p_a", "listen_slowdown"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")


def comply(M, pending: int, intent: int, now: int, features: MoversFeatures, params) -> np.ndarray:
    """q_c on the subgoal marginal M[f, x, x'] in one context (module doc)."""
    M = M.copy()
    mask = features.mask_of
    carrying = features.carrying_of == 1
    at_place = lambda k: ((mask >> k) & 1) == 1  # noqa: E731

    def pull(rows, x_from, k, p):
        """Rows `rows` of x = x_from: x' = k with p, else as they were."""
        M[rows, x_from] = p * np.eye(N_SUBGOALS)[k] + (1 - p) * M[rows, x_from]

    said = {1: (pending, params.p_c1), 2: (intent, params.p_c2)}.get(now)
    if said is not None and said[0] > 0:
        k, p = said[0] - 1, said[1]
        rows = np.flatnonzero(~carrying & at_place(k))
        for x in range(N_BOXES):
            pull(rows, x, k, p)
    # carrying: the choice at the drop follows a pending command, else an open inform
    for told, p in ((pending, params.p_c1), (intent, params.p_c2)):
        if told > 0:
            k = told - 1
            rows = np.flatnonzero(carrying & at_place(k))
            leave = M[rows, TRUCK, :N_BOXES].sum(-1, keepdims=True)
            own = normalize(M[rows, TRUCK, :N_BOXES])[0]
            M[rows, TRUCK, :N_BOXES] = leave * (p * np.eye(N_BOXES)[k] + (1 - p) * own)
            break
    return M


class CompleteHumanModel(ContextHumanModel):
    """The robot's model of a mover (`planner.human_model.ContextHumanModel`): the interim model
    in every context c = (pending command, committed intent, what was said this step) of s_RC,
    with Movers' compliance (`comply`)."""

    n_latent = N_SUBGOALS
    n_messages = comm.N_MESSAGES
    ask = comm.ASK
    n_contexts = N_CONTEXTS

    def __init__(
        self,
        interim: AMM,
        features: MoversFeatures,
        comm_model: comm.CommModel,
        params: HumanModelParams = HumanModelParams(),
    ):
        super().__init__(interim, features, comm_model, params)

    @staticmethod
    def context_parts(c: int) -> tuple[int, int, int]:
        """(pending, intent, now) of context c."""
        return c // (comm.N_INTENTS * N_NOW), c // N_NOW % comm.N_INTENTS, c % N_NOW

    def _compliance(self, marg, c):
        pending, intent, now = self.context_parts(c)
        return comply(marg, pending, intent, now, self.feature_map, self.params)

    def _contexts_of(self, comm_model):
        last, t, intent, pending = comm_model.decode(np.arange(comm_model.n_states))
        now = np.where(
            t == 0,
            np.where(np.isin(last, comm.COMMANDS), 1, np.where(np.isin(last, comm.INFORMS), 2, 0)),
            0,
        )
        return (pending * comm.N_INTENTS + intent) * N_NOW + now
