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

import hashlib
import os
import time
from pathlib import Path

import numpy as np
from numba import njit

from planner.kitchen import comm
from planner.solver.despot import Kernels, batch_step
from planner.kitchen.task import HUMAN_ACTIONS, L3, L4, L6, POUR, ROBOT_ACTIONS, KitchenTask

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
    """Implements `planner.solver.despot.GenerativePOMDP` for the kitchen.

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
BOUND_SOLVER = {"horizon": 1500.0, "upper_iterations": 100, "lower_residual": 1e-6}
_BOUND_FORMAT = "steer-upper+default-lower/2"  # bumped when the tables' meaning changes


class BoundTables:
    """DESPOT's bounds for the kitchen POMDP, valid for every s_p = (s, s_RC, x_H).

    Upper: U(s, s_RC, x) = W(s, x) + C(s, intent). W is the optimal value over (s, x_H) of an MDP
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
    W is solved by policy iteration (a state the model can stay in forever charged `horizon`
    steps, which only raises values) and is an upper bound whatever its solver's accuracy: with
    eps its largest Bellman residual (one exact backup of every state), W / (1 + eps) is above
    every backup of itself, since each step costs at least 1, and a table above its own backup
    is above V* (`_optimality_residual`). That scaled table is W (hri2020: eps 1.5e-9).

    Lower: L(s, ip, x) is the value of the default policy (the greedy task action, silent) in the
    POMDP itself, from each task state, intent, pending command and x_H: the exact solution of
    the linear policy-evaluation system over the (s, intent, pending, x_H) chain, so it includes
    the commitment penalty of an intent the greedy robot breaks and the human's reaction to a
    pending command. The default policy acts on the observed s only, so the robot can execute
    it: its value is a lower bound. The solution's floating-point residual rho (one exact backup
    of every state) bounds its error, which is subtracted (`_policy_residual`; hri2020: rho
    1.3e-9, at most 1e-6 off).

    `_solve_bounds` solves both over the strongly connected components of the chains in reverse
    topological order (task progress never goes back, so they are small): about 11 s for the
    hri2020 models on the reference machine, where 150 value-iteration sweeps of W and 420
    Gauss-Seidel sweeps of L took about 2 minutes (and W had not converged: it was up to 59
    above the optimum).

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
        self.stats: dict = {}   # of the solve (`_solve_bounds`), when built here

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
        upper, lower, stats = _solve_bounds(task, comm_model, human_model, float(discount),
                                            **solver)
        out = cls(upper, lower, *extras)
        out.build_s = time.perf_counter() - t0
        out.stats = stats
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


