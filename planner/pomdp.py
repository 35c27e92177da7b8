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

Bounds hold for the whole state s_p = (s, s_RC, x_H) (`BoundTables`): the upper bound is value
iteration over (s, x_H) in which the robot sees x_H and may put her in any communication context at
no cost, plus the commitment bonus still to be had from (s, s_RC); the lower bound is the exact
value of the silent default policy over (s, committed intent, pending command, x_H). Both are
computed once per model and solver setting and cached on disk. Planning is undiscounted by default
(discount 1, the task ends): the reward is -1 per step until done, so with discounting a delay near
the end is worth almost nothing now and a robot that is not yet on the critical path procrastinates
(with 0.95, Silent did not pour at all).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np
from numba import njit

from planner import comm
from planner.despot import Kernels, batch_step
from planner.task import HUMAN_ACTIONS, L3, L4, L6, POUR, ROBOT_ACTIONS, KitchenTask

N_TASK_ACTIONS = len(ROBOT_ACTIONS)
N_SUBGOALS = len(comm.SUBGOALS)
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

    def __init__(self, task: KitchenTask, comm_model: comm.CommModel, human_model, *,
                 discount: float = 1.0, messages: tuple[int, ...] = tuple(range(6)),
                 cache_dir: str | os.PathLike | None = None):
        self.task, self.comm, self.human_model = task, comm_model, human_model
        self.discount = float(discount)
        self.messages = tuple(int(m) for m in messages)
        self.n_actions = N_TASK_ACTIONS + len(self.messages)
        self._bounds = BoundTables.load_or_build(task, comm_model, human_model, self.discount,
                                                 cache_dir)
        self.message_legal = message_legality(task)[:, list(self.messages)]
        self.kernels = Kernels(self._kernel_tables(), _step, _greedy, _upper_bound, _lower_bound,
                               _legal)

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
        slowdown = getattr(hm.params, "listen_slowdown", 0.0)
        listening = np.array([0.0] + [-slowdown * comm.speech_steps(m, cm.params.timestep_s)
                                      for m in range(len(comm.ROBOT_MESSAGES))])
        cost = np.ascontiguousarray(cm.cost_table + listening[None, :])
        return (np.asarray(self.messages, dtype=np.int64), task.next_state, task.p_finish,
                task.reward, task.continue_action, finished, cooked, task.done, cm.heard_table,
                cm.next_table, cm.bonus_table, cost, fs, fr,
                np.ascontiguousarray(hm.pi_H, dtype=np.float64),
                np.ascontiguousarray(hm.T_X, dtype=np.float64),
                np.ascontiguousarray(response, dtype=np.float64),
                np.ascontiguousarray(task.greedy_action, dtype=np.int64),
                *self._bounds.data,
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
        particles of a DESPOT node numpy spends its time in call overhead (`commplan-study bench
        planner` prints the compiled figure)."""
        return batch_step(self.kernels, states, action, u)

    def default_action(self, states: np.ndarray) -> np.ndarray:
        return self.task.greedy_action[states[:, 0]]

    def upper_bound(self, states: np.ndarray) -> np.ndarray:
        """An upper bound on the value of s_p under any policy (`BoundTables`), per row."""
        return _bounds_of_rows(self._bounds.data, np.ascontiguousarray(states, dtype=np.int64),
                               True)

    def lower_bound(self, states: np.ndarray) -> np.ndarray:
        """The default policy's value of s_p (`BoundTables`), per row."""
        return _bounds_of_rows(self._bounds.data, np.ascontiguousarray(states, dtype=np.int64),
                               False)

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


_encode = njit(inline="always")(encode_observation)


# data: KitchenPOMDP._kernel_tables() - the step's tables (0-16), the greedy action (17), the
# bound tables (18-22, `BoundTables.data`) and legality (23, 24)
@njit(cache=True)
def _step(data, S, i, action, U, k, d, out, j):
    (messages, next_state, p_finish, reward, continue_action, finished, cooked, done, heard,
     next_rc, bonus, cost, fs, fr, pi_H, T_X, response) = data[:17]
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
    return data[17][S[i, 0]]


@njit(cache=True)
def _upper_bound(data, S, i):
    return upper_bound_row(data[18:23], S, i)


@njit(cache=True)
def _lower_bound(data, S, i):
    return lower_bound_row(data[18:23], S, i)


@njit(cache=True)
def _legal(data, S, i, action):
    legal_robot, message_legal = data[23], data[24]
    n_task = legal_robot.shape[1]
    if action < n_task:
        return legal_robot[S[i, 0], action]
    return message_legal[S[i, 0], action - n_task]


# --- bounds over the whole state s_p = (s, s_RC, x_H) --------------------------------------------
#
# Under silence, the part of s_RC that matters to the future is the committed intent and the
# pending command: the human's context depends on them only, they change only when an activity is
# finished or she cooks, and silence costs nothing. `ip` = intent * N_PENDING + pending indexes it.
N_IP = comm.N_INTENTS * comm.N_PENDING

# How the tables are solved; every setting is part of the cache key.
BOUND_SOLVER = {"tol": 1e-2, "lower_tol": 1e-3, "horizon": 1500.0, "upper_sweeps": 150,
                "lower_sweeps": 5000}
_BOUND_FORMAT = "steer-upper+default-lower/1"  # bumped when the tables' meaning changes


class BoundTables:
    """DESPOT's bounds for the kitchen POMDP, valid for every s_p = (s, s_RC, x_H).

    Upper: U(s, s_RC, x) = W(s, x) + C(s, intent). W is value iteration over (s, x_H) in an MDP
    that relaxes the POMDP three ways: x_H is seen; at every step the robot picks, besides its
    task action, any communication context the human model has (pending command x announced
    subgoal), as if a message had put her there; and messages are free. Every policy of the
    POMDP (history-dependent, with any message sequence) is a policy of this MDP, which earns at
    least the same task reward on every sample path, so W is at least the task-reward part of
    any policy's value. C bounds the communication reward: costs are <= 0 and penalties < 0;
    each kept commitment earns `commitment_bonus`, and a commitment other than the one already in
    s_RC needs an inform first, which costs at least the cheapest message (rho_a). So C is the
    bonus of the current intent if its activity is still to do, plus max(0, bonus - rho_a) for
    each other open activity with a message (the cups at L3, L4, the refills still needed).
    Value iteration starts from 0 >= V* (every task reward is <= 0), and the backup is monotone,
    so every sweep is an upper bound: it is stopped after `upper_sweeps`.

    Lower: L(s, ip, x) is the value of the default policy (the greedy task action, silent) in the
    POMDP itself, from each task state, intent, pending command and x_H: policy evaluation over
    the exact (s, intent, pending, x_H) chain, so it includes the commitment penalty of an intent
    the greedy robot breaks and the human's reaction to a pending command. The default policy
    acts on the observed s only, so the robot can execute it: its value is a lower bound.

    Cached as .npz under `cache_dir` (default: $COMMPLAN_CACHE or ~/.cache/commplan-study) keyed
    by every table the solution reads, the discount and `BOUND_SOLVER`.
    """

    def __init__(self, upper, lower, bonus_left, intent_of_rc, ip_of_rc):
        self.upper, self.lower = upper, lower
        self.bonus_left = bonus_left
        # the compiled bound kernels' argument (see `upper_bound_row`)
        self.data = (upper, lower, bonus_left, intent_of_rc, ip_of_rc)
        self.build_s = 0.0
        self.from_cache = False
        self.lower_sweeps = 0

    @staticmethod
    def key(task: KitchenTask, comm_model: comm.CommModel, human_model, discount: float,
            solver: dict) -> str:
        h = hashlib.sha256(_BOUND_FORMAT.encode())
        n = task.n_states
        for arr in (task.next_state, task.p_finish, task.reward, task.greedy_action,
                    task.legal_robot, task.continue_action, task.cups_mask, task.pitcher,
                    task.stage_of, task.done, comm_model.next_table, comm_model.bonus_table,
                    comm_model.cost_table, np.asarray(human_model.pi_H),
                    np.asarray(human_model.T_X),
                    np.asarray(human_model.features(np.arange(n),
                                                    np.full(n, comm_model.initial))),
                    np.asarray(human_model.context(np.arange(comm_model.n_states)))):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr((float(discount), sorted(solver.items()))).encode())
        return h.hexdigest()[:20]

    @classmethod
    def load_or_build(cls, task, comm_model, human_model, discount, cache_dir=None,
                      solver: dict | None = None) -> "BoundTables":
        solver = {**BOUND_SOLVER, **(solver or {})}
        cache = Path(cache_dir or os.environ.get("COMMPLAN_CACHE")
                     or Path.home() / ".cache" / "commplan-study")
        path = cache / f"bounds-{cls.key(task, comm_model, human_model, discount, solver)}.npz"
        _, _, intent, pending = comm_model.decode(np.arange(comm_model.n_states))
        extras = (commitment_bonus_left(task, comm_model), intent.astype(np.int64),
                  (intent * comm.N_PENDING + pending).astype(np.int64))
        if path.exists():
            try:
                with np.load(path) as z:
                    out = cls(z["upper"], z["lower"], *extras)
                out.from_cache = True
                return out
            except (OSError, KeyError, ValueError):
                pass  # a damaged cache entry is rebuilt
        t0 = time.perf_counter()
        upper, lower, sweeps = _solve_bounds(task, comm_model, human_model, float(discount),
                                             **solver)
        out = cls(upper, lower, *extras)
        out.build_s = time.perf_counter() - t0
        out.lower_sweeps = sweeps
        try:
            cache.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez_compressed(tmp, upper=upper, lower=lower)
            os.replace(tmp, path)
        except OSError:
            pass  # no writable cache: keep the tables in memory only
        return out


