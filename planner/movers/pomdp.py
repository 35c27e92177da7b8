"""The robot's POMDP for Movers (CommPlan Sec. 7), derived from the task, comm and human models.

s_p = (s, s_RC, x_H): (K, 3) int64 particles. A_p = A_R u A_RC: actions 0..5 are the robot's
moves and hold (silence), 6.. the messages it may use; on a step the robot spends talking it
acts by the task's default robot (`MoversTask.default_action`): it walks on while it speaks.

T_p (Eqs. 2-4) is sampled, as the kitchen's: a_H ~ pi_H(.|s_F, x_H), x'_H ~ T_X(.|x_H, s_F,
a_H), s' ~ T(.|s, a_H, a_R) (the carry lottery), s'_RC by T_pc. R_p: the task's -1 a step,
Eq. (1)'s cost, the commitment bonus or penalty, and the believed cost of her listening
(`HumanModelParams.listen_slowdown` x the message's speech steps; 0 in the paper's model). The
observation is (s', a_H, utterance).

Bounds over the whole s_p: the upper bound is minus the fewest steps to the end over every
joint action (`MoversTask.steps_to_go`, a BFS), plus the commitment bonus of every box still to
lift: no robot with any person does better. The lower bound is the value of the default robot
with the silent model of her (context: no message) over (s, x_H), by value iteration for
`LOWER_SWEEPS` steps from -`LOWER_FLOOR` (a trial the default robot has not finished by then is
valued at the floor), plus the penalty of an open inform (it may be broken). Where a message is
pending the silent model's value is an estimate, not a bound.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from planner.movers import comm
from planner.movers.task import ACTIONS, N_ACTIONS, MoversTask
from planner.solver.despot import Kernels, batch_step

N_TASK_ACTIONS = N_ACTIONS
N_UTTER = comm.N_UTTERANCE_SLOTS
LOWER_SWEEPS = 600  # steps of the lower bound's value iteration (the task takes 43 at best)
LOWER_FLOOR = 1000.0


def encode_observation(next_state, human_action, utterance_slot):
    """The observation (s', a_H, utterance slot) as one integer."""
    return (next_state * N_ACTIONS + human_action) * N_UTTER + utterance_slot


def observed_task_state(observation):
    return observation // (N_ACTIONS * N_UTTER)


@njit(cache=True)
def _default_value(next_state, p_lottery, reward, done, action, f0, pi_H, T_X, sweeps, floor):
    """V(s, x) of the default robot `action[s]` with her silent model (module doc)."""
    n, X = next_state.shape[0], pi_H.shape[1]
    A = pi_H.shape[2]
    V = np.full((n, X), -floor)
    for s in range(n):
        if done[s]:
            V[s, :] = 0.0
    W = V.copy()
    for _ in range(sweeps):
        change = 0.0
        for s in range(n):
            if done[s]:
                continue
            a_r = action[s]
            f = f0[s]
            for x in range(X):
                v = 0.0
                for a_h in range(A):
                    p_a = pi_H[f, x, a_h]
                    if p_a == 0.0:
                        continue
                    p1 = p_lottery[s, a_h, a_r]
                    s0, s1 = next_state[s, a_h, a_r, 0], next_state[s, a_h, a_r, 1]
                    cont = 0.0
                    for x2 in range(X):
                        q = T_X[f, x, a_h, x2]
                        if q == 0.0:
                            continue
                        cont += q * ((1.0 - p1) * V[s0, x2] + p1 * V[s1, x2])
                    v += p_a * (reward[s, a_h, a_r] + cont)
                W[s, x] = v
                d = abs(v - V[s, x])
                if d > change:
                    change = d
        V, W = W, V
        if change < 1e-9:
            break
    return V


@functools.lru_cache(maxsize=8)
def separable_features(task: MoversTask, comm_model: comm.CommModel, human_model):
    """f = fs[s] + fr[s_RC heard], checked rather than assumed (cached per model objects)."""
    hm = human_model
    n, n_rc = task.n_states, comm_model.n_states
    fs = np.asarray(hm.features(np.arange(n), np.full(n, comm_model.initial)), np.int64)
    base = int(hm.features(np.array([task.start]), np.array([comm_model.initial]))[0])
    fr = np.asarray(hm.features(np.full(n_rc, task.start), np.arange(n_rc)), np.int64) - base
    rng = np.random.default_rng(0)
    s, r = rng.integers(0, n, 2000), rng.integers(0, n_rc, 2000)
    if not np.array_equal(hm.features(s, r), fs[s] + fr[r]):
        raise ValueError("the human model's features are not separable in (s, s_RC)")
    for arr in (fs, fr):
        arr.setflags(write=False)
    return fs, fr


@functools.lru_cache(maxsize=8)
def bound_tables(task: MoversTask, comm_model: comm.CommModel, human_model):
    """(upper (n,), lower (n, X), open penalty (n_RC,)) of the module doc, computed once per
    model objects: a study makes a robot per trial, and the lower bound's value iteration takes
    a second."""
    p = comm_model.params
    at_place = (task.box_status == 0).sum(1)
    upper = (-task.steps_to_go + p.commitment_bonus * at_place).astype(np.float64)
    fs, _ = separable_features(task, comm_model, human_model)
    lower = _default_value(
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
    open_penalty = np.where(intent > 0, p.commitment_penalty, 0.0).astype(np.float64)
    for arr in (upper, lower, open_penalty):
        arr.setflags(write=False)
    return upper, lower, open_penalty


class MoversPOMDP:
    """Implements `planner.solver.despot.GenerativePOMDP` for Movers. `messages`: the subset of
    A_RC the robot may use (empty for Silent and Hand-crafted, all seven for CommPlan)."""

    n_random = 4

    def __init__(
        self,
        task: MoversTask,
        comm_model: comm.CommModel,
        human_model,
        *,
        discount: float = 1.0,
        messages: tuple[int, ...] = tuple(range(comm.N_MESSAGES)),
    ):
        self.task, self.comm, self.human_model = task, comm_model, human_model
        self.discount = float(discount)
        self.messages = tuple(int(m) for m in messages)
        self.n_actions = N_TASK_ACTIONS + len(self.messages)
        self.message_legal = np.ascontiguousarray(
            comm.message_legality(task)[:, list(self.messages)]
        )
        self.upper_table, self.lower_table, self.open_penalty = self._bounds()
        self.kernels = Kernels(
            self._kernel_tables(), _step, _default, _upper_bound, _lower_bound, _legal
        )

    def _separable_features(self):
        return separable_features(self.task, self.comm, self.human_model)

    def _bounds(self):
        return bound_tables(self.task, self.comm, self.human_model)

    def _kernel_tables(self):
        task, cm, hm = self.task, self.comm, self.human_model
        fs, fr = self._separable_features()
        response = np.stack([hm.response(np.array([m]))[0] for m in range(-1, comm.N_MESSAGES)])
        slowdown = hm.params.listen_slowdown
        listening = np.array(
            [0.0]
            + [-slowdown * comm.speech_steps(m, cm.timestep_s) for m in range(comm.N_MESSAGES)]
        )
        cost = np.ascontiguousarray(cm.cost_table + listening[None, :])
        return (
            np.asarray(self.messages, dtype=np.int64),
            task.next_state,
            task.p_lottery,
            np.ascontiguousarray(task.reward),
            np.ascontiguousarray(task.default_action),
            task.picked_up,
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
            self.upper_table,
            self.lower_table,
            self.open_penalty,
            np.ascontiguousarray(task.legal_robot),
            self.message_legal,
        )

    # --- actions -------------------------------------------------------------------------------

    def split_action(self, action: int, s: int) -> tuple[int, int]:
        """(a_R, message) of POMDP action `action` in task state s."""
        if action < N_TASK_ACTIONS:
            return int(action), comm.NO_MESSAGE
        return int(self.task.default_action[s]), self.messages[action - N_TASK_ACTIONS]

    def action_name(self, action: int) -> str:
        if action < N_TASK_ACTIONS:
            return ACTIONS[action]
        return comm.ROBOT_MESSAGES[self.messages[action - N_TASK_ACTIONS]]

    def legal_actions(self, states: np.ndarray) -> np.ndarray:
        s = states[:, 0]
        legal = np.ones((len(s), self.n_actions), dtype=bool)
        legal[:, :N_TASK_ACTIONS] = self.task.legal_robot[s]
        legal[:, N_TASK_ACTIONS:] = self.message_legal[s]
        return legal

    # --- the generative model ------------------------------------------------------------------

    def step(self, states: np.ndarray, action: int, u: np.ndarray):
        return batch_step(self.kernels, states, action, u)

    def default_action(self, states: np.ndarray) -> np.ndarray:
        return self.task.default_action[states[:, 0]]

    def upper_bound(self, states: np.ndarray) -> np.ndarray:
        return self.upper_table[states[:, 0]]

    def lower_bound(self, states: np.ndarray) -> np.ndarray:
        return self.lower_table[states[:, 0], states[:, 2]] + self.open_penalty[states[:, 1]]

    def particles(self, s: int, s_rc: int, belief: np.ndarray, n: int, rng) -> np.ndarray:
        """n particles of s_p from the exact belief over x_H (s and s_RC are observed)."""
        x = rng.choice(len(belief), size=n, p=belief / belief.sum())
        return np.stack([np.full(n, s), np.full(n, s_rc), x], axis=1).astype(np.int64)


@njit(inline="always")
def _draw(p, u):  # inverse CDF of one categorical row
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

# data: MoversPOMDP._kernel_tables() (numba reads these module constants as literals)
STEP_TABLES = 16
DEFAULT = 4
UPPER, LOWER, OPEN_PENALTY = 16, 17, 18
LEGAL_TASK, LEGAL_MESSAGE = 19, 20


@njit(cache=True)
def _step(data, S, i, action, U, k, d, out, j):
    (
        messages,
        next_state,
        p_lottery,
        reward,
        default_action,
        picked_up,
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
    n_task = reward.shape[2]
    msg = -1 if action < n_task else messages[action - n_task]
    s, rc, x = S[i, 0], S[i, 1], S[i, 2]
    a_r = action if action < n_task else default_action[s]
    f = fs[s] + fr[heard[rc, msg + 1]]
    a_h = _draw(pi_H[f, x], U[k, d, 0])
    x2 = _draw(T_X[f, x, a_h], U[k, d, 1])
    o = 1 if U[k, d, 2] < p_lottery[s, a_h, a_r] else 0
    s2 = next_state[s, a_h, a_r, o]
    pk = picked_up[s, a_h, a_r, o]
    rc2 = next_rc[rc, msg + 1, pk + 1]
    rew = reward[s, a_h, a_r] + cost[rc, msg + 1] + bonus[rc, msg + 1, pk + 1]
    utter = _draw(response[msg + 1, x2], U[k, d, 3])
    out[j, 0], out[j, 1], out[j, 2] = s2, rc2, x2
    return _encode(np.int64(s2), a_h, utter), rew, done[s2]


@njit(cache=True)
def _default(data, S, i):
    return data[DEFAULT][S[i, 0]]


@njit(cache=True)
def _upper_bound(data, S, i):
    return data[UPPER][S[i, 0]]


@njit(cache=True)
def _lower_bound(data, S, i):
    return data[LOWER][S[i, 0], S[i, 2]] + data[OPEN_PENALTY][S[i, 1]]


@njit(cache=True)
def _legal(data, S, i, action):
    legal_robot, message_legal = data[LEGAL_TASK], data[LEGAL_MESSAGE]
    n_task = legal_robot.shape[1]
    if action < n_task:
        return legal_robot[S[i, 0], action]
    return message_legal[S[i, 0], action - n_task]
