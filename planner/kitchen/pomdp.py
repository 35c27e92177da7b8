"""The robot's decision-making POMDP of Sec. 7, derived from the task, comm and human models.

s_p = (s, s_RC, x_H): a (K, 3) int64 array of particles. A_p = A_R u A_RC: actions 0..6 are the
robot's task actions (silence), 7..12 the six messages; on a step the robot spends talking, the arm
carries on with what it was doing (`task.continue_action`), since speaking does not stop it.

T_p (Eqs. 2-4) is sampled, never tabulated over the 2.5e8 states: a_H ~ pi_H(.|s_F, x_H), then
x'_H ~ T_X(.|x_H, s_F, a_H) and s' ~ T(.|s, a_H, a_R) - which is Eq. (3) and Eq. (4) by
marginalising a_H - and s'_RC by T_pc. R_p = R_ps + R_pc: the task reward of the sampled joint
action plus Eq. (1)'s cost and the commitment reward. The observation is (s', a_H, utterance):
the task state and the human's motion are seen (Sec. 3), her subgoal only through her utterances,
drawn from the response model (Sec. 6.3).

Bounds hold for the whole state s_p = (s, s_RC, x_H) (`BoundTables`): the upper bound is the
optimal value over (s, x_H) of an MDP in which the robot sees x_H and may put her in any
communication context at no cost, plus the commitment bonus still to be had from (s, s_RC); the
lower bound is the exact value of the silent default policy over (s, committed intent, pending
command, x_H). Both are computed once per model and solver setting and cached on disk. Planning
is undiscounted by default (discount 1, the task ends): the reward is -1 per step until done, so
with discounting a delay near the end is worth almost nothing now and a robot that is not yet on
the critical path procrastinates (with 0.95, Silent did not pour at all).
"""

from __future__ import annotations

import os

import numpy as np
from numba import njit

from planner.kitchen import comm
from planner.kitchen.bounds import BoundTables
from planner.solver.despot import Kernels, batch_step
from planner.kitchen.task import HUMAN_ACTIONS, L3, L4, L6, POUR, ROBOT_ACTIONS, KitchenTask

N_TASK_ACTIONS = len(ROBOT_ACTIONS)
N_HUMAN_ACTIONS = len(HUMAN_ACTIONS)
N_UTTER = comm.N_UTTERANCE_SLOTS


def encode_observation(next_state, human_action, utterance_slot):
    """The observation (s', a_H, utterance) as one integer (utterance as comm.utterance_slot).
    Plain arithmetic, so that the compiled step uses this very function."""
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


