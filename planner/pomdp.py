"""The robot's decision-making POMDP of Sec. 7, derived from a task, a comm and a human model:
one construction for every domain (`DerivedPOMDP`), and its compiled kernels.

s_p = (s, s_RC, x_H): a (K, 3) int64 array of particles. A_p = A_R u A_RC: actions 0..|A_R|-1
are the robot's task actions (silence), then the messages it may use; on a step the robot spends
talking it acts by the domain's `talk_action` (speaking does not stop an arm or a mover).

T_p (Eqs. 2-4) is sampled, never tabulated over the product space: a_H ~ pi_H(.|s_F, x_H), then
x'_H ~ T_X(.|x_H, s_F, a_H) and s' ~ T(.|s, a_H, a_R) - which is Eq. (3) and Eq. (4) by
marginalising a_H - and s'_RC by T_pc. R_p = R_ps + R_pc: the task reward of the sampled joint
action, Eq. (1)'s cost, the commitment reward, and (the model's belief) the work she loses while
listening. The observation is (s', a_H, utterance): the task state and the human's motion are
seen (Sec. 3), her subgoal only through her utterances, drawn from the response model (Sec. 6.3).

What a domain supplies (`DerivedPOMDP`'s three hooks), as tables:

* the task MMDP (`TaskTables`): s' of each joint action and lottery outcome o in {0, 1} with
  P(o = 1), the reward, legality, the default (silent) robot and the robot's action while it
  talks, and the communication event each transition is to T_pc (an index into the comm model's
  event axis: the kitchen's (activity finished, she cooked), Movers' box picked up);
* the communication model (`CommTables`): T_pc and the commitment reward over (s_RC, message,
  event), Eq. (1)'s cost, what she hears, each message's speech steps and its legality;
* DESPOT's bounds (`BoundLayout`), in one form every domain fills: U = upper[s, x] +
  upper_rc[s, upper_class[s_RC]] and L = lower[s, lower_class[s_RC], x] + lower_rc[s_RC]. The
  kitchen's are its `BoundTables`; a domain without bounds of its own can take the generic ones
  of this module (`default_policy_value` for L).

The human model's feature must be separable, f = fs[s] + fr[s_RC] (interim feature times
context; `separable_features` checks it rather than assumes it). Planning is undiscounted by
default (discount 1, the task ends): the reward is -1 per step until done, so with discounting a
delay near the end is worth almost nothing now and a robot that is not yet on the critical path
procrastinates (with 0.95, the kitchen's Silent did not pour at all).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import functools
from typing import NamedTuple

import numpy as np
from numba import njit

from planner.communication import NO_MESSAGE
from planner.solver.despot import Kernels, batch_step


class TaskTables(NamedTuple):
    """A domain's task MMDP as the kernels read it (module doc); n task states, A_H and A_R."""

    next_state: np.ndarray  # (n, A_H, A_R, 2) s' of the joint action and the lottery's outcome
    p_outcome: np.ndarray  # (n, A_H, A_R) float64: P(o = 1)
    reward: np.ndarray  # (n, A_H, A_R) float64
    done: np.ndarray  # (n,) bool
    legal_robot: np.ndarray  # (n, A_R) bool
    default_action: np.ndarray  # (n,) int64: the default policy's task action (silent)
    talk_action: np.ndarray  # (n,) int64: a_R on a step the robot spends talking
    comm_event: np.ndarray  # (n, A_H, A_R, 2): the event index of T_pc's third axis
    robot_actions: tuple  # the names of A_R


class CommTables(NamedTuple):
    """A domain's communication model (M messages, E events; column 0 of a message axis is
    silence, column m + 1 message m)."""

    heard: np.ndarray  # (n_RC, M + 1) int64: the context she is in after hearing the message
    next_rc: np.ndarray  # (n_RC, M + 1, E) int64: T_pc
    bonus: np.ndarray  # (n_RC, M + 1, E) float64: the commitment reward
    cost: np.ndarray  # (n_RC, M + 1) float64: Eq. (1)'s cost
    speech_steps: np.ndarray  # (M,) int64: steps each message takes to say
    message_legal: np.ndarray  # (n, M) bool: may the robot say m in task state s
    messages: tuple  # the names of A_RC


