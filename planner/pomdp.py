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

Bounds are tables over (s, x_H) computed once per model and cached on disk by a hash of the
model: the upper bound is (an early iterate of) the value of the MDP in which the robot sees x_H
(the human in the silent context), the lower bound the value of the greedy default policy in the
same MDP. Both are dynamic programmes over the 5 * |S| pairs. Planning is undiscounted by default
(discount 1, the task ends): the reward is -1 per step until done, so with discounting a delay near
the end is worth almost nothing now and a robot that is not yet on the critical path procrastinates
(seen with 0.95: Silent never poured in 120 steps).
"""

from __future__ import annotations

import functools
import hashlib
import os
import time
from pathlib import Path

import numpy as np
from numba import njit

from planner import comm
from planner.despot import Kernels, batch_step
from planner.task import HAVE_INGREDIENTS, POUR, KitchenTask, ROBOT_ACTIONS

N_TASK_ACTIONS = len(ROBOT_ACTIONS)
N_SUBGOALS = len(comm.SUBGOALS)
N_UTTER = N_SUBGOALS + 1  # index N_SUBGOALS = no utterance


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
    for m, landmark in ((comm.INFORM_L3, 2), (comm.INFORM_L4, 3), (comm.INFORM_L6, 5)):
        legal[:, m] &= ~mid_activity | (at == landmark)
    return legal


def _inverse_cdf(probs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Batched categorical draw: row k of `probs` with uniform u[k]."""
    c = np.cumsum(probs, axis=-1)
    idx = (c < (u * c[..., -1])[:, None]).sum(axis=-1)
    return np.minimum(idx, probs.shape[-1] - 1)