def commitment_bonus_left(task: KitchenTask, comm_model: comm.CommModel) -> np.ndarray:
    """(n_states, N_INTENTS): the most communication reward still to earn from task state s with
    committed intent i (see `BoundTables`). A refill happens only with the pitcher empty and a cup
    open, so at most ceil((open cups - pitcher) / capacity) refills remain."""
    bonus = max(comm_model.params.commitment_bonus, 0.0)
    cheapest = -float(comm_model.cost_table[:, 1:].max())  # the least any message costs
    unfilled = 4 - np.array([bin(m).count("1") for m in range(16)])[task.cups_mask]
    cap = task.params.pitcher_capacity
    refills = -(-np.maximum(unfilled - task.pitcher, 0) // cap)
    cup_open = [((task.cups_mask >> k) & 1) == 0 for k in range(4)]
    # per comm.INTENTS (none, L3, L4, L6): is the intent's activity still to do
    intent_open = np.stack([np.zeros(task.n_states, bool), cup_open[2], cup_open[3], refills > 0],
                           axis=1)
    n_open = cup_open[2].astype(int) + cup_open[3] + refills
    return (bonus * intent_open + max(0.0, bonus - cheapest) * (n_open[:, None] - intent_open)
            ).astype(np.float64)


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


def _progress_order(task: KitchenTask) -> np.ndarray:
    """Task states from the most advanced down: progress never goes back (the recipe, the cups,
    the refill), so Gauss-Seidel sweeps in this order carry the value from "done" back fast."""
    n_cups = np.array([bin(m).count("1") for m in range(16)])[task.cups_mask]
    refilled = (n_cups + task.pitcher > task.params.pitcher_capacity).astype(np.int64)
    key = task.human_progress + 17 * (n_cups + 5 * refilled)
    return np.argsort(-key, kind="stable").astype(np.int64)


def _solve_bounds(task: KitchenTask, comm_model: comm.CommModel, human_model, gamma: float, *,
                  tol: float, lower_tol: float, horizon: float, upper_sweeps: int,
                  lower_sweeps: int):
    """(W (n, X), L (n, N_IP, X), lower sweeps) of `BoundTables`."""
    n, cm = task.n_states, comm_model
    order = _progress_order(task)
    pi_H = np.ascontiguousarray(human_model.pi_H, dtype=np.float64)
    T_X = np.ascontiguousarray(human_model.T_X, dtype=np.float64)
    # the contexts a message could put her in, as feature offsets (f = A[s] + B[s_RC], checked by
    # KitchenPOMDP), and which of them change nothing at a feature and subgoal (skipped)
    fs = np.asarray(human_model.features(np.arange(n), np.full(n, cm.initial)), dtype=np.int64)
    base = int(human_model.features(np.array([task.start]), np.array([cm.initial]))[0])
    offsets = np.unique(np.asarray(human_model.features(np.full(cm.n_states, task.start),
                                                  np.arange(cm.n_states)), np.int64) - base)
    same = np.zeros((pi_H.shape[0], pi_H.shape[1]), dtype=bool)
    for f0 in np.unique(fs):
        for j, c in enumerate(offsets):
            for c0 in offsets[:j]:
                same[f0 + c] |= (np.all(pi_H[f0 + c] == pi_H[f0 + c0], axis=-1)
                                 & np.all(T_X[f0 + c] == T_X[f0 + c0], axis=(-2, -1)))
    upper, _, _ = _steered_value_iteration(
        task.next_state, task.p_finish, task.reward, pi_H, T_X, fs, offsets, same,
        task.legal_robot, task.continue_action.astype(np.int64), task.done, order, gamma, tol,
        horizon, upper_sweeps)

    # the default policy over (s, intent, pending, x_H)
    intent, pending = np.divmod(np.arange(N_IP), comm.N_PENDING)
    rc = cm.encode(comm.NO_MESSAGE, cm.t_cap, intent, pending)
    f_ip = np.stack([human_model.features(np.arange(n), np.full(n, r)) for r in rc], axis=1
                    ).astype(np.int64)
    _, _, i2, p2 = cm.decode(cm.next_table[rc, 0])       # (N_IP, finished + 1, cooked), silent
    ip_next = (i2 * comm.N_PENDING + p2).reshape(N_IP, -1).astype(np.int64)
    ip_reward = cm.bonus_table[rc, 0].reshape(N_IP, -1).astype(np.float64)
    a = task.greedy_action.astype(np.int64)
    finished, cooked = task.step_events
    at = (np.arange(n)[:, None, None], np.arange(finished.shape[1])[None, :, None],
          a[:, None, None], np.arange(2)[None, None, :])
    event = ((finished[at].astype(np.int64) + 1) * 2 + cooked[at]).astype(np.int64)
    lower, sweeps, delta, rho, stuck = _evaluate_default(
        task.next_state, task.p_finish, task.reward, pi_H, T_X, f_ip, a, event, ip_next,
        ip_reward, task.done, order, gamma, lower_tol, lower_sweeps)
    if delta >= lower_tol or rho >= 0.5:
        raise RuntimeError(f"default policy evaluation did not converge ({sweeps} sweeps, "
                           f"last change {delta}, residual {rho})")
    if stuck:
        raise RuntimeError(f"the default policy never leaves {stuck} (s, intent, pending, x_H) "
                           "states: its value there is unbounded below")
    # the silent robot earns at most the bonus of the intent already in s_RC; the correction's
    # step count needs a cost of at least 1 per step until done
    bonus_total = max(cm.params.commitment_bonus, 0.0)
    if task.reward[~task.done].max() > -1.0:
        raise RuntimeError("a task step before done costs less than 1: the lower table's "
                           "convergence correction does not hold")
    lower = np.where(task.done[:, None, None], 0.0, lower - rho * (bonus_total - lower) / (1 - rho))
    return upper, lower, sweeps


@njit(cache=True)
def _backup(V, s, ip, x, f, a_r, nxt, p1, R, pi_H, T_X, event, ip_next, ip_reward, gamma,
            min_denom):
    """One backup of robot action a_r at (s, ip, x_H) with the human at feature f, the
    action's self-loop solved exactly: V = (r + gamma * sum_{other} p V') / (1 - gamma * p_self),
    so a human dwelling at a landmark costs one sweep, not hundreds. `event[s, a_h, o]` =
    (finished activity + 1) * 2 + cooked of the transition moves ip by `ip_next` and pays
    `ip_reward`. Where the self-loop's probability is 1 (up to `min_denom`) the denominator is
    `min_denom`, or the result NaN if that is 0."""
    p = p1[s, a_r]
    r = 0.0
    ev = 0.0
    p_self = 0.0
    for a_h in range(nxt.shape[1]):
        w = pi_H[f, x, a_h]
        if w == 0.0:
            continue
        r += w * R[s, a_h, a_r]
        for o in range(2):
            po = p if o == 1 else 1.0 - p
            if po == 0.0:
                continue
            s2 = nxt[s, a_h, a_r, o]
            e = event[s, a_h, o]
            ip2 = ip_next[ip, e]
            r += w * po * ip_reward[ip, e]
            for x2 in range(pi_H.shape[1]):
                t = w * po * T_X[f, x, a_h, x2]
                if t == 0.0:
                    continue
                if s2 == s and x2 == x and ip2 == ip:
                    p_self += t
                else:
                    ev += t * V[s2, ip2, x2]
    denom = 1.0 - gamma * p_self
    if denom <= max(min_denom, 1e-12):
        if min_denom == 0.0:
            return np.nan
        denom = min_denom
    return (r + gamma * ev) / denom


@njit(cache=True)
def _steered_value_iteration(nxt, p1, R, pi_H, T_X, fs, offsets, same, legal, cont, done, order,
                             gamma, tol, horizon, max_sweeps):
    """Gauss-Seidel value iteration over (s, x_H) for the stochastic shortest path (gamma may be
    1: the task ends), the robot choosing its task action and her context (see `_backup`). A
    state the model can stay in forever is charged `horizon` steps, which only raises the value
    (this is the upper bound)."""
    n = nxt.shape[0]
    X = pi_H.shape[1]
    V = np.zeros((n, 1, X))
    no_event = np.zeros((n, nxt.shape[1], 2), np.int64)   # W has no comm part
    ip_next = np.zeros((1, 1), np.int64)
    ip_reward = np.zeros((1, 1))
    delta = 0.0
    sweep = 0
    for sweep in range(max_sweeps):
        delta = 0.0
        for i in range(n):
            s = order[i]
            if done[s]:
                continue
            for x in range(X):
                best = -1e300
                for c in offsets:
                    f = fs[s] + c
                    if same[f, x]:
                        continue
                    for a_r in range(nxt.shape[2]):
                        if not legal[s, a_r] and a_r != cont[s]:  # talking, the arm continues
                            continue
                        q = _backup(V, s, 0, x, f, a_r, nxt, p1, R, pi_H, T_X, no_event,
                                    ip_next, ip_reward, gamma, 1.0 / horizon)
                        if q > best:
                            best = q
                d = abs(best - V[s, 0, x])
                if d > delta:
                    delta = d
                V[s, 0, x] = best
        if delta < tol:
            break
    return V[:, 0, :].copy(), sweep + 1, delta


@njit(cache=True)
def _evaluate_default(nxt, p1, R, pi_H, T_X, f_ip, policy, event, ip_next, ip_reward, done,
                      order, gamma, tol, max_sweeps):
    """Gauss-Seidel evaluation of the silent `policy` over (s, ip, x_H) (see `_backup`).

    From V = 0 the iterates fall toward the value V_pi from above, so the last one is too high by
    e = V - V_pi = sum_t P^t (V - T V) <= rho * E[steps to go], rho = max(V - T V)+ (one exact
    Jacobi pass). Every step costs at least 1 until the task is done and at most
    `bonus_total` is earned back, so E[(discounted) steps to go] <= -V_pi + bonus_total =
    -V + e + bonus_total, whence e <= rho * (bonus_total - V) / (1 - rho): that is subtracted,
    and the table is below V_pi. Returns (V, sweeps, last change, rho, states the chain never leaves)."""
    n = nxt.shape[0]
    X = pi_H.shape[1]
    V = np.zeros((n, f_ip.shape[1], X))
    delta = 0.0
    sweep = 0
    for sweep in range(max_sweeps):
        delta = 0.0
        for i in range(n):
            s = order[i]
            if done[s]:
                continue
            for ip in range(f_ip.shape[1]):
                for x in range(X):
                    v = _backup(V, s, ip, x, f_ip[s, ip], policy[s], nxt, p1, R, pi_H, T_X,
                                event, ip_next, ip_reward, gamma, 0.0)
                    if np.isnan(v):
                        continue
                    d = abs(v - V[s, ip, x])
                    if d > delta:
                        delta = d
                    V[s, ip, x] = v
        if delta < tol:
            break
    rho = 0.0
    stuck = 0
    for s in range(n):
        if done[s]:
            continue
        for ip in range(f_ip.shape[1]):
            for x in range(X):
                v = _backup(V, s, ip, x, f_ip[s, ip], policy[s], nxt, p1, R, pi_H, T_X, event,
                            ip_next, ip_reward, gamma, 0.0)
                if np.isnan(v):
                    stuck += 1
                elif V[s, ip, x] - v > rho:
                    rho = V[s, ip, x] - v
    return V, sweep + 1, delta, rho, stuck