class BoundLayout(NamedTuple):
    """DESPOT's bounds of every s_p = (s, s_RC, x_H), in the form of the module doc."""

    upper: np.ndarray  # (n, X) float64
    upper_rc: np.ndarray  # (n, C_U) float64
    upper_class: np.ndarray  # (n_RC,) int64 in [0, C_U)
    lower: np.ndarray  # (n, C_L, X) float64
    lower_class: np.ndarray  # (n_RC,) int64 in [0, C_L)
    lower_rc: np.ndarray  # (n_RC,) float64


def flat_bounds(upper_s, lower_sx, lower_rc) -> BoundLayout:
    """The layout of bounds that read s_RC only through an additive `lower_rc` (U = upper_s[s]
    for every x_H, L = lower_sx[s, x] + lower_rc[s_RC])."""
    n, X = lower_sx.shape
    n_rc = len(lower_rc)
    return BoundLayout(
        np.ascontiguousarray(np.broadcast_to(np.asarray(upper_s, np.float64)[:, None], (n, X))),
        np.zeros((n, 1)),
        np.zeros(n_rc, np.int64),
        np.ascontiguousarray(lower_sx, dtype=np.float64).reshape(n, 1, X),
        np.zeros(n_rc, np.int64),
        np.ascontiguousarray(lower_rc, dtype=np.float64),
    )


@functools.lru_cache(maxsize=8)
def separable_features(task, comm_model, human_model):
    """(fs (n,), fr (n_RC,)) with f(s, s_RC) = fs[s] + fr[s_RC], checked on 2000 random pairs
    rather than assumed (cached per model objects: a study makes a robot per trial)."""
    hm = human_model
    n, n_rc = task.n_states, comm_model.n_states
    fs = np.asarray(hm.features(np.arange(n), np.full(n, comm_model.initial)), dtype=np.int64)
    base = int(hm.features(np.array([task.start]), np.array([comm_model.initial]))[0])
    fr = np.asarray(hm.features(np.full(n_rc, task.start), np.arange(n_rc)), np.int64) - base
    rng = np.random.default_rng(0)
    s, r = rng.integers(0, n, 2000), rng.integers(0, n_rc, 2000)
    if not np.array_equal(hm.features(s, r), fs[s] + fr[r]):
        raise ValueError("the human model's features are not separable in (s, s_RC)")
    for arr in (fs, fr):
        arr.setflags(write=False)
    return fs, fr