def _solve_bounds(task: KitchenTask, comm_model: comm.CommModel, human_model, gamma: float, *,
                  horizon: float, upper_iterations: int, lower_residual: float):
    """(W (n, X), L (n, N_IP, X), statistics) of `BoundTables`.

    Both tables are solved over the strongly connected components of their chain's graph, in
    reverse topological order, so that a component's successors outside it are final when it is
    solved: task progress never goes back, so the components are small (hri2020: at most 75
    (s, ip, x_H) states for L, 645 (s, x_H) states for W). L is the exact solution of each
    component's linear system (`_evaluate_policy`); W is policy iteration within each
    component (`_policy_iteration_by_component`), started from the value of one of its policies
    (L without intent or command). Each is then checked by one exact backup of every state and
    moved by what that residual allows, so that L <= V_pi and W >= V* hold despite rounding."""
    n, cm = task.n_states, comm_model
    if task.reward[~task.done].max() > -1.0:
        # both corrections count steps by their cost (at least 1 each until done)
        raise RuntimeError("a task step before done costs less than 1: the bound tables' "
                           "convergence corrections do not hold")
    pi_H = np.ascontiguousarray(human_model.pi_H, dtype=np.float64)
    T_X = np.ascontiguousarray(human_model.T_X, dtype=np.float64)
    X, n_task = pi_H.shape[1], task.p_finish.shape[1]
    stats = {}

    # L: the default policy over (s, intent, pending, x_H)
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
    lower_chain = (task.next_state, task.p_finish, task.reward, pi_H, T_X, event, ip_next,
                   ip_reward)
    lower_choices = _choice_lists(f_ip.reshape(-1, 1), np.repeat(a, N_IP)[:, None],
                                  np.repeat(~task.done, N_IP)[:, None])
    t0 = time.perf_counter()
    ptr = lower_choices[0]
    everyone = np.arange(n * N_IP * X)
    policy = np.where(ptr[:-1] < ptr[1:], ptr[:-1], -1).repeat(X)
    v_pi = np.zeros(len(everyone))
    stuck, largest = _evaluate_policy(everyone, everyone, policy, *lower_choices[1:], lower_chain,
                                      gamma, 0.0, v_pi)
    if stuck:
        raise RuntimeError(f"the default policy never leaves {stuck} (s, intent, pending, x_H) "
                           "states: its value there is unbounded below")
    rho = _policy_residual(v_pi, *lower_choices, lower_chain, gamma)
    # rho is computed in floating point: a backup sums fewer than 100 terms, so its rounding is
    # below 100 * 2^-53 (1.1e-14) of the terms' magnitudes; 1e-12 of them is a wide margin
    rho += 1e-12 * (2 * np.abs(v_pi).max() + np.abs(task.reward).max() + np.abs(ip_reward).max())
    if rho >= lower_residual:
        raise RuntimeError(f"default policy evaluation did not converge (residual {rho} of the "
                           "direct solve)")
    # the correction of `_policy_residual`: the silent robot earns at most the bonus of the
    # intent already in s_RC
    bonus_total = max(cm.params.commitment_bonus, 0.0)
    v_pi = v_pi.reshape(n, N_IP, X)
    lower = np.where(task.done[:, None, None], 0.0, v_pi - rho * (bonus_total - v_pi) / (1 - rho))
    stats.update(lower_s=time.perf_counter() - t0, lower_largest_component=largest,
                 lower_residual=rho)

    # W: the contexts a message could put her in, as feature offsets (f = A[s] + B[s_RC],
    # checked by KitchenPOMDP), and which of them change nothing at a feature and subgoal
    # (skipped); the choices at s are every (context, task action), the arm continuing while
    # it talks
    t0 = time.perf_counter()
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
    may_do = ((task.legal_robot | (np.arange(n_task)[None, :] == task.continue_action[:, None]))
              & ~task.done[:, None])
    shape = (n, len(offsets), n_task)
    upper_choices = _choice_lists(
        np.broadcast_to(fs[:, None, None] + offsets[None, :, None], shape).reshape(n, -1),
        np.broadcast_to(np.arange(n_task), shape).reshape(n, -1),
        np.broadcast_to(may_do[:, None, :], shape).reshape(n, -1))
    no_event = np.zeros((n, N_HUMAN_ACTIONS, 2), np.int64)   # W has no comm part
    upper_chain = (task.next_state, task.p_finish, task.reward, pi_H, T_X, no_event,
                   np.zeros((1, 1), np.int64), np.zeros((1, 1)))
    everyone = np.arange(n * X)
    ptr = upper_choices[0]
    order, start = _components(*_successor_graph(everyone, everyone, ptr[:-1].repeat(X),
                                                 ptr[1:].repeat(X), *upper_choices[1:], same,
                                                 upper_chain))
    # the start: with neither intent nor command nothing changes ip and nothing is paid for it,
    # so v_pi there is the value of a policy of W's MDP (that context and the greedy action)
    upper, iterations, stuck, largest = _policy_iteration_by_component(
        order, start, *upper_choices, same, upper_chain, gamma, 1.0 / horizon, upper_iterations,
        np.ascontiguousarray(v_pi[:, 0, :]).ravel())
    if stuck:
        raise RuntimeError(f"policy iteration met a policy that never leaves {stuck} (s, x_H) "
                           "states, although it started from a policy's value")
    eps = _optimality_residual(upper, *upper_choices, same, upper_chain, gamma, 1.0 / horizon)
    # as rho above: a choice's backup divides its numerator (r plus the other successors' p V',
    # whose p sum to at most the denominator d) by d, so its rounding is below 1.1e-14 of
    # |r| / d + max|V| <= |its value| + 2 max|V|, and the best choice is worth about max|V|
    eps += 1e-12 * (1.0 + 3.0 * np.abs(upper).max())
    if upper.max() > 0.0:
        raise RuntimeError("the upper table has a positive value: its correction does not hold")
    upper = upper / (1.0 + eps)
    stats.update(upper_s=time.perf_counter() - t0, upper_components=len(start) - 1,
                 upper_iterations=iterations, upper_largest_component=largest,
                 upper_residual=eps)
    return upper.reshape(n, X), lower, stats


