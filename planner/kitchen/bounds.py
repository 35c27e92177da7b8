"""DESPOT's bounds for the kitchen POMDP (`BoundTables`), valid for the whole state
s_p = (s, s_RC, x_H): the tables and their solver. The compiled kernels that read them in a
search are `planner.pomdp.upper_bound_row` and `lower_bound_row` (as `KitchenPOMDP.bound_layout`).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np
from numba import njit

from planner.kitchen import comm
from planner.kitchen.task import HUMAN_ACTIONS, KitchenTask

# Under silence, the part of s_RC that matters to the future is the committed intent and the
# pending command: the human's context depends on them only, they change only when an activity is
# finished or she cooks, and silence costs nothing. `ip` = intent * N_PENDING + pending indexes it.
N_IP = comm.N_INTENTS * comm.N_PENDING

# How the tables are solved; every setting is part of the cache key.
BOUND_SOLVER = {"horizon": 1500.0, "upper_iterations": 100, "lower_residual": 1e-6}
_BOUND_FORMAT = "steer-upper+default-lower/2"  # bumped when the tables' meaning changes


# the tables last read from the disk cache, by path (one entry: a process's planners mostly share
# one model; seconds of decompression each otherwise)
_LAST_LOADED: dict = {}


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
        self.stats: dict = {}  # of the solve (`_solve_bounds`), when built here

    @staticmethod
    def key(
        task: KitchenTask, comm_model: comm.CommModel, human_model, discount: float, solver: dict
    ) -> str:
        h = hashlib.sha256(_BOUND_FORMAT.encode())
        n = task.n_states
        # not the messages' cost: neither table reads it (W has no comm part, L is silent), and
        # the bonus still to be had is computed at load (`commitment_bonus_left`); so a planner
        # priced apart (`tune`'s candidates) reuses the tables of its commitment reward
        for arr in (
            task.next_state,
            task.p_finish,
            task.reward,
            task.greedy_action,
            task.legal_robot,
            task.continue_action,
            task.cups_mask,
            task.pitcher,
            task.stage_of,
            task.done,
            comm_model.next_table,
            comm_model.bonus_table,
            np.asarray(human_model.pi_H),
            np.asarray(human_model.T_X),
            np.asarray(human_model.features(np.arange(n), np.full(n, comm_model.initial))),
            np.asarray(human_model.context(np.arange(comm_model.n_states))),
        ):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr((float(discount), sorted(solver.items()))).encode())
        return h.hexdigest()[:20]

    @classmethod
    def load_or_build(
        cls, task, comm_model, human_model, discount, cache_dir=None, solver: dict | None = None
    ) -> "BoundTables":
        solver = {**BOUND_SOLVER, **(solver or {})}
        parts = getattr(human_model, "type_models", None)
        if parts is not None:  # a typed model (planner.kitchen.typed_model): its types' tables
            return cls._stacked(task, comm_model, parts, discount, cache_dir, solver)
        cache = bounds_cache(cache_dir)
        path = cache / f"bounds-{cls.key(task, comm_model, human_model, discount, solver)}.npz"
        extras = _extras(task, comm_model)
        if path in _LAST_LOADED:  # planners priced apart share tables: read once a process
            out = cls(*_LAST_LOADED[path], *extras)
            out.from_cache = True
            return out
        if path.exists():
            try:
                with np.load(path) as z:
                    out = cls(z["upper"], z["lower"], *extras)
                out.from_cache = True
                _LAST_LOADED.clear()
                _LAST_LOADED[path] = (out.upper, out.lower)
                return out
            except (OSError, KeyError, ValueError):
                pass  # a damaged cache entry is rebuilt
        t0 = time.perf_counter()
        upper, lower, stats = _solve_bounds(
            task, comm_model, human_model, float(discount), **solver
        )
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

    @classmethod
    def _stacked(cls, task, comm_model, type_models, discount, cache_dir, solver) -> "BoundTables":
        """The tables of a typed model over (s, s_RC, (theta, x_H)), latent index theta * X + x:
        each type's own tables side by side. theta never changes, so a state's value under any
        policy is its value in its type's POMDP, and each type's upper (lower) table bounds it
        from above (below); each is solved, checked and cached as a single model's."""
        keys = tuple(
            cls.key(task, comm_model, m, discount, solver) for m in type_models
        )  # the memo's key: the types' tables, in order
        if keys in _LAST_STACKED:
            out = cls(*_LAST_STACKED[keys], *_extras(task, comm_model))
            out.from_cache = True
            return out
        parts = [
            cls.load_or_build(task, comm_model, m, discount, cache_dir, solver) for m in type_models
        ]
        upper = np.ascontiguousarray(np.concatenate([p.upper for p in parts], axis=1))
        lower = np.ascontiguousarray(np.concatenate([p.lower for p in parts], axis=2))
        _LAST_STACKED.clear()  # one typed model a process, as _LAST_LOADED keeps one table
        _LAST_STACKED[keys] = (upper, lower)
        out = cls(upper, lower, *parts[0].data[2:])
        out.build_s = sum(p.build_s for p in parts)
        out.from_cache = all(p.from_cache for p in parts)
        out.stats = {"types": [p.stats for p in parts]}
        return out