class KitchenPOMDP:
    """Implements `planner.solver.despot.GenerativePOMDP` for the kitchen.

    `messages`: the subset of A_RC the robot may use (empty for Silent and Hand-crafted, whose
    actions are chosen with A_RC empty; all six for CommPlan).
    """

    n_random = 4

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
        self.task, self.comm, self.human_model = task, comm_model, human_model
        self.discount = float(discount)
        self.messages = tuple(int(m) for m in messages)
        self.n_actions = N_TASK_ACTIONS + len(self.messages)
        self._bounds = BoundTables.load_or_build(
            task, comm_model, human_model, self.discount, cache_dir
        )
        self.message_legal = message_legality(task)[:, list(self.messages)]
        self.kernels = Kernels(
            self._kernel_tables(), _step, _greedy, _upper_bound, _lower_bound, _legal
        )

    def _kernel_tables(self):
        """The arrays the compiled kernels read. The human's feature is separable, f = A[s] + B[s_RC]
        (interim feature times context), which is checked here rather than assumed."""
        task, cm, hm = self.task, self.comm, self.human_model
        n, n_rc = task.n_states, cm.n_states
        fs = np.asarray(hm.features(np.arange(n), np.full(n, cm.initial)), dtype=np.int64)
        base = int(hm.features(np.array([task.start]), np.array([cm.initial]))[0])
        fr = np.asarray(hm.features(np.full(n_rc, task.start), np.arange(n_rc)), np.int64) - base
        rng = np.random.default_rng(0)
        s, r = rng.integers(0, n, 2000), rng.integers(0, n_rc, 2000)
        if not np.array_equal(hm.features(s, r), fs[s] + fr[r]):
            raise ValueError("the human model's features are not separable in (s, s_RC)")
        response = np.stack([hm.response(np.array([m]))[0] for m in range(-1, 6)])
        finished, cooked = task.step_events
        # Eq. 1's cost, and (the model's belief) the work she loses while listening: a cost of
        # listen_slowdown x speech steps on each message; messages' costs are <= 0 either way,
        # so the bound tables (BoundTables) still hold
        slowdown = hm.params.listen_slowdown
        listening = np.array(
            [0.0]
            + [
                -slowdown * comm.speech_steps(m, cm.timestep_s)
                for m in range(len(comm.ROBOT_MESSAGES))
            ]
        )
        cost = np.ascontiguousarray(cm.cost_table + listening[None, :])
        return (
            np.asarray(self.messages, dtype=np.int64),
            task.next_state,
            task.p_finish,
            task.reward,
            task.continue_action,
            finished,
            cooked,
            task.done,
            cm.heard_table,
            cm.next_table,
            cm.bonus_table,
            cost,
            fs,
            fr,
            np.ascontiguousarray(hm.pi_H, dtype=np.float64),
            np.ascontiguousarray(hm.T_X, dtype=np.float64),
            np.ascontiguousarray(response, dtype=np.float64),
            np.ascontiguousarray(task.greedy_action, dtype=np.int64),
            *self._bounds.data,
            np.ascontiguousarray(task.legal_robot),
            np.ascontiguousarray(self.message_legal),
        )

    # --- actions -----------------------------------------------------------------------------

    def split_action(self, action: int, s) -> tuple[np.ndarray, int]:
        """(a_R per state, message) of POMDP action `action`."""
        if action < N_TASK_ACTIONS:
            return np.full(np.shape(s), action, dtype=np.int64), comm.NO_MESSAGE
        return self.task.continue_action[s], self.messages[action - N_TASK_ACTIONS]

    def action_name(self, action: int) -> str:
        if action < N_TASK_ACTIONS:
            return ROBOT_ACTIONS[action]
        return comm.ROBOT_MESSAGES[self.messages[action - N_TASK_ACTIONS]]

    def legal_actions(self, states: np.ndarray) -> np.ndarray:
        s = states[:, 0]
        legal = np.ones((len(s), self.n_actions), dtype=bool)
        legal[:, :N_TASK_ACTIONS] = self.task.legal_robot[s]
        legal[:, N_TASK_ACTIONS:] = self.message_legal[s]
        return legal

    # --- the generative model ------------------------------------------------------------------

    def step(self, states: np.ndarray, action: int, u: np.ndarray):
        """T_p, R_p and the observation for a batch of particles, in one compiled pass.

        Numba, not numpy: a step is ~25 dependent table lookups per particle, so with the ~100
        particles of a DESPOT node numpy spends its time in call overhead (`commplan-study bench
        planner` prints the compiled figure)."""
        return batch_step(self.kernels, states, action, u)

    def default_action(self, states: np.ndarray) -> np.ndarray:
        return self.task.greedy_action[states[:, 0]]

    def upper_bound(self, states: np.ndarray) -> np.ndarray:
        """An upper bound on the value of s_p under any policy (`BoundTables`), per row."""
        return _bounds_of_rows(
            self._bounds.data, np.ascontiguousarray(states, dtype=np.int64), True
        )

    def lower_bound(self, states: np.ndarray) -> np.ndarray:
        """The default policy's value of s_p (`BoundTables`), per row."""
        return _bounds_of_rows(
            self._bounds.data, np.ascontiguousarray(states, dtype=np.int64), False
        )

    # --- particles ---------------------------------------------------------------------------

    def particles(
        self, s: int, s_rc: int, belief: np.ndarray, n: int, rng: np.random.Generator
    ) -> np.ndarray:
        """n particles of s_p from the exact belief over the latent values (s and s_RC are
        observed): x_H, or (theta, x_H) as one index for a typed model (`typed_model`)."""
        x = rng.choice(len(belief), size=n, p=belief / belief.sum())
        return np.stack([np.full(n, s), np.full(n, s_rc), x], axis=1).astype(np.int64)