def _choice_lists(f, a_r, allowed):
    """The (feature, robot action) pairs to back up at each group g = s * n_ip + ip of a chain, as
    CSR lists (ptr (G + 1), f, a_r): row g of the (G, K) arrays, kept where `allowed`, in order."""
    allowed = np.asarray(allowed, dtype=bool)
    ptr = np.concatenate([[0], np.cumsum(allowed.sum(axis=1))]).astype(np.int64)
    return (ptr, np.ascontiguousarray(np.asarray(f)[allowed], dtype=np.int64),
            np.ascontiguousarray(np.asarray(a_r)[allowed], dtype=np.int64))


# a strongly connected component of a policy's chain is solved as a dense system (hri2020: at
# most 75 states for the default policy, 635 for W's policies)
_MAX_DENSE_BLOCK = 4000


@njit(cache=True, inline="always")
def _transition_row(chain, i, f, a_r, V, record, cols, probs):
    """Row i = (s * n_ip + ip) * X + x_H of a chain under robot action a_r with the human at
    feature f, as (successors recorded, expected reward, sum over successors other than i of
    p V, p of i itself). With `record` it writes the successors' indices and probabilities into
    `cols`, `probs` (a successor may come more than once) and sums nothing against V; without,
    it writes nothing (a backup: buffers would make it ~3.5x slower). `chain` = (next_state,
    p_finish, reward, pi_H, T_X, event, ip_next, ip_reward): `event[s, a_h, o]` = (finished
    activity + 1) * 2 + cooked of the transition moves ip by `ip_next` and pays `ip_reward`."""
    nxt, p1, R, pi_H, T_X, event, ip_next, ip_reward = chain
    X, n_ip = pi_H.shape[1], ip_next.shape[0]
    g, x = divmod(i, X)
    s, ip = divmod(g, n_ip)
    p = p1[s, a_r]
    r = ev = p_self = 0.0
    m = 0
    for a_h in range(nxt.shape[1]):
        w = pi_H[f, x, a_h]
        if w == 0.0:
            continue
        r += w * R[s, a_h, a_r]
        for o in range(2):
            po = p if o == 1 else 1.0 - p
            if po == 0.0:
                continue
            e = event[s, a_h, o]
            r += w * po * ip_reward[ip, e]
            first = (nxt[s, a_h, a_r, o] * n_ip + ip_next[ip, e]) * X
            for x2 in range(X):
                t = w * po * T_X[f, x, a_h, x2]
                if t == 0.0:
                    continue
                j = first + x2
                if record:
                    cols[m] = j
                    probs[m] = t
                    m += 1
                elif j == i:
                    p_self += t
                else:
                    ev += t * V[j]
    return m, r, ev, p_self


@njit(cache=True)
def _row_buffers(chain):
    """Room for one recorded `_transition_row`."""
    nxt, X = chain[0], chain[3].shape[1]
    size = nxt.shape[1] * 2 * X
    return np.empty(size, np.int64), np.empty(size)


@njit(cache=True, inline="always")
def _backup(V, i, f, a_r, chain, gamma, min_denom, cols, probs):
    """(backed-up value, one-step residual V[i] - (r + gamma * sum p V')) of row i under a_r with
    the human at feature f. The value solves the row's self-loop exactly: V = (r + gamma *
    sum_{other} p V') / (1 - gamma * p_self), so a human dwelling at a landmark costs one backup,
    not hundreds. Where the self-loop's probability is 1 (up to `min_denom`) the denominator is
    `min_denom`, or the value NaN if that is 0. (`cols`, `probs`: `_row_buffers`, unused.)"""
    _, r, ev, p_self = _transition_row(chain, i, f, a_r, V, False, cols, probs)
    residual = V[i] - (r + gamma * (p_self * V[i] + ev))
    denom = 1.0 - gamma * p_self
    if denom <= max(min_denom, 1e-12):
        if min_denom == 0.0:
            return np.nan, residual
        denom = min_denom
    return (r + gamma * ev) / denom, residual