class DerivedPOMDP(ABC):
    """Implements `planner.solver.despot.GenerativePOMDP` for any domain. A domain's subclass
    provides `task_tables()`, `comm_tables()` and `bound_layout()` (module doc).

    `messages`: the subset of A_RC the robot may use (empty for Silent and Hand-crafted, whose
    actions are chosen with A_RC empty; every message for CommPlan); None: every message.
    """

    n_random = 4

    def __init__(
        self,
        task,
        comm_model,
        human_model,
        *,
        discount: float = 1.0,
        messages: tuple[int, ...] | None = None,
    ):
        self.task, self.comm, self.human_model = task, comm_model, human_model
        self.discount = float(discount)
        self.tables = self.task_tables()
        comm_tables = self.comm_tables()
        self.robot_actions = tuple(self.tables.robot_actions)
        self.message_names = tuple(comm_tables.messages)
        if messages is None:
            messages = tuple(range(len(self.message_names)))
        self.messages = tuple(int(m) for m in messages)
        self.n_task_actions = len(self.robot_actions)
        self.n_actions = self.n_task_actions + len(self.messages)
        self.message_legal = np.ascontiguousarray(comm_tables.message_legal[:, list(self.messages)])
        self.bounds = self.bound_layout()
        self.kernels = Kernels(
            self._kernel_tables(comm_tables), _step, _default, _upper_bound, _lower_bound, _legal
        )

    # --- what a domain provides ----------------------------------------------------------------

    @abstractmethod
    def task_tables(self) -> TaskTables:
        """A domain's (abstract: its subclass gives it)."""

    @abstractmethod
    def comm_tables(self) -> CommTables:
        """A domain's (abstract: its subclass gives it)."""

    @abstractmethod
    def bound_layout(self) -> BoundLayout:
        """A domain's (abstract: its subclass gives it)."""

    # --- the kernels' data ---------------------------------------------------------------------

    def _kernel_tables(self, ct: CommTables):
        t, hm = self.tables, self.human_model
        fs, fr = separable_features(self.task, self.comm, hm)
        n_messages = len(ct.messages)
        response = np.stack([hm.response(np.array([m]))[0] for m in range(-1, n_messages)])
        # Eq. 1's cost, and (the model's belief) the work she loses while listening: a cost of
        # listen_slowdown x speech steps on each message; messages' costs are <= 0 either way,
        # so the bounds still hold
        slowdown = hm.params.listen_slowdown
        listening = np.array([0.0] + [-slowdown * int(k) for k in ct.speech_steps])
        cost = np.ascontiguousarray(ct.cost + listening[None, :])
        return (
            np.asarray(self.messages, dtype=np.int64),
            t.next_state,
            np.ascontiguousarray(t.p_outcome, dtype=np.float64),
            np.ascontiguousarray(t.reward, dtype=np.float64),
            np.ascontiguousarray(t.talk_action, dtype=np.int64),
            np.ascontiguousarray(t.comm_event),
            t.done,
            ct.heard,
            np.ascontiguousarray(ct.next_rc),
            np.ascontiguousarray(ct.bonus),
            cost,
            fs,
            fr,
            np.ascontiguousarray(hm.pi_H, dtype=np.float64),
            np.ascontiguousarray(hm.T_X, dtype=np.float64),
            np.ascontiguousarray(response, dtype=np.float64),
            np.ascontiguousarray(t.default_action, dtype=np.int64),
            *self.bounds,
            np.ascontiguousarray(t.legal_robot),
            self.message_legal,
        )

    # --- actions -------------------------------------------------------------------------------

    def split_action(self, action: int, s) -> tuple[np.ndarray, int]:
        """(a_R per state, message) of POMDP action `action`."""
        if action < self.n_task_actions:
            return np.full(np.shape(s), action, dtype=np.int64), NO_MESSAGE
        return self.tables.talk_action[s], self.messages[action - self.n_task_actions]

    def action_name(self, action: int) -> str:
        if action < self.n_task_actions:
            return self.robot_actions[action]
        return self.message_names[self.messages[action - self.n_task_actions]]

    def legal_actions(self, states: np.ndarray) -> np.ndarray:
        s = states[:, 0]
        legal = np.ones((len(s), self.n_actions), dtype=bool)
        legal[:, : self.n_task_actions] = self.tables.legal_robot[s]
        legal[:, self.n_task_actions :] = self.message_legal[s]
        return legal

    # --- the generative model ------------------------------------------------------------------

    def step(self, states: np.ndarray, action: int, u: np.ndarray):
        """T_p, R_p and the observation for a batch of particles, in one compiled pass.

        Numba, not numpy: a step is ~25 dependent table lookups per particle, so with the ~100
        particles of a DESPOT node numpy spends its time in call overhead (`commplan-study bench
        planner` prints the compiled figure)."""
        return batch_step(self.kernels, states, action, u)

    def default_action(self, states: np.ndarray) -> np.ndarray:
        return self.tables.default_action[states[:, 0]]

    def upper_bound(self, states: np.ndarray) -> np.ndarray:
        """An upper bound on the value of s_p under any policy, per row."""
        return _bounds_of_rows(self.bounds, np.ascontiguousarray(states, dtype=np.int64), True)

    def lower_bound(self, states: np.ndarray) -> np.ndarray:
        """The default policy's value of s_p (a lower bound), per row."""
        return _bounds_of_rows(self.bounds, np.ascontiguousarray(states, dtype=np.int64), False)

    def observed_task_state(self, observation):
        """s' of an encoded observation (`_encode`)."""
        n_h, n_utter = self.human_model.pi_H.shape[2], self.kernels.data[RESPONSE].shape[2]
        return observation // (n_h * n_utter)

    # --- particles -----------------------------------------------------------------------------

    def particles(
        self, s: int, s_rc: int, belief: np.ndarray, n: int, rng: np.random.Generator
    ) -> np.ndarray:
        """n particles of s_p from the exact belief over the latent values (s and s_RC are
        observed): x_H, or (theta, x_H) as one index for a typed model."""
        x = rng.choice(len(belief), size=n, p=belief / belief.sum())
        return np.stack([np.full(n, s), np.full(n, s_rc), x], axis=1).astype(np.int64)