@njit(inline="always")
def _draw(p, u):  # inverse CDF of one categorical row (inlined: no view is made)
    total = 0.0
    for i in range(p.shape[0]):
        total += p[i]
    acc, target = 0.0, u * total
    for i in range(p.shape[0] - 1):
        acc += p[i]
        if target < acc:
            return i
    return p.shape[0] - 1


_encode = njit(inline="always")(encode_observation)


# data: KitchenPOMDP._kernel_tables() - the step's tables [0, STEP_TABLES), the greedy action, the
# bound tables [BOUNDS, BOUNDS_END) (`BoundTables.data`) and the legality of task actions and of
# messages (numba reads these module constants as literals: the tuple's slices stay static)
STEP_TABLES = 17
GREEDY = 17
BOUNDS, BOUNDS_END = 18, 23
LEGAL_TASK, LEGAL_MESSAGE = 23, 24


@njit(cache=True)
def _step(data, S, i, action, U, k, d, out, j):
    (
        messages,
        next_state,
        p_finish,
        reward,
        continue_action,
        finished,
        cooked,
        done,
        heard,
        next_rc,
        bonus,
        cost,
        fs,
        fr,
        pi_H,
        T_X,
        response,
    ) = data[:STEP_TABLES]
    n_task = p_finish.shape[1]
    msg = -1 if action < n_task else messages[action - n_task]
    s, rc, x = S[i, 0], S[i, 1], S[i, 2]
    a_r = action if action < n_task else continue_action[s]
    f = fs[s] + fr[heard[rc, msg + 1]]
    a_h = _draw(pi_H[f, x], U[k, d, 0])
    x2 = _draw(T_X[f, x, a_h], U[k, d, 1])
    o = 1 if U[k, d, 2] < p_finish[s, a_r] else 0
    s2 = next_state[s, a_h, a_r, o]
    fin = finished[s, a_h, a_r, o]
    ck = 1 if cooked[s, a_h, a_r, o] else 0
    rc2 = next_rc[rc, msg + 1, fin + 1, ck]
    rew = reward[s, a_h, a_r] + cost[rc, msg + 1] + bonus[rc, msg + 1, fin + 1, ck]
    utter = _draw(response[msg + 1, x2], U[k, d, 3])
    out[j, 0], out[j, 1], out[j, 2] = s2, rc2, x2
    return _encode(np.int64(s2), a_h, utter), rew, done[s2]


@njit(cache=True)
def _greedy(data, S, i):
    return data[GREEDY][S[i, 0]]


@njit(cache=True)
def _upper_bound(data, S, i):
    return upper_bound_row(data[BOUNDS:BOUNDS_END], S, i)


@njit(cache=True)
def _lower_bound(data, S, i):
    return lower_bound_row(data[BOUNDS:BOUNDS_END], S, i)


@njit(cache=True)
def _legal(data, S, i, action):
    legal_robot, message_legal = data[LEGAL_TASK], data[LEGAL_MESSAGE]
    n_task = legal_robot.shape[1]
    if action < n_task:
        return legal_robot[S[i, 0], action]
    return message_legal[S[i, 0], action - n_task]


# The bound kernels take (tables, state array, row), as a compiled search's kernels do.
@njit(cache=True)
def upper_bound_row(bounds, S, i):
    """U(s_p) of row i of S (rows (s, s_RC, x_H)); `bounds` is `BoundTables.data`."""
    upper, lower, bonus_left, intent_of_rc, ip_of_rc = bounds
    return upper[S[i, 0], S[i, 2]] + bonus_left[S[i, 0], intent_of_rc[S[i, 1]]]


@njit(cache=True)
def lower_bound_row(bounds, S, i):
    """L(s_p) of row i of S (rows (s, s_RC, x_H)); `bounds` is `BoundTables.data`."""
    upper, lower, bonus_left, intent_of_rc, ip_of_rc = bounds
    return lower[S[i, 0], ip_of_rc[S[i, 1]], S[i, 2]]


@njit(cache=True)
def _bounds_of_rows(bounds, S, upper):
    out = np.empty(S.shape[0])
    for i in range(S.shape[0]):
        out[i] = upper_bound_row(bounds, S, i) if upper else lower_bound_row(bounds, S, i)
    return out