@njit(cache=True, inline="always")
def _best_backup(V, i, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, cols, probs,
                 current):
    """(the best backup of row i over its group's choices (`_choice_lists`), that choice, the
    backup of choice `current`), skipping a feature that changes nothing at its subgoal
    (`skip[f, x_H]`); -1e300 (choice -1) where there is none."""
    x = i % chain[3].shape[1]
    g = i // chain[3].shape[1]
    best, choice, now = -1e300, -1, -1e300
    for k in range(ptr[g], ptr[g + 1]):
        if skip[choice_f[k], x]:
            continue
        q = _backup(V, i, choice_f[k], choice_a[k], chain, gamma, min_denom, cols, probs)[0]
        if q > best:
            best, choice = q, k
        if k == current:
            now = q
    return best, choice, now


@njit(cache=True)
def _successor_graph(rows, local, first, stop, choice_f, choice_a, skip, chain):
    """The graph of the chain over `rows` as CSR (indptr, indices) over their positions: t -> u
    if some choice of rows[t] (choices first[t] .. stop[t] - 1 of `_choice_lists`, less the
    skipped ones, whose rows equal an earlier choice's) can reach a successor j with local[j] = u
    (-1: outside `rows`, left out)."""
    X = chain[3].shape[1]
    cols, probs = _row_buffers(chain)
    mark = np.full(rows.shape[0], -1, np.int64)
    indptr = np.zeros(rows.shape[0] + 1, np.int64)
    indices = np.empty(0, np.int32)
    for fill in range(2):          # count, then write
        at = 0
        for t in range(rows.shape[0]):
            i = rows[t]
            for k in range(first[t], stop[t]):
                if skip[choice_f[k], i % X]:
                    continue
                m = _transition_row(chain, i, choice_f[k], choice_a[k], probs, True, cols,
                                    probs)[0]   # recording reads no V
                for e in range(m):
                    u = local[cols[e]]
                    if u >= 0 and mark[u] != t:
                        mark[u] = t
                        if fill:
                            indices[at] = u
                        at += 1
            if not fill:
                indptr[t + 1] = at
        if not fill:
            indices = np.empty(at, np.int32)
            mark[:] = -1
    return indptr, indices


@njit(cache=True)
def _components(indptr, indices):
    """Strongly connected components of a CSR graph (Tarjan's algorithm, iterative), in reverse
    topological order: every edge leaving component k goes to a component before it. Returns
    (the nodes, component by component; the components' starts in it, and its length last)."""
    n = indptr.shape[0] - 1
    index = np.full(n, -1, np.int64)
    low = np.empty(n, np.int64)
    on_stack = np.zeros(n, np.bool_)
    stack = np.empty(n, np.int64)      # Tarjan's stack of visited nodes
    call = np.empty(n, np.int64)       # the depth-first path, with each node's next edge
    next_edge = np.empty(n, np.int64)
    order = np.empty(n, np.int64)
    start = np.empty(n + 1, np.int64)
    top = depth = placed = n_comp = counter = 0
    for root in range(n):
        if index[root] >= 0:
            continue
        index[root] = low[root] = counter
        counter += 1
        stack[top] = root
        top += 1
        on_stack[root] = True
        call[0], next_edge[0], depth = root, indptr[root], 1
        while depth > 0:
            v = call[depth - 1]
            e = next_edge[depth - 1]
            if e < indptr[v + 1]:
                next_edge[depth - 1] = e + 1
                w = indices[e]
                if index[w] < 0:
                    index[w] = low[w] = counter
                    counter += 1
                    stack[top] = w
                    top += 1
                    on_stack[w] = True
                    call[depth], next_edge[depth] = w, indptr[w]
                    depth += 1
                elif on_stack[w] and index[w] < low[v]:
                    low[v] = index[w]
                continue
            depth -= 1
            if depth > 0 and low[v] < low[call[depth - 1]]:
                low[call[depth - 1]] = low[v]
            if low[v] == index[v]:
                start[n_comp] = placed
                n_comp += 1
                while True:
                    top -= 1
                    w = stack[top]
                    on_stack[w] = False
                    order[placed] = w
                    placed += 1
                    if w == v:
                        break
    start[n_comp] = placed
    return order, start[:n_comp + 1].copy()


