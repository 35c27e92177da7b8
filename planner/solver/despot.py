"""Generic online DESPOT (Somani, Ye, Hsu, Lee, NIPS 2013; Ye et al., JAIR 2017), compiled.

A problem is a small generative interface (:class:`GenerativePOMDP`) whose dynamics are numba
kernels over one scenario's state row (:class:`Kernels`); :class:`Despot` turns a set of K
sampled start states into a decision. Belief tracking is the caller's business: this module
never updates a belief and knows nothing about any particular domain.

Semantics follow the C++ reference (AdaCompNUS/despot, ``src/solver/despot.cpp``):

* K scenarios, each a start state plus a fixed stream of uniforms ``u[k, d, :]`` for depth d;
  every scenario weighs 1/K, and node bounds are weighted sums discounted to the root
  (``gamma**depth * sum / K``), so a child's bounds add up directly into its parent's.
* Node initialisation: lower bound = default-policy rollout (or the model's ``lower_bound``),
  upper bound = model ``upper_bound``; the regularisation ``lam`` is charged once per node of
  a policy (``upper - lam`` at each belief node, ``-lam`` in each action's step reward).
* Trials descend by the best upper bound action, then the observation child of largest
  weighted excess uncertainty ``WEU(b) = gap(b) - xi * weight(b) * gap(root)``; stop when the
  gap closes, the depth reaches D, or WEU <= 0. Backup along the path. With ``lam > 0`` the
  reference's "blocker" pruning is applied.
* The root action is chosen by the lower bound (the reference's ``OptimalAction``).

Speed: the whole trial loop - descent, expansion of every legal action over all scenarios at a
node, bounds, rollouts, backup, pruning - is compiled code over array-backed trees
(:mod:`planner.solver.despot_search`), one copy per problem with the problem's kernels bound in
(:func:`bind`). Python only keeps the clock between chunks of trials (numba code that reads a
clock cannot be cached) and grows the node arrays when a chunk reports that the next trial
might not fit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np
from numba import njit

from planner.solver import despot_search
from planner.solver.settings import DespotSettings
from planner.solver.despot_search import (
    DV,
    EXPANDED,
    LO,
    MAXDEPTH,
    NP,
    NQ,
    NV,
    QA,
    RUN_BUDGET,
    RUN_FULL,
    SIMS,
    TRIALS,
    UP,
    VA,
    VNQ,
    VQ,
)

__all__ = [
    "GenerativePOMDP",
    "WithLowerBound",
    "WithLegalActions",
    "StepResult",
    "Kernels",
    "Despot",
    "DespotSettings",
    "PlanStats",
    "batch_step",
    "bind",
]


class Kernels(NamedTuple):
    """A problem's dynamics for the compiled search: numba ``@njit`` functions of one scenario.

    A scenario's state is row ``i`` of an int64 array ``S`` (problems with scalar states use
    rows of width 1): kernels take the array and the row, not a row view (a view costs two
    atomic reference-count updates, which were 40 % of the search's time). ``data`` is the
    problem's own tuple of arrays/scalars, passed through untouched:

    * ``step(data, S, i, a, U, k, d, out, j) -> (obs: int64, reward: float64, terminal: bool)``
      steps state ``S[i]`` by action ``a`` with the uniforms ``U[k, d, :]`` (``n_random`` of
      them) and writes the next state into row ``j`` of ``out``;
    * ``default_action(data, S, i) -> int64``: the default policy's action;
    * ``upper_bound(data, S, i) -> float64`` and optionally ``lower_bound(data, S, i)``
      (without it new nodes get the default policy's rollout);
    * optionally ``legal(data, S, i, a) -> bool`` (without it every action is legal);
    * optionally ``state_index(data, S, i) -> int64`` in ``[0, n_states)``: with it the rollout's
      default policy is the reference's ModeStatePolicy (a group of scenarios acts by the
      ``default_action`` of its most frequent state), without it MajorityActionPolicy (by the
      most frequent ``default_action``).

    Kernels must be module-level functions (the search imports them by name, see :func:`bind`).
    """

    data: tuple
    step: Callable
    default_action: Callable
    upper_bound: Callable
    lower_bound: Callable | None = None
    legal: Callable | None = None
    state_index: Callable | None = None
    n_states: int = 0


class StepResult(NamedTuple):
    """One generative step for a batch of K states."""

    states: np.ndarray  # (K, ...) next states
    observations: np.ndarray  # (K,) int observation codes
    rewards: np.ndarray  # (K,) float
    terminated: np.ndarray  # (K,) bool: the episode ended in the next state


class GenerativePOMDP(Protocol):
    """What the solver needs of a problem: sizes, the discount and its compiled kernels.
    ``step(states, action, u)`` (batched, numpy in and out) is what a world simulator or a
    particle filter uses; problems build it with :func:`batch_step` from the same kernel. A
    problem may also have the methods of :class:`WithLowerBound` and :class:`WithLegalActions`
    (batched counterparts of its ``lower_bound`` and ``legal`` kernels)."""

    n_actions: int
    discount: float
    n_random: int
    kernels: Kernels

    def step(self, states: np.ndarray, action: int, u: np.ndarray) -> StepResult: ...


class WithLowerBound(Protocol):
    """Optional: a lower bound per state, used at new nodes instead of the default-policy rollout."""

    def lower_bound(self, states: np.ndarray) -> np.ndarray: ...


class WithLegalActions(Protocol):
    """Optional: (K, A) bool, the actions legal in each state (default: every action)."""

    def legal_actions(self, states: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PlanStats:
    trials: int
    nodes_expanded: int
    wall_s: float
    root_lower: float
    root_upper: float
    depth_reached: int
    simulations: int = 0  # scenario steps simulated (expansions and rollouts)

    def record(self) -> dict:
        """What a decision's record (a trial log's `planner`) says of its search."""
        return {
            "effort": self.trials,
            "nodes": self.nodes_expanded,
            "search_s": self.wall_s,
            "simulations": self.simulations,
            "root_lower": self.root_lower,
            "root_upper": self.root_upper,
        }


@njit(cache=True)
def no_lower_bound(data, S, i):
    return 0.0


@njit(cache=True)
def always_legal(data, S, i, a):
    return True


@njit(cache=True)
def no_state_index(data, S, i):
    return 0


def _kernel_import(f, alias: str) -> tuple[str, str]:
    """The lines that give the generated search kernel ``f`` as ``alias``, and the source file of
    its module. The search gets its own copy of the kernel compiled with ``inline="always"``:
    a call to a separately compiled kernel with array views costs ~80 ns (reference counting
    of the views), inlined ~2 ns, and a search makes a few calls per scenario per node."""
    py = getattr(f, "py_func", None)
    mod, name = getattr(py, "__module__", None), getattr(py, "__name__", None)
    if mod is None or getattr(sys.modules.get(mod), name, None) is not f:
        raise ValueError(
            f"kernel {f!r} must be an @njit function at module level (importable by its name)"
        )
    return (
        f'from {mod} import {name} as _{alias}\n{alias} = njit(inline="always")(_{alias}.py_func)'
    ), sys.modules[mod].__file__


def discount_powers(discount: float, depth: int) -> np.ndarray:
    """gamma**0 .. gamma**depth, each the double nearest the exact power of the double gamma.

    The search's node counts are sensitive to the last bit of these (a one-ulp change in a third
    of them moves RockSample(7,8)'s node count by -28 to +4), and ``gamma ** np.arange(...)``
    leaves that bit to the CPU: NumPy computes float64 ``power`` with Intel's SVML on AVX-512
    machines and with the C library's ``pow`` elsewhere, which differ in the last bit for some
    exponents. Exact rational powers rounded once are the same on every machine."""
    g = Fraction(float(discount))
    return np.array([float(g**k) for k in range(int(depth) + 1)], dtype=np.float64)


_bound: dict = {}


def bind(kernels: Kernels):
    """The compiled search for one problem's kernels: a copy of :mod:`planner.solver.despot_search`
    with its kernel globals bound by imports, written once under the cache directory
    ($COMMPLAN_CACHE or ~/.cache/commplan-study) and imported, so numba caches it like any
    module. The copy's name hashes the template and the kernels' module sources, so editing
    either compiles a new one (numba alone would not see a kernel's change)."""
    if (kernels.state_index is None) != (kernels.n_states < 1):
        raise ValueError("a state_index kernel needs n_states >= 1, and n_states a state_index")
    fns = (
        kernels.step,
        kernels.default_action,
        kernels.upper_bound,
        kernels.lower_bound or no_lower_bound,
        kernels.legal or always_legal,
        kernels.state_index or no_state_index,
    )
    items = []  # the data's layout: a view per array
    for i, x in enumerate(kernels.data):
        if isinstance(x, np.ndarray):
            items.append(f"unowned_view(data[{i}])")
        else:
            items.append(f"data[{i}]")
    key = fns + tuple(items)
    if key in _bound:
        return _bound[key]
    bound = [
        _kernel_import(f, alias)
        for f, alias in zip(
            fns, ("step", "default_action", "upper_bound", "lower_bound", "legal", "state_index")
        )
    ]
    template = Path(despot_search.__file__).read_text()
    lines = template.splitlines()
    marker = next(ln for ln in lines if "# BIND: the problem's kernels" in ln)
    data_marker = next(ln for ln in lines if "# BIND-DATA" in ln)
    mode_marker = next(ln for ln in lines if "# BIND-MODE" in ln)
    source = (
        template.replace(marker, "\n".join(line for line, _ in bound))
        .replace(data_marker, "    return (" + "".join(f"{it}, " for it in items) + ")")
        .replace(mode_marker, f"MODE_POLICY = {kernels.state_index is not None}")
    )
    h = hashlib.sha256(source.encode())
    for src in sorted({file for _, file in bound}):
        h.update(Path(src).read_bytes())
    digest = h.hexdigest()[:16]
    cache = Path(os.environ.get("COMMPLAN_CACHE") or Path.home() / ".cache" / "commplan-study")
    path = cache / "despot" / f"despot_search_{digest}.py"
    if not path.exists() or path.read_text() != source:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        os.replace(tmp, path)  # concurrent writers write the same text
    name = f"_despot_search_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _bound[key] = module
    return module


def batch_step(kernels: Kernels, states: np.ndarray, action: int, u: np.ndarray) -> StepResult:
    """``kernels.step`` over a batch.
    ``states`` is (n,) for problems with scalar states (returned the same shape) or (n, W)."""
    s = np.asarray(states, dtype=np.int64)
    rows = np.ascontiguousarray(s.reshape(len(s), -1))
    u3 = np.ascontiguousarray(np.asarray(u, dtype=np.float64).reshape(len(s), 1, -1))
    out, obs, rew, term = bind(kernels).batch_step(kernels.data, rows, int(action), u3)
    return StepResult(out.reshape(s.shape), obs, rew, term)


def root_action(
    default_action: int,
    default_value: float,
    actions,
    lowers,
    offered,
    prefer_default: float = 0.0,
    action_margin=None,
) -> int:
    """The root's decision from its action nodes' lower bounds (the reference's
    ``OptimalAction``), with optional margins in favour of the default policy's action.
    ``offered`` is the actions legal at the root (the actions of its children once expanded)."""
    best_a, best_v = -1, -np.inf
    for a, v in zip(actions, lowers):
        if v > best_v:
            best_a, best_v = int(a), float(v)
    # the default policy's action is a candidate only where it is legal at the root
    if default_action not in offered and len(offered):
        return best_a if best_a >= 0 else int(min(offered))
    if default_value > best_v:
        return int(default_action)
    # keep the default policy's action unless the search found one better by a margin: where
    # the sampled values tie (an action whose effect lies beyond the tree), acting by the
    # default beats acting on scenario noise. Each other action is ranked by its value less
    # its margin; the default action by its value.
    if (prefer_default > 0 or action_margin is not None) and len(actions):
        margin = (
            np.asarray(action_margin, float)
            if action_margin is not None
            else np.full(int(max(actions)) + 1, prefer_default)
        )
        best_a, best_v = -1, -np.inf
        for a, lo in zip(actions, lowers):
            v = lo if a == default_action else lo - margin[a]
            if v > best_v or (v == best_v and a == default_action):
                best_a, best_v = int(a), v
    return int(best_a)


# The search's node arrays, per thread and scenario width, shared by the thread's solvers (its
# searches never overlap). A study worker makes a new solver for every trial, and a new solver's
# arrays were new memory: the first touch of their pages cost about 10 s of system time in a
# 150-step kitchen trial of 65 s on this project's VM, and growing them copied gigabytes.
_NODE_ARRAYS = threading.local()


def _node_arrays() -> dict:
    trees = getattr(_NODE_ARRAYS, "trees", None)
    if trees is None:
        trees = _NODE_ARRAYS.trees = {}
    return trees


class Despot:
    """Online DESPOT for any :class:`GenerativePOMDP`.

    ``settings`` (:class:`DespotSettings`, or its fields as keywords: ``Despot(model, K=200,
    D=20)``) gives K, the scenarios the caller should sample (``plan`` uses however many
    particles it is given), the depth D, the regularisation ``lam`` (the reference's
    ``pruning_constant``, default 0 there, 0.01 for Tag) and the target gap fraction ``xi``;
    its budget is the caller's to pass to :meth:`plan`. ``rollout_depth`` caps the
    default-policy rollout length (the reference's ``max_policy_sim_len``; rollouts also stop at
    depth D). The solver holds no random state: all randomness comes from the ``rng`` given to
    :meth:`plan`. Its node arrays are kept between decisions and shared by the solvers of a
    thread (the tree is not: every plan starts from a new root).
    """

    def __init__(
        self,
        model: GenerativePOMDP,
        settings: DespotSettings | None = None,
        *,
        rollout_depth: int = 90,
        prefer_default: float = 0.0,
        action_margin=None,
        **fields,
    ):
        settings = dataclasses.replace(settings or DespotSettings(), **fields)
        if rollout_depth < 0:
            raise ValueError("rollout_depth must be >= 0")
        self.model = model
        self.settings = settings
        self.K = int(settings.K)
        self.D = int(settings.D)
        self.lam = float(settings.lam)
        self.xi = float(settings.xi)
        self.rollout_depth = int(rollout_depth)
        self.prefer_default = float(prefer_default)  # 0: the reference's root action rule
        # per action, how much better than the default policy's action its value must be for the
        # root to pick it (None: `prefer_default` for every action)
        self.action_margin = None if action_margin is None else np.asarray(action_margin, float)
        self._gpow = discount_powers(model.discount, self.D)
        k = model.kernels
        self._has_lb = k.lower_bound is not None
        self._has_legal = k.legal is not None
        search = bind(k)
        self._run, self._root_offered = search.run, search.root_offered
        self._data = k.data
        self._tree = None

    # ------------------------------------------------------------------ public
    def plan(
        self,
        particles: np.ndarray,
        rng: np.random.Generator,
        *,
        time_s: float | None = None,
        trials: int | None = None,
        clock=time.perf_counter,
    ) -> tuple[int, PlanStats]:
        """Search from K start states; return (action, stats). Exactly one budget: ``time_s``
        seconds of ``clock`` (wall clock by default, for live use; ``time.process_time`` is the
        reference's CPU-time budget) or ``trials`` (effort; same particles + same rng state give
        the same decision on any machine)."""
        if (time_s is None) == (trials is None):
            raise ValueError("give exactly one of time_s or trials")
        t0 = time.perf_counter()
        c0 = clock()
        particles = np.asarray(particles, dtype=np.int64)
        K = particles.shape[0]
        if K == 0:
            raise ValueError("no particles")
        A, D = int(self.model.n_actions), self.D
        u = rng.random((K, D, int(self.model.n_random)))
        rows = particles.reshape(K, -1)
        W = rows.shape[1]
        tree, scratch = self._buffers(K, W, A)
        vi, vf, qi, qf, pool_sid, pool_state, counters = tree
        pool_sid[:K] = np.arange(K)
        pool_state[:K] = rows
        params = (
            u,
            self._gpow,
            K,
            D,
            self.lam,
            self.xi,
            self.rollout_depth,
            A,
            self._has_lb,
            self._has_legal,
        )
        self._run(True, self._data, tree, scratch, params, 0, 0)

        # A wall-clock budget is also enforced inside a trial (no new expansion past the
        # deadline, estimated from the expansions so far), so one deep trial cannot overrun the
        # move; an effort budget never looks at the clock, which keeps it reproducible.
        no_cap = np.iinfo(np.int64).max
        rate = None  # simulated steps per second in the latest chunk of trials
        while True:
            n = int(counters[TRIALS])
            cap = no_cap
            if trials is not None:
                target = trials
            else:
                used = clock() - c0
                # Same rule as the reference: stop if one more average trial would overrun.
                if used >= time_s or (n > 0 and used * (n + 1) / n >= time_s):
                    break
                left = time_s - used
                # run a third of the trials that fit in what is left, then look at the clock
                target = n + 1 if n == 0 else n + max(1, int(0.3 * left * n / used))
            sims0 = int(counters[SIMS])
            if trials is None and n > 0:
                # and no simulated step past the deadline, at the latest chunk's pace (a step
                # costs more as the tree deepens), or the whole search's while no chunk has
                # been long enough to time: a first trial of under a millisecond said nothing
                # of the next hundred (Tag: uncapped chunks of 110 trials took 1.6 s of 0.3)
                pace = rate if rate is not None else sims0 / max(used, 1e-6)
                cap = sims0 + max(1, int(left * pace))
            t_chunk = clock()
            why = self._run(False, self._data, tree, scratch, params, target, cap)
            dt = clock() - t_chunk
            if dt > 5e-5:  # a chunk of one trial is enough: steps cost about the same
                rate = (int(counters[SIMS]) - sims0) / dt
            if why == RUN_FULL and trials is None:
                break  # growing copies the arrays: more than a step's deadline can afford
            if why == RUN_FULL:
                tree = self._grow()
                vi, vf, qi, qf, pool_sid, pool_state, counters = tree
                continue
            if why != RUN_BUDGET or trials is not None:
                break

        q0, nq = int(vi[0, VQ]), int(vi[0, VNQ])
        qs = range(q0, q0 + nq) if q0 >= 0 else range(0)
        actions = [int(qi[q, QA]) for q in qs]
        offered = (
            set(actions)
            if q0 >= 0
            else set(
                np.flatnonzero(self._root_offered(self._data, tree, A, self._has_legal)).tolist()
            )
        )
        action = root_action(
            int(vi[0, VA]),
            float(vf[0, DV]),
            actions,
            [float(qf[q, LO]) for q in qs],
            offered,
            self.prefer_default,
            self.action_margin,
        )
        stats = PlanStats(
            trials=int(counters[TRIALS]),
            nodes_expanded=int(counters[EXPANDED]),
            wall_s=time.perf_counter() - t0,
            root_lower=float(vf[0, LO]),
            root_upper=float(vf[0, UP]),
            depth_reached=int(counters[MAXDEPTH]),
            simulations=int(counters[SIMS]),
        )
        return action, stats

    # ------------------------------------------------------------------ storage
    # Initial node arrays, in units of one trial's worst case (D * A * K rows: every action of
    # every depth expanded over all K scenarios). A 0.3 s kitchen search at K = 500, D = 90 used
    # up to 1.0 of them in belief and action nodes and 6.8 in scenario rows (`bench planner`).
    # Growing an array copies it, which took up to 2.4 s at those sizes, so the arrays start
    # large (np.empty commits pages only when touched) and a wall-clock search that fills them
    # stops rather than grow. `prefault` touches what such a search uses, ahead of time.
    NODE_TRIALS, POOL_TRIALS = 4, 16
    PREFAULT_NODE_TRIALS, PREFAULT_POOL_TRIALS = 1.5, 8

    def _buffers(self, K, W, A):
        """Node arrays for searches with K scenarios of width W (numpy's np.empty leaves
        untouched pages uncommitted, so a generous size costs little), and this solver's scratch."""
        worst = self.D * A * K
        n_nodes, n_pool = self.NODE_TRIALS * worst + K, self.POOL_TRIALS * worst + K
        trees = _node_arrays()
        tree = trees.get(W)
        if tree is not None:  # the arrays of `despot_search`'s tree
            vi, _vf, qi, _qf, _pool_sid, pool_state, _counters = tree
        if (
            tree is None
            or vi.shape[0] < n_nodes
            or qi.shape[0] < n_nodes
            or pool_state.shape[0] < n_pool
        ):
            if tree is not None:  # never smaller than what another solver of the thread grew
                n_nodes = max(n_nodes, vi.shape[0], qi.shape[0])
                n_pool = max(n_pool, pool_state.shape[0])
            tree = trees[W] = (
                np.empty((n_nodes, 6), np.int64),
                np.empty((n_nodes, 4)),
                np.empty((n_nodes, 3), np.int64),
                np.empty((n_nodes, 4)),
                np.empty(n_pool, np.int64),
                np.empty((n_pool, W), np.int64),
                np.zeros(7, np.int64),
            )
        scratch = self._tree[1] if self._tree is not None else None
        if scratch is None or scratch[0].shape[0] < K or scratch[0].shape[1] != W:
            scratch = (
                np.empty((K, W), np.int64),
                np.empty(K, np.int64),
                np.empty(K),
                np.empty(K, np.bool_),
                np.empty(K, np.int64),
                np.empty(self.D + 2, np.int64),
                np.empty(self.D + 2, np.int64),
                # the mode-state policy's count per state (kept zero between uses)
                np.zeros(max(1, self.model.kernels.n_states), np.int64),
            )
        self._tree = tree, scratch
        return self._tree

    def prefault(self, K: int, W: int) -> float:
        """Allocate the node arrays of K-scenario searches and touch as much of them as a 0.3 s
        search uses; returns the seconds it took. A page's first touch costs the search time
        (about 16 us a page on this project's 2-core VM, where the host backs memory lazily:
        decisions that reached new memory took up to 0.5 s of a 0.3 s budget), so a wall-clock
        planner pays it before the first step instead."""
        t0 = time.perf_counter()
        A = int(self.model.n_actions)
        tree, _ = self._buffers(K, W, A)
        worst = self.D * A * K
        nodes, pool = int(self.PREFAULT_NODE_TRIALS * worst), int(self.PREFAULT_POOL_TRIALS * worst)
        for a, n in zip(tree[:6], (nodes, nodes, nodes, nodes, pool, pool)):
            a[:n] = 0
        return time.perf_counter() - t0

    def _grow(self):
        """Double the arrays that might not hold one more trial (belief nodes, action nodes or
        scenario rows: the search's test), keeping the tree built so far."""
        (vi, vf, qi, qf, pool_sid, pool_state, counters), scratch = self._tree
        worst = self.D * int(self.model.n_actions) * int(scratch[0].shape[0])

        def bigger(a, used, need):
            if used + need <= a.shape[0]:
                return a
            out = np.empty((max(2 * a.shape[0], used + need),) + a.shape[1:], a.dtype)
            out[:used] = a[:used]
            return out

        nv, nq, npool = int(counters[NV]), int(counters[NQ]), int(counters[NP])
        n_q = self.D * int(self.model.n_actions)
        tree = (
            bigger(vi, nv, worst),
            bigger(vf, nv, worst),
            bigger(qi, nq, n_q),
            bigger(qf, nq, n_q),
            bigger(pool_sid, npool, worst),
            bigger(pool_state, npool, worst),
            counters,
        )
        self._tree = tree, scratch
        _node_arrays()[pool_state.shape[1]] = tree
        return tree
