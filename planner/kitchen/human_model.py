"""The robot's model of the human in the kitchen (Sec. 6.2, 6.3): the interim features s_F of the
kitchen, and the complete model with compliance and response that the POMDP of Sec. 7 uses.

This is what the robot *believes* about people, learned from demonstration logs plus hand-set
compliance; it never looks at `commplan_study.humans` (the simulated ground truth). The
subgoals X_H are `comm.SUBGOALS` (L1..L5), the actions A_H the task's `HUMAN_ACTIONS`; the AMM
itself and its learning are domain-free, in `planner.amm`.

Interim features s_F = g(s) (Sec. 6.2, no communication), `KitchenFeatures`:
  "position"            the human's cell (the paper's s_H);
  "position-stage"      (cell, stage of the current sandwich);
  "position-stage-arm"  (cell, stage, arm near): arm near = the end effector within
                        safety_radius + 1 cells (Manhattan) of her cell, the task's safety zone
                        and the step into it (the greedy robot's "at or next to" rule);
plus, in each, a feature per cell for "all four sandwiches made": the AMM describes her while she
works; once she has finished she steps back to the pantry, out of the robot's way, and waits there.
Those features are specified (walk to L5, keep x) rather than learned. Demonstration sequences
stop where she finishes.

The paper's s_F = g(s, a_R, s_RC, a_RC) allows any function of the task state, whose s_R is the
arm's position, and its example uses (s_H, a_RC). An arm feature costs the planner nothing at a
decision: s_F is a table over task states (`of_task_state`), looked up as before, and the bounds
are solved over every s_p whatever s_F is; it doubles the interim model's rows, so with the
paper's 12 demonstrations more of them are untrained.

Rows no demonstration reached (posterior_mean's prior mean, `planner.amm.untrained_rows`) are read
with an untrained prior (`HumanModelParams.untrained_prior`, `with_untrained_prior`):
  "uniform"   as learned: every action 1/5, and T_X the sticky prior mean, which keeps x with
              only (alpha + stickiness) / (5 alpha + stickiness) = 0.43 at the shipped prior;
  "landmark"  the landmark-guided model (`landmark_guided_model(by_stage=True)`): toward the
              subgoal's landmark, x kept while her stage can finish it, else the stage's next
              activity (the task's order, which the robot knows). It is what a Dirichlet prior
              centred on that model gives a row without data; the trained rows are kept as
              learned (a file holds the posterior mean, not the counts that a centred prior
              would re-weigh).

Complete model (`CompleteHumanModel`): the interim model in every communication context
c = (pending command, announced human subgoal) of s_RC, with compliance q_c (Sec. 6.2) acting on
the subgoal dynamics, and the response model P(utterance | x', a_RC) of Sec. 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.kitchen import comm
from planner.kitchen.comm import N_SUBGOALS
from planner.amm import AMM, DirichletPrior, fill_rows, normalize, untrained_rows
from planner.human_model import ContextHumanModel
from planner.kitchen.task import (
    HUMAN_ACTIONS,
    HUMAN_DOWN,
    HUMAN_LEFT,
    HUMAN_MOVES,
    HUMAN_RIGHT,
    HUMAN_UP,
    HUMAN_WAIT,
    L1,
    L2,
    L3,
    L4,
    L5,
    KitchenTask,
)

N_ACTIONS = len(HUMAN_ACTIONS)
SIZES = {"n_subgoals": N_SUBGOALS, "n_actions": N_ACTIONS}  # the kitchen AMM's X_H and A_H
# the task's landmark cycle (Sec. 3): pantry -> a station -> its wrapping station -> pantry
TASK_SUCCESSORS = {L5: (L1, L2), L1: (L3,), L2: (L4,), L3: (L5,), L4: (L5,)}
WRAP_OF_STATION = {L1: L3, L2: L4}
# the subgoals that finish each stage's next activity (task.STAGE_NAMES order)
STAGE_SUBGOALS = ((L5,), (L1, L2), (L3,), (L4,))


# --- kitchen features ----------------------------------------------------------------------------

FEATURE_MAPS = ("position", "position-stage", "position-stage-arm")
# predicts held-out demonstrations better (commplan_study.domains.kitchen.learning)
DEFAULT_FEATURE_MAP = "position-stage"
N_STAGES = (
    4  # need-ingredients, have-ingredients, cooked-at-L1, cooked-at-L2 (planner.kitchen.task)
)
N_ARM = 2  # "position-stage-arm": the arm far, the arm near
UNTRAINED_PRIORS = ("uniform", "landmark")
DEFAULT_UNTRAINED_PRIOR = "uniform"  # what the shipped model and the study's robot have used
# the landmark-guided model of the untrained rows (assumptions, not fitted): moves toward the
# landmark e^2 = 7.4 times likelier per cell of distance gained; a switch of x along the task's
# cycle with 0.05 a step, about the demonstrations' mean (12 activities in about 260 steps)
LANDMARK_SHARPNESS = 2.0
LANDMARK_SWITCH = 0.05


class KitchenFeatures:
    """The interim feature map g(s) of the kitchen: "position" or "position-stage" (module doc)."""

    def __init__(self, task: KitchenTask, kind: str = DEFAULT_FEATURE_MAP):
        if kind not in FEATURE_MAPS:
            raise ValueError(f"feature map must be one of {', '.join(FEATURE_MAPS)}, got {kind!r}")
        self.task, self.kind = task, kind
        self.n_cells = task.n_cells
        per_cell = {
            "position": 1,
            "position-stage": N_STAGES,
            "position-stage-arm": N_STAGES * N_ARM,
        }
        self.n_working = self.n_cells * per_cell[kind]
        self.finished = self.n_working  # features >= this: "all sandwiches made", one per cell
        self.n_features = self.n_working + self.n_cells
        self.cell_of_feature = np.arange(self.n_working) // per_cell[kind]
        states = np.arange(task.n_states)
        self.of_task_state = self.index(task.human_cell, task.stage(states), task.robot_xy(states))
        self.of_task_state.setflags(write=False)
        self.pantry_cell = task.landmark_cell["L5"]

    def arm_near(self, cell, end_effector) -> np.ndarray:
        """The end effector (x, y) (..., 2) within safety_radius + 1 cells of her cell."""
        cell, ee = np.asarray(cell), np.asarray(end_effector)
        d = np.abs(cell % self.task.nx - ee[..., 0]) + np.abs(cell // self.task.nx - ee[..., 1])
        return d <= self.task.params.safety_radius + 1

    def index(self, cell, stage, end_effector=None) -> np.ndarray:
        """Feature of (human cell, stage, the arm's end effector cell (x, y), read only by the
        "position-stage-arm" map); stage -1 = all sandwiches made."""
        cell, stage = np.asarray(cell), np.asarray(stage)
        if self.kind == "position":
            f = cell
        elif self.kind == "position-stage":
            f = cell * N_STAGES + stage
        else:
            f = (cell * N_STAGES + stage) * N_ARM + self.arm_near(cell, end_effector)
        return np.where(stage < 0, self.finished + cell, f).astype(np.int64)

    def at_pantry(self) -> np.ndarray:
        """(n_features,) bool: the feature puts the human at the pantry L5."""
        out = np.zeros(self.n_features, bool)
        out[: self.n_working] = self.cell_of_feature == self.pantry_cell
        return out

    def specify_finished(self, amm: AMM) -> AMM:
        """The specified rows of the finished features: she walks back to the pantry along a
        shortest path (an x step or a y step, evenly, where both shorten it) and waits there; her
        subgoal stays. Not x first: from (3,2) that walks into the arm refilling at L6 (2,2) for
        ever, and the bounds then valued the last refill at -16,500."""
        pi, T = amm.pi_H.copy(), amm.T_X.copy()
        px, py = self.pantry_cell % self.task.nx, self.pantry_cell // self.task.nx
        for cell in range(self.n_cells):
            x, y = cell % self.task.nx, cell // self.task.nx
            moves = [
                a
                for a, go in (
                    (HUMAN_RIGHT, x < px),
                    (HUMAN_LEFT, x > px),
                    (HUMAN_UP, y < py),
                    (HUMAN_DOWN, y > py),
                )
                if go
            ]
            pi[self.finished + cell] = np.eye(N_ACTIONS)[moves or [HUMAN_WAIT]].mean(axis=0)
            T[self.finished + cell] = np.eye(N_SUBGOALS)[:, None, :]
        return AMM(amm.b_x.copy(), pi, T)

    def with_untrained_prior(self, amm: AMM, prior: DirichletPrior, kind: str) -> AMM:
        """`amm` (learned as the posterior mean under `prior`) with the working rows that no data
        reached read under the untrained prior `kind` (UNTRAINED_PRIORS, module doc): "uniform"
        returns `amm` itself."""
        if kind not in UNTRAINED_PRIORS:
            raise ValueError(
                f"untrained prior must be one of {', '.join(UNTRAINED_PRIORS)}, got {kind!r}"
            )
        if kind == "uniform":
            return amm
        pi_rows, T_rows = untrained_rows(amm, prior)
        pi_rows[self.finished :], T_rows[self.finished :] = False, False  # specified, not learned
        return fill_rows(amm, self.landmark_guided_model(by_stage=True), pi_rows, T_rows)

    def landmark_guided_model(
        self,
        sharpness: float = LANDMARK_SHARPNESS,
        switch: float = LANDMARK_SWITCH,
        by_stage: bool = False,
    ) -> AMM:
        """A hand-made AMM that gives the subgoals their meaning: EM's start on unlabelled data,
        and (`by_stage`) the untrained prior "landmark". pi_H moves the hand toward landmark x
        (softmax of -sharpness * distance after the move, waiting at it). T_X keeps x, or with
        probability `switch` moves along the task's cycle; `by_stage`, where the features know the
        stage (not the "position" map), the task's own order instead: a subgoal that is the
        stage's next activity (STAGE_SUBGOALS) is kept, or with `switch` changed for the stage's
        other one (L1 for L2), and any other subgoal is left for the stage's next activity. Without
        it, a person in a row without data kept a subgoal her stage cannot complete (L3 before
        she had cooked) and waited there, 820 steps a trial alone."""
        task = self.task
        X, A = N_SUBGOALS, N_ACTIONS
        cells = np.arange(self.n_working)
        hx, hy = self.cell_of_feature % task.nx, self.cell_of_feature // task.nx
        nx_ = np.clip(hx[:, None] + HUMAN_MOVES[:, 0], 0, task.nx - 1)  # (F, A)
        ny_ = np.clip(hy[:, None] + HUMAN_MOVES[:, 1], 0, task.ny - 1)
        goals = np.array([task.landmarks[g] for g in comm.SUBGOALS])  # (X, 2)
        d = np.abs(nx_[:, None] - goals[None, :, 0, None]) + np.abs(
            ny_[:, None] - goals[None, :, 1, None]
        )
        pi = np.empty((self.n_features, X, A))
        pi[cells] = normalize(np.exp(-sharpness * d))[0]
        T1 = np.zeros((X, X))
        for x, nexts in TASK_SUCCESSORS.items():
            T1[x, x] = 1.0 - switch
            T1[x, list(nexts)] = switch / len(nexts)
        T = np.broadcast_to(T1[None, :, None, :], (self.n_features, X, A, X)).copy()
        if by_stage and self.kind != "position":
            per_stage = self.n_working // self.n_cells // N_STAGES  # 1, or N_ARM
            stage_of_feature = cells // per_stage % N_STAGES
            for stage, nexts in enumerate(STAGE_SUBGOALS):
                Ts = np.zeros((X, X))
                for x in range(X):
                    if x in nexts:
                        others = [y for y in nexts if y != x]
                        Ts[x, x] = 1.0 - switch if others else 1.0
                        Ts[x, others] = switch / len(others) if others else 0.0
                    else:
                        Ts[x, list(nexts)] = 1.0 / len(nexts)
                T[cells[stage_of_feature == stage]] = Ts[:, None, :]
        pi[self.finished :] = (
            1.0 / A
        )  # no data reaches them: specify_finished sets them after learning
        return AMM(np.full(X, 1.0 / X), pi, T)


# --- the complete model ----------------------------------------------------------------------------


@dataclass(frozen=True)
class HumanModelParams:
    """Compliance and response of the robot's model (Sec. 6.2, 6.3). p_r, p_t, p_a are the
    paper's values; it gives no figures for p_c1, p_c2 and these defaults are ours. A protocol
    sets them all."""

    p_c1: float = 0.9  # command obeyed (only at the pantry)
    p_c2: float = 0.8  # after inform: avoid the robot's announced subgoal
    p_r: float = 0.9  # responsivity: answers an ask
    p_t: float = 0.9  # the sensed answer is truthful
    p_a: float = 0.01  # volunteers her subgoal unasked, per step
    # the pace she is believed to lose while a message is spoken (not in the paper's model: 0).
    # KitchenPOMDP prices it as a cost of listen_slowdown x the message's speech steps, the steps
    # of her work a message is expected to take; it overstates the loss when the arm, not she, is
    # what the task waits for
    listen_slowdown: float = 0.0
    # how the interim model's rows without data are read (UNTRAINED_PRIORS, module doc)
    untrained_prior: str = DEFAULT_UNTRAINED_PRIOR

    def __post_init__(self):
        for name in ("p_c1", "p_c2", "p_r", "p_t", "p_a", "listen_slowdown"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        if self.untrained_prior not in UNTRAINED_PRIORS:
            raise ValueError(
                f"untrained_prior must be one of {', '.join(UNTRAINED_PRIORS)}, "
                f"got {self.untrained_prior!r}"
            )


# s_RC's committed intent (comm.INTENTS: none, L3, L4, L6) as the human subgoal it announces;
# L6 (the refill) is not a subgoal of hers, so it changes nothing
_ANNOUNCED_VALUES = (-1, L3, L4)
_ANNOUNCED_SLOT = np.array([{"L3": 1, "L4": 2}.get(name, 0) for name in comm.INTENTS])  # -> slot
N_CONTEXTS = comm.N_PENDING * len(_ANNOUNCED_VALUES)  # (pending command, announced subgoal)


def comply(
    M: np.ndarray, pending: int, announced: int, at_pantry: np.ndarray, params: HumanModelParams
) -> np.ndarray:
    """q_c: the subgoal dynamics M[f, x, x'] = P(x' | x, f) under a communication context.

    - Command (pending station L1/L2, comm.PENDING index 1/2): where she chooses a station, i.e.
      from x = L5, and only at the pantry, she takes the commanded one with p_c1, else her own
      choice. The command lasts in s_RC until she cooks, so one sent early acts when she chooses.
    - Inform (announced L3 or L4): she avoids the robot's subgoal with p_c2: choosing a station
      from L5 she drops, with p_c2, the one whose wrapping station is announced, and from any
      other x she keeps x instead of heading for the announced landmark, with p_c2.
    A command leaves the mass of staying at L5 (her dwell) alone: it changes her choice, not her
    pace. Inform L6 (the refill) is not about her subgoals and changes nothing.
    """
    M = M.copy()
    choice = M[:, L5, [L1, L2]]  # (F, 2) moves from the pantry to a station
    mass = choice.sum(-1, keepdims=True)
    own = normalize(choice)[0]  # her preference
    if announced >= 0:
        avoid = [k for k, wrap in WRAP_OF_STATION.items() if wrap == announced][0]
        moved = params.p_c2 * own[:, avoid]
        own[:, avoid] -= moved
        own[:, 1 - avoid] += moved
    if pending > 0:
        told = np.eye(2)[comm.SUBGOALS.index(comm.PENDING[pending])]  # PENDING: none, L1, L2
        own = np.where(at_pantry[:, None], params.p_c1 * told + (1 - params.p_c1) * own, own)
    # rewrite only the rows a message acts on, so that every other row stays bit-identical
    acts = np.full(len(M), announced >= 0) | (at_pantry if pending > 0 else False)
    M[acts, L5, L1], M[acts, L5, L2] = (mass * own)[acts].T
    if announced >= 0:
        X = M.shape[1]
        others = np.array([x for x in range(X) if x != announced])
        moved = params.p_c2 * M[:, others, announced]
        M[:, others, announced] -= moved
        M[:, others, others] += moved
    return M


class CompleteHumanModel(ContextHumanModel):
    """The human model the kitchen's POMDP uses (`planner.human_model.ContextHumanModel`): the
    interim model in every context c = (pending command, announced subgoal slot) of s_RC, with the
    kitchen's compliance (`comply`)."""

    n_latent = N_SUBGOALS
    n_messages = len(comm.ROBOT_MESSAGES)
    ask = comm.ASK
    n_contexts = N_CONTEXTS

    def __init__(
        self,
        interim: AMM,
        features: KitchenFeatures,
        comm_model: comm.CommModel,
        params: HumanModelParams = HumanModelParams(),
    ):
        self._at_pantry = features.at_pantry()
        super().__init__(interim, features, comm_model, params)

    def _compliance(self, marg, c):
        pending, j = divmod(c, len(_ANNOUNCED_VALUES))
        announced = _ANNOUNCED_VALUES[j]
        if pending == 0 and announced < 0:  # silent: the interim model itself
            return None
        return comply(marg, pending, announced, self._at_pantry, self.params)

    def _contexts_of(self, comm_model):
        _, _, intent, pending = comm_model.decode(np.arange(comm_model.n_states))
        return pending * len(_ANNOUNCED_VALUES) + _ANNOUNCED_SLOT[intent]