@njit(cache=True)
def _policy_iteration_by_component(order, start, ptr, choice_f, choice_a, skip, chain, gamma,
                                   min_denom, max_iterations, V0):
    """W: policy iteration for the backup of `_best_backup`, component by component in
    `_components`' order (a single state's best backup is exact). Within a component, the policy
    is greedy for the values so far (`V0` at first, which must be a policy's value: then every
    policy met reaches the component's exits and its chain can be solved), its values are solved
    exactly (`_evaluate_policy`), and a state changes its choice only for a strictly better one,
    until none does (or `max_iterations`). Returns (V, the most iterations a component took,
    states of a policy met that never leaves, the largest component of a policy's chain)."""
    X = chain[3].shape[1]
    cols, probs = _row_buffers(chain)
    V = V0.copy()
    local = np.full(V.shape[0], -1, np.int64)
    most = stuck = largest = 0
    for k in range(start.shape[0] - 1):
        rows = order[start[k]:start[k + 1]]
        if rows.shape[0] == 1:
            i = rows[0]
            done = ptr[i // X] == ptr[i // X + 1]
            V[i] = 0.0 if done else _best_backup(V, i, ptr, choice_f, choice_a, skip, chain,
                                                 gamma, min_denom, cols, probs, -1)[0]
            continue
        local[rows] = np.arange(rows.shape[0])
        policy = np.full(rows.shape[0], -1, np.int64)
        for it in range(max_iterations):
            changed = 0
            for t in range(rows.shape[0]):
                i = rows[t]
                if ptr[i // X] == ptr[i // X + 1]:
                    continue  # done
                best, c, now = _best_backup(V, i, ptr, choice_f, choice_a, skip, chain, gamma,
                                            min_denom, cols, probs, policy[t])
                if policy[t] >= 0 and best <= now + 1e-12 * (1.0 + abs(now)):
                    continue
                policy[t] = c
                changed += 1
            if changed == 0:
                break
            most = max(most, it + 1)
            never_left, block = _evaluate_policy(rows, local, policy, choice_f, choice_a, chain,
                                                 gamma, min_denom, V)
            stuck += never_left
            largest = max(largest, block)
        local[rows] = -1
    return V, most, stuck, largest


@njit(cache=True)
def _evaluate_policy(rows, local, choice, choice_f, choice_a, chain, gamma, min_denom, V):
    """Solve the policy's values exactly on `rows` (local[rows[t]] = t, -1 elsewhere), rows[t]
    taking choice[t] of `_choice_lists` (-1: done, value 0), into V, whose other entries are
    fixed. The rows' graph under the policy is split into strongly connected components
    (`_components`), solved in reverse topological order so that a component's successors
    outside it are final, each as the dense system d_i V_i - gamma sum_{j != i in C} p_ij V_j =
    r_i + gamma sum_{j not in C} p_ij V_j (d_i = `_backup`'s denominator; most components are
    one state, solved by its self-loop). Returns (the states the chain never leaves: those of a
    component none of whose rows leaks, left at 0; the largest component)."""
    cols, probs = _row_buffers(chain)
    stop = np.where(choice >= 0, choice + 1, 0)
    never_skip = np.zeros((chain[3].shape[0], chain[3].shape[1]), np.bool_)
    order, start = _components(*_successor_graph(rows, local, np.maximum(choice, 0), stop,
                                                 choice_f, choice_a, never_skip, chain))
    comp = np.full(rows.shape[0], -1, np.int64)
    pos = np.zeros(rows.shape[0], np.int64)
    room = np.empty(1)     # the dense systems' matrix, grown as needed
    stuck = largest = 0
    for k in range(start.shape[0] - 1):
        lo, hi = start[k], start[k + 1]
        m = hi - lo
        largest = max(largest, m)
        if m == 1 and choice[order[lo]] < 0:
            V[rows[order[lo]]] = 0.0  # done
            continue
        if m > _MAX_DENSE_BLOCK:
            raise RuntimeError("a strongly connected component of a policy's chain is too large "
                               "for its dense solve")
        for u in range(lo, hi):
            comp[order[u]] = k
            pos[order[u]] = u - lo
        if room.shape[0] < m * m:
            room = np.empty(m * m)
        A = room[:m * m].reshape(m, m)
        A[:] = 0.0
        b = np.zeros(m)
        leaks = False
        for u in range(m):
            t = order[lo + u]
            i = rows[t]          # a state with successors is not done: it has its choice
            n_succ, b[u], _, _ = _transition_row(chain, i, choice_f[choice[t]],
                                                 choice_a[choice[t]], V, True, cols, probs)
            p_self = 0.0
            for e in range(n_succ):
                j = cols[e]
                if j == i:
                    p_self += probs[e]
                elif local[j] >= 0 and comp[local[j]] == k:
                    A[u, pos[local[j]]] -= gamma * probs[e]
                else:
                    b[u] += gamma * probs[e] * V[j]
            A[u, u] = max(1.0 - gamma * p_self, min_denom)
            leaks |= A[u].sum() > 1e-12
        if not leaks:
            stuck += m
            continue
        _solve_dense(A, b)
        for u in range(m):
            V[rows[order[lo + u]]] = b[u]
    return stuck, largest


@njit(cache=True)
def _solve_dense(A, b):
    """b <- A^-1 b by Gaussian elimination with partial pivoting, A overwritten (numba's
    np.linalg.solve takes seconds to compile, this a fraction of one)."""
    m = b.shape[0]
    for c in range(m):
        p = c
        for r in range(c + 1, m):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        if p != c:
            for q in range(c, m):
                A[c, q], A[p, q] = A[p, q], A[c, q]
            b[c], b[p] = b[p], b[c]
        for r in range(c + 1, m):
            f = A[r, c] / A[c, c]
            if f != 0.0:
                for q in range(c + 1, m):
                    A[r, q] -= f * A[c, q]
                b[r] -= f * b[c]
    for c in range(m - 1, -1, -1):
        acc = b[c]
        for q in range(c + 1, m):
            acc -= A[c, q] * b[q]
        b[c] = acc / A[c, c]


@njit(cache=True)
def _policy_residual(V, ptr, choice_f, choice_a, chain, gamma):
    """rho = max(V - T V)+ of the policy (one choice per group) over the states not done, by one
    exact backup of each, in the one-step form T V = r + gamma P V.

    e = V - V_pi = sum_t (gamma P)^t (V - T V) <= rho * E[(discounted) steps to go]. Every step
    costs at least 1 until the task is done and at most `bonus_total` is earned back, so
    E[steps to go] <= -V_pi + bonus_total = -V + e + bonus_total, whence e <= rho *
    (bonus_total - V) / (1 - rho): subtracting that puts the table below V_pi."""
    X = chain[3].shape[1]
    cols, probs = _row_buffers(chain)
    rho = 0.0
    for i in range(V.shape[0]):
        c = ptr[i // X]
        if c == ptr[i // X + 1]:
            continue  # done
        res = _backup(V, i, choice_f[c], choice_a[c], chain, gamma, 0.0, cols, probs)[1]
        rho = max(rho, res)
    return rho


@njit(cache=True)
def _optimality_residual(V, ptr, choice_f, choice_a, skip, chain, gamma, min_denom):
    """eps = max(B V - V)+ over the states not done, B the best backup (`_best_backup`), by one
    exact backup of each.

    Then U = V / (1 + eps) >= V* wherever V <= 0. For each choice, with d its denominator (in
    (0, 1]) and r <= -1 its reward, q(U) = (r + gamma sum_{other} p U') / d = (1 - lam) r / d +
    lam q(V) <= -(1 - lam) + lam (V + eps) = U at lam = 1 / (1 + eps): so U >= q(U) >= r +
    gamma sum p U' (the self-loop included; a denominator raised to 1 / horizon only raises q,
    as the numerator is negative) for every choice of every state. Then U(s_t) + the rewards
    so far is a supermartingale under any policy: a policy that finishes earns at most U, and
    one that does not earns -infinity (at least 1 a step)."""
    X = chain[3].shape[1]
    cols, probs = _row_buffers(chain)
    eps = 0.0
    for i in range(V.shape[0]):
        if ptr[i // X] == ptr[i // X + 1]:
            continue  # done
        best = _best_backup(V, i, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, cols,
                            probs, -1)[0]
        eps = max(eps, best - V[i])
    return eps