# --- the generic lower bound -------------------------------------------------------------------


@njit(cache=True)
def default_policy_value(next_state, p_outcome, reward, done, action, f0, pi_H, T_X, sweeps, floor):
    """V(s, x) of the default robot `action[s]` with her silent model (features f0[s]), by value
    iteration for `sweeps` steps from -`floor` (a trial the default robot has not finished by
    then is valued at the floor): the value of a policy the robot can execute, so a lower bound
    where no message is pending."""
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
                    p1 = p_outcome[s, a_h, a_r]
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


# --- the compiled kernels ----------------------------------------------------------------------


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


# data: DerivedPOMDP._kernel_tables() - the step's tables [0, STEP_TABLES), the default action,
# the bounds [BOUNDS, BOUNDS_END) (`BoundLayout`) and the legality of task actions and of messages
# (numba reads these module constants as literals: the tuple's slices stay static)
STEP_TABLES = 16
RESPONSE = 15
DEFAULT = 16
BOUNDS, BOUNDS_END = 17, 23
LEGAL_TASK, LEGAL_MESSAGE = 23, 24


@njit(cache=True)
def _step(data, S, i, action, U, k, d, out, j):
    (
        messages,
        next_state,
        p_outcome,
        reward,
        talk_action,
        comm_event,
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
    a_r = action if action < n_task else talk_action[s]
    f = fs[s] + fr[heard[rc, msg + 1]]
    a_h = _draw(pi_H[f, x], U[k, d, 0])
    x2 = _draw(T_X[f, x, a_h], U[k, d, 1])
    o = 1 if U[k, d, 2] < p_outcome[s, a_h, a_r] else 0
    s2 = next_state[s, a_h, a_r, o]
    e = comm_event[s, a_h, a_r, o]
    rc2 = next_rc[rc, msg + 1, e]
    rew = reward[s, a_h, a_r] + cost[rc, msg + 1] + bonus[rc, msg + 1, e]
    utter = _draw(response[msg + 1, x2], U[k, d, 3])
    out[j, 0], out[j, 1], out[j, 2] = s2, rc2, x2
    # the observation (s', a_H, utterance slot) as one integer
    obs = (np.int64(s2) * pi_H.shape[2] + a_h) * response.shape[2] + utter
    return obs, rew, done[s2]


@njit(cache=True)
def _default(data, S, i):
    return data[DEFAULT][S[i, 0]]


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
    """U(s_p) of row i of S (rows (s, s_RC, x_H)); `bounds` is a `BoundLayout`."""
    upper, upper_rc, upper_class, lower, lower_class, lower_rc = bounds
    return upper[S[i, 0], S[i, 2]] + upper_rc[S[i, 0], upper_class[S[i, 1]]]


@njit(cache=True)
def lower_bound_row(bounds, S, i):
    """L(s_p) of row i of S (rows (s, s_RC, x_H)); `bounds` is a `BoundLayout`."""
    upper, upper_rc, upper_class, lower, lower_class, lower_rc = bounds
    return lower[S[i, 0], lower_class[S[i, 1]], S[i, 2]] + lower_rc[S[i, 1]]


@njit(cache=True)
def _bounds_of_rows(bounds, S, upper):
    out = np.empty(S.shape[0])
    for i in range(S.shape[0]):
        out[i] = upper_bound_row(bounds, S, i) if upper else lower_bound_row(bounds, S, i)
    return out