class KitchenPOMDP:
    """Implements `planner.despot.GenerativePOMDP` for the kitchen.

    `messages`: the subset of A_RC the robot may use (empty for Silent and Hand-crafted, whose
    actions are chosen with A_RC empty; all six for CommPlan).
    """

    n_random = 4

    def __init__(self, task: KitchenTask, comm_model: comm.CommModel, human, *,
                 discount: float = 0.95, messages: tuple[int, ...] = tuple(range(6)),
                 cache_dir: str | os.PathLike | None = None):
        self.task, self.comm, self.human = task, comm_model, human
        self.discount = float(discount)
        self.messages = tuple(int(m) for m in messages)
        self.n_actions = N_TASK_ACTIONS + len(self.messages)
        self._bounds = BoundTables.load_or_build(task, comm_model, human, self.discount, cache_dir)
        self.message_legal = message_legality(task)[:, list(self.messages)]
        self.kernels = Kernels(self._kernel_tables(), _step, _greedy, _upper_bound, _lower_bound,
                               _legal)

    def _kernel_tables(self):
        """The arrays the compiled kernels read. The human's feature is separable, f = A[s] + B[s_RC]
        (interim feature times context), which is checked here rather than assumed."""
        task, cm, human = self.task, self.comm, self.human
        n, n_rc = task.n_states, cm.n_states
        fs = np.asarray(human.features(np.arange(n), np.full(n, cm.initial)), dtype=np.int64)
        base = int(human.features(np.array([task.start]), np.array([cm.initial]))[0])
        fr = np.asarray(human.features(np.full(n_rc, task.start), np.arange(n_rc)), np.int64) - base
        rng = np.random.default_rng(0)
        s, r = rng.integers(0, n, 2000), rng.integers(0, n_rc, 2000)
        if not np.array_equal(human.features(s, r), fs[s] + fr[r]):
            raise ValueError("the human model's features are not separable in (s, s_RC)")
        response = np.stack([human.response(np.array([m]))[0] for m in range(-1, 6)])
        return (np.asarray(self.messages, dtype=np.int64), task.next_state, task.p_finish,
                task.reward, task.continue_action, task.cups_mask, task.pitcher, task.stage_of,
                task.done, cm.heard_table, cm.next_table, cm.bonus_table, cm.cost_table, fs, fr,
                np.ascontiguousarray(human.pi_H, dtype=np.float64),
                np.ascontiguousarray(human.T_X, dtype=np.float64),
                np.ascontiguousarray(response, dtype=np.float64),
                np.ascontiguousarray(task.greedy_action, dtype=np.int64),
                self._bounds.upper, self._bounds.lower, float(self._bounds.max_bonus),
                np.ascontiguousarray(task.legal_robot), np.ascontiguousarray(self.message_legal))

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
        particles of a DESPOT node numpy spends its time in call overhead (measured 0.72 ms per
        call with numpy, see `commplan-study bench planner` for the compiled figure)."""
        return batch_step(self.kernels, states, action, u)

    def default_action(self, states: np.ndarray) -> np.ndarray:
        return self.task.greedy_action[states[:, 0]]

    def upper_bound(self, states: np.ndarray) -> np.ndarray:
        return self._bounds.upper[states[:, 0], states[:, 2]] + self._bounds.max_bonus

    def lower_bound(self, states: np.ndarray) -> np.ndarray:
        return self._bounds.lower[states[:, 0], states[:, 2]]

    # --- particles ---------------------------------------------------------------------------

    def particles(self, s: int, s_rc: int, belief: np.ndarray, n: int,
                  rng: np.random.Generator) -> np.ndarray:
        """n particles of s_p from the exact belief over x_H (s and s_RC are observed)."""
        x = rng.choice(N_SUBGOALS, size=n, p=belief / belief.sum())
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


# data: KitchenPOMDP._kernel_tables() - the step's tables, then the bounds and legality
@njit(cache=True)
def _step(data, S, i, action, U, k, d, out, j):
    (messages, next_state, p_finish, reward, continue_action, cups_mask, pitcher, stage, done,
     heard, next_rc, bonus, cost, fs, fr, pi_H, T_X, response) = data[:18]
    n_task = p_finish.shape[1]
    msg = -1 if action < n_task else messages[action - n_task]
    s, rc, x = S[i, 0], S[i, 1], S[i, 2]
    a_r = action if action < n_task else continue_action[s]
    f = fs[s] + fr[heard[rc, msg + 1]]
    a_h = _draw(pi_H[f, x], U[k, d, 0])
    x2 = _draw(T_X[f, x, a_h], U[k, d, 1])
    o = 1 if U[k, d, 2] < p_finish[s, a_r] else 0
    s2 = next_state[s, a_h, a_r, o]
    new = cups_mask[s2] & ~cups_mask[s]
    fin = -1
    if pitcher[s2] > pitcher[s]:
        fin = 5
    elif new == 1:
        fin = 0
    elif new == 2:
        fin = 1
    elif new == 4:
        fin = 2
    elif new == 8:
        fin = 3
    ck = 1 if stage[s] == 1 and (stage[s2] == 2 or stage[s2] == 3) else 0
    rc2 = next_rc[rc, msg + 1, fin + 1, ck]
    rew = reward[s, a_h, a_r] + cost[rc, msg + 1] + bonus[rc, msg + 1, fin + 1, ck]
    utter = _draw(response[msg + 1, x2], U[k, d, 3])
    out[j, 0], out[j, 1], out[j, 2] = s2, rc2, x2
    return (np.int64(s2) * 5 + a_h) * 6 + utter, rew, done[s2]


@njit(cache=True)
def _greedy(data, S, i):
    return data[18][S[i, 0]]


@njit(cache=True)
def _upper_bound(data, S, i):
    return data[19][S[i, 0], S[i, 2]] + data[21]


@njit(cache=True)
def _lower_bound(data, S, i):
    return data[20][S[i, 0], S[i, 2]]


@njit(cache=True)
def _legal(data, S, i, action):
    legal_robot, message_legal = data[22], data[23]
    n_task = legal_robot.shape[1]
    if action < n_task:
        return legal_robot[S[i, 0], action]
    return message_legal[S[i, 0], action - n_task]


def activity_finished(task: KitchenTask, s, s2) -> np.ndarray:
    """LANDMARKS index where the robot finished a pour (cups L1-L4) or a refill (L6), else -1."""
    new = task.cups_mask[s2] & ~task.cups_mask[s]
    cup = np.select([new == 1, new == 2, new == 4, new == 8], [0, 1, 2, 3], -1)
    return np.where(task.pitcher[s2] > task.pitcher[s], 5, cup)


def cooked(task: KitchenTask, s, s2) -> np.ndarray:
    """The human cooked a sandwich in s -> s2 (consumes a pending command)."""
    return (task.stage(s) == HAVE_INGREDIENTS) & np.isin(task.stage(s2), (2, 3))


class BoundTables:
    """V(s, x_H) of the x_H-observed MDP: optimal robot (upper) and greedy robot (lower).

    The human acts by the complete model in the silent context. Cached as .npz under
    `cache_dir` (default: $COMMPLAN_CACHE or ~/.cache/commplan-study) keyed by a hash of the task
    tables, the human model arrays and the discount.
    """

    def __init__(self, upper, lower, max_bonus):
        self.upper, self.lower = upper, lower
        self.max_bonus = max_bonus
        self.build_s = 0.0
        self.from_cache = False

    @staticmethod
    def key(task: KitchenTask, human, discount: float) -> str:
        h = hashlib.sha256()
        for arr in (task.next_state, task.p_finish, task.reward, task.greedy_action,
                    np.asarray(human.pi_H), np.asarray(human.T_X),
                    np.asarray(human.features(np.arange(task.n_states),
                                              np.zeros(task.n_states, dtype=np.int64)))):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr(float(discount)).encode())
        return h.hexdigest()[:20]

    @classmethod
    def load_or_build(cls, task, comm_model, human, discount, cache_dir=None) -> "BoundTables":
        cache = Path(cache_dir or os.environ.get("COMMPLAN_CACHE")
                     or Path.home() / ".cache" / "commplan-study")
        silent = comm_model.initial
        key = cls.key(task, human, discount)
        path = cache / f"bounds-{key}.npz"
        # the tables hold no comm reward: at most 5 commitments (4 pours + a refill) can be kept
        max_bonus = 5 * max(comm_model.params.commitment_bonus, 0.0)
        if path.exists():
            try:
                with np.load(path) as z:
                    out = cls(z["upper"], z["lower"], max_bonus)
                out.from_cache = True
                return out
            except (OSError, KeyError, ValueError):
                pass  # a damaged cache entry is rebuilt
        t0 = time.perf_counter()
        upper, lower = _solve_bounds(task, human, silent, discount)
        out = cls(upper, lower, max_bonus)
        out.build_s = time.perf_counter() - t0
        try:
            cache.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, upper=upper, lower=lower)
            os.replace(tmp, path)
        except OSError:
            pass  # no writable cache: keep the tables in memory only
        return out


def _solve_bounds(task: KitchenTask, human, silent_rc: int, gamma: float, *, tol: float = 1e-2,
                  horizon: float = 1500.0, upper_sweeps: int = 150):
    n = task.n_states
    f = human.features(np.arange(n), np.full(n, silent_rc, dtype=np.int64)).astype(np.int64)
    # progress never goes back (the recipe, the cups, the refill), so sweeping from the most
    # advanced states down carries the value from "done" back in few sweeps
    n_cups = np.array([bin(m).count("1") for m in range(16)])[task.cups_mask]
    refilled = (n_cups + task.pitcher > task.params.pitcher_capacity).astype(np.int64)
    key = task.human_progress + 17 * (n_cups + 5 * refilled)
    order = np.argsort(-key, kind="stable").astype(np.int64)
    args = (task.next_state, task.p_finish, task.reward,
            np.ascontiguousarray(human.pi_H, dtype=np.float64),
            np.ascontiguousarray(human.T_X, dtype=np.float64), f, task.legal_robot, task.done,
            order, float(gamma), float(tol), float(horizon))
    # From V = 0 value iteration only falls toward V* (every reward is <= 0), so each sweep is an
    # upper bound: stop it early. The greedy policy's value must converge to be a lower bound.
    upper, _, _ = _value_iteration()(*args, np.full(n, -1, dtype=np.int64), upper_sweeps)
    lower, sweeps, delta = _value_iteration()(*args, task.greedy_action.astype(np.int64), 5000)
    if delta >= tol:
        raise RuntimeError(f"greedy policy evaluation did not converge ({sweeps} sweeps, {delta})")
    return upper, np.minimum(lower, upper)


@functools.lru_cache(maxsize=None)
def _value_iteration():
    """Gauss-Seidel value iteration over (s, x_H) for the stochastic shortest path (gamma may be
    1: the task ends), compiled. Each backup solves the action's self-loop exactly,
    V = (r + gamma * sum_{other} p V') / (1 - gamma * p_self), so a human dwelling at a landmark
    costs one sweep, not hundreds; states are swept in decreasing task progress. Compiled because
    a sweep is ~10^8 multiply-adds (numpy gathers + einsum took 186 s for the discounted tables)."""
    from numba import njit

    @njit(cache=True)
    def solve(nxt, p1, R, pi_H, T_X, f, legal, done, order, gamma, tol, horizon, policy, max_sweeps):
        n = nxt.shape[0]
        X = pi_H.shape[1]
        V = np.zeros((n, X))
        for sweep in range(max_sweeps):
            delta = 0.0
            for i in range(n):
                s = order[i]
                if done[s]:
                    continue
                fs = f[s]
                for x in range(X):
                    best = -1e300
                    for a_r in range(nxt.shape[2]):
                        if policy[s] >= 0:
                            if a_r != policy[s]:
                                continue
                        elif not legal[s, a_r]:
                            continue
                        p = p1[s, a_r]
                        r = 0.0
                        ev = 0.0
                        p_self = 0.0
                        for a_h in range(nxt.shape[1]):
                            w = pi_H[fs, x, a_h]
                            if w == 0.0:
                                continue
                            r += w * R[s, a_h, a_r]
                            for o in range(2):
                                po = p if o == 1 else 1.0 - p
                                if po == 0.0:
                                    continue
                                s2 = nxt[s, a_h, a_r, o]
                                for x2 in range(X):
                                    t = w * po * T_X[fs, x, a_h, x2]
                                    if t == 0.0:
                                        continue
                                    if s2 == s and x2 == x:
                                        p_self += t
                                    else:
                                        ev += t * V[s2, x2]
                        # a state the model can stay in forever (e.g. a human model that never
                        # leaves a cell) is charged at most `horizon` steps, not infinitely many
                        denom = max(1.0 - gamma * p_self, 1.0 / horizon)
                        q = (r + gamma * ev) / denom
                        if q > best:
                            best = q
                    d = abs(best - V[s, x])
                    if d > delta:
                        delta = d
                    V[s, x] = best
            if delta < tol:
                break
        return V, sweep + 1, delta

    return solve