def _extras(task, comm_model) -> tuple:
    """The tables besides W and L that the bound kernels read: the bonus still to earn, and each
    s_RC's committed intent and (intent, pending command) index."""
    _, _, intent, pending = comm_model.decode(np.arange(comm_model.n_states))
    return (
        commitment_bonus_left(task, comm_model),
        intent.astype(np.int64),
        (intent * comm.N_PENDING + pending).astype(np.int64),
    )


# the stacked tables of the typed model last built, by its types' keys (seconds to stack)
_LAST_STACKED: dict = {}


def bounds_cache(cache_dir=None) -> Path:
    """Where the bound tables are cached: `cache_dir`, else $COMMPLAN_CACHE, else
    ~/.cache/commplan-study (a study's progress says when none is there yet: a first run)."""
    return Path(
        cache_dir or os.environ.get("COMMPLAN_CACHE") or Path.home() / ".cache" / "commplan-study"
    )


def commitment_bonus_left(task: KitchenTask, comm_model: comm.CommModel) -> np.ndarray:
    """(n_states, N_INTENTS): the most communication reward still to earn from task state s with
    committed intent i (see `BoundTables`). A refill happens only with the pitcher empty and a cup
    open, so at most ceil((open cups - pitcher) / capacity) refills remain."""
    bonus = max(comm_model.cost_params.commitment_bonus, 0.0)
    cheapest = -float(comm_model.cost_table[:, 1:].max())  # the least any message costs
    unfilled = 4 - np.array([bin(m).count("1") for m in range(16)])[task.cups_mask]
    cap = task.params.pitcher_capacity
    refills = -(-np.maximum(unfilled - task.pitcher, 0) // cap)
    cup_open = [((task.cups_mask >> k) & 1) == 0 for k in range(4)]
    # per comm.INTENTS (none, L3, L4, L6): is the intent's activity still to do
    intent_open = np.stack(
        [np.zeros(task.n_states, bool), cup_open[2], cup_open[3], refills > 0], axis=1
    )
    n_open = cup_open[2].astype(int) + cup_open[3] + refills
    return (
        bonus * intent_open + max(0.0, bonus - cheapest) * (n_open[:, None] - intent_open)
    ).astype(np.float64)


def _solve_bounds(
    task: KitchenTask,
    comm_model: comm.CommModel,
    human_model,
    gamma: float,
    *,
    horizon: float,
    upper_iterations: int,
    lower_residual: float,
):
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
        raise RuntimeError(
            "a task step before done costs less than 1: the bound tables' "
            "convergence corrections do not hold"
        )
    pi_H = np.ascontiguousarray(human_model.pi_H, dtype=np.float64)
    T_X = np.ascontiguousarray(human_model.T_X, dtype=np.float64)
    X, n_task = pi_H.shape[1], task.p_finish.shape[1]
    stats = {}

    # L: the default policy over (s, intent, pending, x_H)
    intent, pending = np.divmod(np.arange(N_IP), comm.N_PENDING)
    rc = cm.encode(comm.NO_MESSAGE, cm.t_cap, intent, pending)
    f_ip = np.stack([human_model.features(np.arange(n), np.full(n, r)) for r in rc], axis=1).astype(
        np.int64
    )
    _, _, i2, p2 = cm.decode(cm.next_table[rc, 0])  # (N_IP, finished + 1, cooked), silent
    ip_next = (i2 * comm.N_PENDING + p2).reshape(N_IP, -1).astype(np.int64)
    ip_reward = cm.bonus_table[rc, 0].reshape(N_IP, -1).astype(np.float64)
    a = task.greedy_action.astype(np.int64)
    finished, cooked = task.step_events
    at = (
        np.arange(n)[:, None, None],
        np.arange(finished.shape[1])[None, :, None],
        a[:, None, None],
        np.arange(2)[None, None, :],
    )
    event = ((finished[at].astype(np.int64) + 1) * 2 + cooked[at]).astype(np.int64)
    lower_chain = (
        task.next_state,
        task.p_finish,
        task.reward,
        pi_H,
        T_X,
        event,
        ip_next,
        ip_reward,
    )
    lower_choices = _choice_lists(
        f_ip.reshape(-1, 1), np.repeat(a, N_IP)[:, None], np.repeat(~task.done, N_IP)[:, None]
    )
    t0 = time.perf_counter()
    ptr = lower_choices[0]
    everyone = np.arange(n * N_IP * X)
    policy = np.where(ptr[:-1] < ptr[1:], ptr[:-1], -1).repeat(X)
    v_pi = np.zeros(len(everyone))
    stuck, largest = _evaluate_policy(
        everyone, everyone, policy, *lower_choices[1:], lower_chain, gamma, 0.0, v_pi
    )
    if stuck:
        raise RuntimeError(
            f"the default policy never leaves {stuck} (s, intent, pending, x_H) "
            "states: its value there is unbounded below"
        )
    rho = _policy_residual(v_pi, *lower_choices, lower_chain, gamma)
    # rho is computed in floating point: a backup sums fewer than 100 terms, so its rounding is
    # below 100 * 2^-53 (1.1e-14) of the terms' magnitudes; 1e-12 of them is a wide margin
    rho += 1e-12 * (2 * np.abs(v_pi).max() + np.abs(task.reward).max() + np.abs(ip_reward).max())
    if rho >= lower_residual:
        raise RuntimeError(
            f"default policy evaluation did not converge (residual {rho} of the direct solve)"
        )
    # the correction of `_policy_residual`: the silent robot earns at most the bonus of the
    # intent already in s_RC
    bonus_total = max(cm.cost_params.commitment_bonus, 0.0)
    v_pi = v_pi.reshape(n, N_IP, X)
    lower = np.where(task.done[:, None, None], 0.0, v_pi - rho * (bonus_total - v_pi) / (1 - rho))
    stats.update(
        lower_s=time.perf_counter() - t0, lower_largest_component=largest, lower_residual=rho
    )

    # W: the contexts a message could put her in, as feature offsets (f = A[s] + B[s_RC],
    # checked by KitchenPOMDP), and which of them change nothing at a feature and subgoal
    # (skipped); the choices at s are every (context, task action), the arm continuing while
    # it talks
    t0 = time.perf_counter()
    fs = np.asarray(human_model.features(np.arange(n), np.full(n, cm.initial)), dtype=np.int64)
    base = int(human_model.features(np.array([task.start]), np.array([cm.initial]))[0])
    offsets = np.unique(
        np.asarray(
            human_model.features(np.full(cm.n_states, task.start), np.arange(cm.n_states)), np.int64
        )
        - base
    )
    same = np.zeros((pi_H.shape[0], pi_H.shape[1]), dtype=bool)
    for f0 in np.unique(fs):
        for j, c in enumerate(offsets):
            for c0 in offsets[:j]:
                same[f0 + c] |= np.all(pi_H[f0 + c] == pi_H[f0 + c0], axis=-1) & np.all(
                    T_X[f0 + c] == T_X[f0 + c0], axis=(-2, -1)
                )
    may_do = (
        task.legal_robot | (np.arange(n_task)[None, :] == task.continue_action[:, None])
    ) & ~task.done[:, None]
    shape = (n, len(offsets), n_task)
    upper_choices = _choice_lists(
        np.broadcast_to(fs[:, None, None] + offsets[None, :, None], shape).reshape(n, -1),
        np.broadcast_to(np.arange(n_task), shape).reshape(n, -1),
        np.broadcast_to(may_do[:, None, :], shape).reshape(n, -1),
    )
    no_event = np.zeros((n, len(HUMAN_ACTIONS), 2), np.int64)  # W has no comm part
    upper_chain = (
        task.next_state,
        task.p_finish,
        task.reward,
        pi_H,
        T_X,
        no_event,
        np.zeros((1, 1), np.int64),
        np.zeros((1, 1)),
    )
    everyone = np.arange(n * X)
    ptr = upper_choices[0]
    order, start = _components(
        *_successor_graph(
            everyone,
            everyone,
            ptr[:-1].repeat(X),
            ptr[1:].repeat(X),
            *upper_choices[1:],
            same,
            upper_chain,
        )
    )
    # the start: with neither intent nor command nothing changes ip and nothing is paid for it,
    # so v_pi there is the value of a policy of W's MDP (that context and the greedy action)
    upper, iterations, stuck, largest = _policy_iteration_by_component(
        order,
        start,
        *upper_choices,
        same,
        upper_chain,
        gamma,
        1.0 / horizon,
        upper_iterations,
        np.ascontiguousarray(v_pi[:, 0, :]).ravel(),
    )
    if stuck:
        raise RuntimeError(
            f"policy iteration met a policy that never leaves {stuck} (s, x_H) "
            "states, although it started from a policy's value"
        )
    eps = _optimality_residual(upper, *upper_choices, same, upper_chain, gamma, 1.0 / horizon)
    # as rho above: a choice's backup divides its numerator (r plus the other successors' p V',
    # whose p sum to at most the denominator d) by d, so its rounding is below 1.1e-14 of
    # |r| / d + max|V| <= |its value| + 2 max|V|, and the best choice is worth about max|V|
    eps += 1e-12 * (1.0 + 3.0 * np.abs(upper).max())
    if upper.max() > 0.0:
        raise RuntimeError("the upper table has a positive value: its correction does not hold")
    upper = upper / (1.0 + eps)
    stats.update(
        upper_s=time.perf_counter() - t0,
        upper_components=len(start) - 1,
        upper_iterations=iterations,
        upper_largest_component=largest,
        upper_residual=eps,
    )
    return upper.reshape(n, X), lower, stats


def _choice_lists(f, a_r, allowed):
    """The (feature, robot action) pairs to back up at each group g = s * n_ip + ip of a chain, as
    CSR lists (ptr (G + 1), f, a_r): row g of the (G, K) arrays, kept where `allowed`, in order."""
    allowed = np.asarray(allowed, dtype=bool)
    ptr = np.concatenate([[0], np.cumsum(allowed.sum(axis=1))]).astype(np.int64)
    return (
        ptr,
        np.ascontiguousarray(np.asarray(f)[allowed], dtype=np.int64),
        np.ascontiguousarray(np.asarray(a_r)[allowed], dtype=np.int64),
    )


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
def _best_backup(
    V, i, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, cols, probs, current
):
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
    for fill in range(2):  # count, then write
        at = 0
        for t in range(rows.shape[0]):
            i = rows[t]
            for k in range(first[t], stop[t]):
                if skip[choice_f[k], i % X]:
                    continue
                m = _transition_row(chain, i, choice_f[k], choice_a[k], probs, True, cols, probs)[
                    0
                ]  # recording reads no V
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
    stack = np.empty(n, np.int64)  # Tarjan's stack of visited nodes
    call = np.empty(n, np.int64)  # the depth-first path, with each node's next edge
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
    return order, start[: n_comp + 1].copy()


@njit(cache=True)
def _policy_iteration_by_component(
    order, start, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, max_iterations, V0
):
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
        rows = order[start[k] : start[k + 1]]
        if rows.shape[0] == 1:
            i = rows[0]
            done = ptr[i // X] == ptr[i // X + 1]
            V[i] = (
                0.0
                if done
                else _best_backup(
                    V, i, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, cols, probs, -1
                )[0]
            )
            continue
        local[rows] = np.arange(rows.shape[0])
        policy = np.full(rows.shape[0], -1, np.int64)
        for it in range(max_iterations):
            changed = 0
            for t in range(rows.shape[0]):
                i = rows[t]
                if ptr[i // X] == ptr[i // X + 1]:
                    continue  # done
                best, c, now = _best_backup(
                    V,
                    i,
                    ptr,
                    choice_f,
                    choice_a,
                    skip,
                    chain,
                    gamma,
                    min_denom,
                    cols,
                    probs,
                    policy[t],
                )
                if policy[t] >= 0 and best <= now + 1e-12 * (1.0 + abs(now)):
                    continue
                policy[t] = c
                changed += 1
            if changed == 0:
                break
            most = max(most, it + 1)
            never_left, block = _evaluate_policy(
                rows, local, policy, choice_f, choice_a, chain, gamma, min_denom, V
            )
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
    order, start = _components(
        *_successor_graph(
            rows, local, np.maximum(choice, 0), stop, choice_f, choice_a, never_skip, chain
        )
    )
    comp = np.full(rows.shape[0], -1, np.int64)
    pos = np.zeros(rows.shape[0], np.int64)
    room = np.empty(1)  # the dense systems' matrix, grown as needed
    stuck = largest = 0
    for k in range(start.shape[0] - 1):
        lo, hi = start[k], start[k + 1]
        m = hi - lo
        largest = max(largest, m)
        if m == 1 and choice[order[lo]] < 0:
            V[rows[order[lo]]] = 0.0  # done
            continue
        if m > _MAX_DENSE_BLOCK:
            raise RuntimeError(
                "a strongly connected component of a policy's chain is too large "
                "for its dense solve"
            )
        for u in range(lo, hi):
            comp[order[u]] = k
            pos[order[u]] = u - lo
        if room.shape[0] < m * m:
            room = np.empty(m * m)
        A = room[: m * m].reshape(m, m)
        A[:] = 0.0
        b = np.zeros(m)
        leaks = False
        for u in range(m):
            t = order[lo + u]
            i = rows[t]  # a state with successors is not done: it has its choice
            n_succ, b[u], _, _ = _transition_row(
                chain, i, choice_f[choice[t]], choice_a[choice[t]], V, True, cols, probs
            )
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
        best = _best_backup(
            V, i, ptr, choice_f, choice_a, skip, chain, gamma, min_denom, cols, probs, -1
        )[0]
        eps = max(eps, best - V[i])
    return eps
