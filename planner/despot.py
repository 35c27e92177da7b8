"""Generic online DESPOT (Somani, Ye, Hsu, Lee, NIPS 2013; Ye et al., JAIR 2017).

A problem is a small generative interface (:class:`GenerativePOMDP`); :class:`Despot` turns one
into a decision for a set of K sampled start states. Belief tracking is the caller's business:
this module never updates a belief and knows nothing about any particular domain.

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

Speed: a trial touches a handful of nodes; the expensive part is expanding a node (one
``model.step`` per legal action over all scenarios at that node) and bounding its new
children. Both are numpy-batched: all children of one expansion, across every action and
observation, get their bounds from one ``upper_bound`` call and one (grouped) rollout.
There is no Python loop over scenarios anywhere.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

__all__ = ["GenerativePOMDP", "WithLowerBound", "WithLegalActions", "StepResult", "Despot",
           "PlanStats"]


@functools.lru_cache(maxsize=None)   # compile once per process, not per solver
def _numba_kernels():
    """Fused versions of the rollout's per-step bookkeeping (group majority vote and the
    split of groups by observation): one compiled call instead of ~10 small numpy calls.
    Compiled on first use. Results are identical to the numpy path (same group numbering)."""
    from numba import njit

    @njit(cache=False)
    def majority(group, acts, n_groups, n_actions):
        counts = np.zeros((n_groups, n_actions), np.int64)
        for i in range(group.shape[0]):
            counts[group[i], acts[i]] += 1
        out = np.empty(n_groups, np.int64)
        for g in range(n_groups):
            best = 0
            for a in range(1, n_actions):
                if counts[g, a] > counts[g, best]:
                    best = a
            out[g] = best
        return out

    @njit(cache=False)
    def split(group, obs, n_groups):
        # Same numbering as the numpy path: new ids in (group, obs) order.
        omin, omax = obs.min(), obs.max()
        span = omax - omin + 1
        mark = np.zeros(n_groups * span, np.int64)
        for i in range(group.shape[0]):
            mark[group[i] * span + obs[i] - omin] = 1
        rank = 0
        for j in range(mark.shape[0]):
            if mark[j]:
                mark[j] = rank
                rank += 1
        out = np.empty(group.shape[0], np.int64)
        for i in range(group.shape[0]):
            out[i] = mark[group[i] * span + obs[i] - omin]
        return out, rank

    # Compile now (a few hundred ms to 2 s), not inside the first timed plan() call.
    g = np.zeros(3, np.int64)
    majority(g, g, 1, 2)
    split(g, g, 1)
    return majority, split


class StepResult(NamedTuple):
    """One generative step for a batch of K states."""

    states: np.ndarray        # (K, ...) next states
    observations: np.ndarray  # (K,) int observation codes
    rewards: np.ndarray       # (K,) float
    terminated: np.ndarray    # (K,) bool: the episode ended in the next state


@runtime_checkable
class GenerativePOMDP(Protocol):
    """What the solver needs of a problem. A problem may also have the methods of
    :class:`WithLowerBound` and :class:`WithLegalActions`."""

    n_actions: int
    discount: float
    n_random: int

    def step(self, states: np.ndarray, action: int, u: np.ndarray) -> StepResult: ...

    def default_action(self, states: np.ndarray) -> np.ndarray: ...

    def upper_bound(self, states: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class WithLowerBound(Protocol):
    """Optional: a lower bound per state, used at new nodes instead of the default-policy rollout."""

    def lower_bound(self, states: np.ndarray) -> np.ndarray: ...


@runtime_checkable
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


class _VNode:
    """Belief node: the scenarios (ids + current states) that share one action-observation
    history. Bounds are discounted to the root and weighted by 1/K."""

    # No parent pointers: a trial carries its path instead, so the tree has no reference
    # cycles and is freed by refcounting. (With cycles, CPython's full GC scans of large trees
    # took up to ~0.8 s and broke the per-move time budget.)
    __slots__ = ("depth", "sids", "states", "weight", "lower", "upper", "uub",
                 "default_value", "default_action", "children")

    def __init__(self, depth, sids, states, weight):
        self.depth = depth
        self.sids = sids
        self.states = states
        self.weight = weight          # fraction of the K scenarios at this node
        self.children = None          # list of _QNode once expanded
        self.lower = self.upper = self.uub = self.default_value = 0.0
        self.default_action = 0


class _QNode:
    __slots__ = ("action", "step_reward", "lower", "upper", "uub", "children")

    def __init__(self, action):
        self.action = action
        self.children: list[_VNode] = []
        self.step_reward = self.lower = self.upper = self.uub = 0.0


class Despot:
    """Online DESPOT for any :class:`GenerativePOMDP`.

    ``n_scenarios`` is the K the caller should sample (``plan`` uses however many particles it
    is given); ``depth`` is D; ``lam`` the regularisation constant (the reference's
    ``pruning_constant``, default 0 there, 0.01 for Tag); ``xi`` the target gap fraction;
    ``rollout_depth`` caps the default-policy rollout length (the reference's
    ``max_policy_sim_len``; rollouts also stop at depth D). ``numba`` (default: if installed)
    fuses the rollout's group bookkeeping into compiled kernels - same results, ~1.8x faster
    rollouts on Tag; the model's own ``step`` stays numpy. The solver holds no random state:
    all randomness comes from the ``rng`` given to :meth:`plan`.
    """

    def __init__(self, model: GenerativePOMDP, n_scenarios: int = 500, depth: int = 90,
                 lam: float = 0.0, xi: float = 0.95, rollout_depth: int = 90,
                 numba: bool | None = None, prefer_default: float = 0.0,
                 action_margin=None):
        if depth < 1 or n_scenarios < 1 or rollout_depth < 0:
            raise ValueError("depth and n_scenarios must be >= 1, rollout_depth >= 0")
        self.model = model
        self.n_scenarios = int(n_scenarios)
        self.depth = int(depth)
        self.lam = float(lam)
        self.xi = float(xi)
        self.rollout_depth = int(rollout_depth)
        self.prefer_default = float(prefer_default)  # 0: the reference's root action rule
        # per action, how much better than the default policy's action its value must be for the
        # root to pick it (None: `prefer_default` for every action)
        self.action_margin = None if action_margin is None else np.asarray(action_margin, float)
        self._gamma = float(model.discount)
        self._gpow = self._gamma ** np.arange(self.depth + 1)
        self._has_lb = callable(getattr(model, "lower_bound", None))
        self._has_legal = callable(getattr(model, "legal_actions", None))
        if numba is None:   # default: use the compiled kernels when numba is installed
            try:
                import numba as _  # noqa: F401
                numba = True
            except ImportError:
                numba = False
        self._nb = _numba_kernels() if numba else None

    # ------------------------------------------------------------------ public
    def plan(self, particles: np.ndarray, rng: np.random.Generator, *,
             time_s: float | None = None, trials: int | None = None) -> tuple[int, PlanStats]:
        """Search from K start states; return (action, stats). Exactly one budget: ``time_s``
        (wall clock, live use) or ``trials`` (effort; same particles + same rng state give the
        same decision on any machine)."""
        if (time_s is None) == (trials is None):
            raise ValueError("give exactly one of time_s or trials")
        t0 = time.perf_counter()
        particles = np.asarray(particles)
        K = particles.shape[0]
        if K == 0:
            raise ValueError("no particles")
        self._K = K
        self._u = rng.random((K, self.depth, int(self.model.n_random)))
        self._expanded = 0
        root = _VNode(0, np.arange(K), particles, 1.0)
        self._init_bounds([root], particles, np.zeros(K, dtype=np.int64), np.arange(K), 0)

        n_trials = 0
        max_depth = 0
        # A wall-clock budget is also enforced inside a trial (no new expansion past the
        # deadline), so one deep trial cannot overrun the move; an effort budget never looks
        # at the clock, which keeps it reproducible.
        deadline = t0 + time_s if time_s is not None else np.inf
        while root.upper - root.lower > 1e-6:
            if trials is not None:
                if n_trials >= trials:
                    break
            else:
                used = time.perf_counter() - t0
                # Same rule as the reference: stop if one more average trial would overrun.
                if n_trials > 0 and used * (n_trials + 1) / n_trials >= time_s:
                    break
                if used >= time_s:
                    break
            vpath, qpath = self._trial(root, deadline)
            max_depth = max(max_depth, vpath[-1].depth)
            self._backup(vpath, qpath, len(vpath) - 1)
            n_trials += 1

        action = self._optimal_action(root)
        stats = PlanStats(trials=n_trials, nodes_expanded=self._expanded,
                          wall_s=time.perf_counter() - t0, root_lower=float(root.lower),
                          root_upper=float(root.upper), depth_reached=int(max_depth))
        self._u = None  # the tree is not reused between decisions; free the streams
        return action, stats

    # ------------------------------------------------------------------ search
    def _trial(self, root: _VNode, deadline: float = np.inf):
        """One trial; returns its path (belief nodes, and the action nodes between them) for
        the backup. Stopping early (deadline) is safe: backing up a partial path still only
        tightens valid bounds."""
        cur = root
        D = self.depth
        vpath, qpath = [root], []
        while True:
            if self.lam > 0:
                self._exploit_blockers(vpath, qpath)
            if cur.upper - cur.lower <= 0:
                break
            if cur.children is None:
                if cur is not root and time.perf_counter() >= deadline:
                    break
                self._expand(cur)
            if not cur.children:     # no legal action anywhere: nothing to search
                break
            qstar = max(cur.children, key=lambda q: q.upper)  # first max, as the reference
            nxt = None
            weu_star = -np.inf
            root_gap = root.upper - root.lower
            for v in qstar.children:
                weu = (v.upper - v.lower) - self.xi * v.weight * root_gap
                if weu >= weu_star:
                    weu_star, nxt = weu, v
            if nxt is None:          # every scenario terminated under qstar
                break
            cur = nxt
            qpath.append(qstar)
            vpath.append(cur)
            if not (cur.depth < D and
                    (cur.upper - cur.lower) - self.xi * cur.weight * root_gap > 0):
                break
        return vpath, qpath

    def _legal(self, states: np.ndarray) -> np.ndarray:
        A = self.model.n_actions
        if not self._has_legal:
            return np.arange(A)
        mask = np.asarray(self.model.legal_actions(states), dtype=bool)
        # An action is offered at a node only if it is legal in every scenario there (the
        # model's step is undefined otherwise); models whose legality depends only on
        # observable state make this the same as "legal here".
        ok = mask.all(axis=0)
        if not ok.any():
            ok = mask.any(axis=0)
        return np.flatnonzero(ok)

    def _expand(self, v: _VNode) -> None:
        """Create a Q-node per legal action and a belief node per observation under it."""
        self._expanded += 1
        d = v.depth
        K = self._K
        u_d = self._u[v.sids, d]
        disc_d = self._gpow[d]
        v.children = []
        new_nodes: list[_VNode] = []
        parts_states, parts_sids = [], []
        for a in self._legal(v.states):
            q = _QNode(int(a))
            v.children.append(q)
            ns, obs, r, term = self.model.step(v.states, int(a), u_d)
            q.step_reward = disc_d * float(np.sum(r)) / K - self.lam
            keep = ~np.asarray(term, dtype=bool)
            if not keep.any():
                continue
            ns, obs, sids = ns[keep], np.asarray(obs)[keep], v.sids[keep]
            # Partition by observation: stable sort so scenario order inside a child is fixed.
            order = np.argsort(obs, kind="stable")
            obs_sorted = obs[order]
            cuts = np.flatnonzero(obs_sorted[1:] != obs_sorted[:-1]) + 1
            ns, sids = ns[order], sids[order]
            bounds = np.concatenate(([0], cuts, [len(order)]))
            for j in range(len(bounds) - 1):
                lo, hi = bounds[j], bounds[j + 1]
                child = _VNode(d + 1, sids[lo:hi], ns[lo:hi], (hi - lo) / K)
                q.children.append(child)
                new_nodes.append(child)
            parts_states.append(ns)
            parts_sids.append(sids)
        if new_nodes:
            states = np.concatenate(parts_states, axis=0)
            sids = np.concatenate(parts_sids)
            sizes = np.fromiter((len(c.sids) for c in new_nodes), dtype=np.int64,
                                count=len(new_nodes))
            origin = np.repeat(np.arange(len(new_nodes)), sizes)
            self._init_bounds(new_nodes, states, origin, sids, d + 1)
        for q in v.children:
            q.lower = q.step_reward + sum(c.lower for c in q.children)
            q.upper = q.step_reward + sum(c.upper for c in q.children)
            q.uub = q.step_reward + self.lam + sum(c.uub for c in q.children)

    def _init_bounds(self, nodes: list[_VNode], states: np.ndarray, origin: np.ndarray,
                     sids: np.ndarray, depth: int) -> None:
        """Bounds of new belief nodes at one depth, batched: ``origin[i]`` is the node of row i."""
        n = len(nodes)
        scale = self._gpow[depth] / self._K
        ub = np.bincount(origin, weights=np.asarray(self.model.upper_bound(states), float),
                         minlength=n) * scale
        if self._has_lb:
            lb = np.bincount(origin, weights=np.asarray(self.model.lower_bound(states), float),
                             minlength=n) * scale
            first = self._group_majority(self.model.default_action(states), origin, n)
        else:
            lbsum, first = self._rollout(states, sids, origin, n, depth)
            lb = lbsum * scale
        closed = depth >= self.depth - 1
        for i, node in enumerate(nodes):
            node.default_value = node.lower = float(lb[i])
            node.default_action = int(first[i])
            node.uub = float(ub[i])
            node.upper = float(ub[i]) - self.lam
            # As the reference: no search below the last level, and a bound pair that crossed
            # (inadmissible heuristic or the -lam charge) is closed at the lower bound.
            if closed or node.upper < node.lower:
                node.upper = node.lower

    def _group_majority(self, actions, group, n_groups) -> np.ndarray:
        """Most frequent action per group (ties -> lowest action id: deterministic)."""
        A = self.model.n_actions
        acts = np.asarray(actions, dtype=np.int64)
        if self._nb is not None:
            return self._nb[0](np.ascontiguousarray(group, dtype=np.int64), acts, n_groups, A)
        counts = np.bincount(group * A + acts, minlength=n_groups * A).reshape(n_groups, A)
        return counts.argmax(axis=1)

    def _rollout(self, states, sids, origin, n_origin, d0):
        """Default-policy value of many new nodes at once (sum over each node's scenarios,
        discounted to depth d0).

        The policy is history-based, like the reference's DefaultPolicy: the scenarios that
        share a rollout history act together, taking the majority of the model's per-state
        ``default_action`` (the reference's MajorityActionPolicy), and split by observation
        after each step. A per-scenario rollout would let each scenario act on its own hidden
        state - not a policy the robot could execute, so not a valid lower bound. Groups
        start as the nodes (``origin``) and only split, so nodes never mix.
        """
        model = self.model
        value = np.zeros(n_origin)
        end = min(self.depth, d0 + self.rollout_depth)
        group = origin
        n_groups = n_origin
        first = np.zeros(n_origin, dtype=np.int64)
        if end <= d0:
            first = self._group_majority(model.default_action(states), origin, n_origin)
            return value, first
        disc = 1.0
        for t in range(d0, end):
            choice = self._group_majority(model.default_action(states), group, n_groups)
            if t == d0:
                first = choice  # groups == origins at the first step
            act = choice[group]
            u_t = self._u[sids, t]
            # Actions actually taken (groups emptied by termination may linger with an id).
            present = np.flatnonzero(np.bincount(act, minlength=model.n_actions))
            if len(present) == 1:
                ns, obs, r, term = model.step(states, int(present[0]), u_t)
                obs = np.asarray(obs)
                r = np.asarray(r, dtype=float)
                term = np.asarray(term, dtype=bool)
            else:
                # One step call per distinct action (at most n_actions), never per scenario.
                ns = np.empty_like(states)
                obs = np.empty(len(sids), dtype=np.int64)
                r = np.empty(len(sids))
                term = np.empty(len(sids), dtype=bool)
                for a in present:
                    idx = np.flatnonzero(act == a)
                    ns_a, obs_a, r_a, term_a = model.step(states[idx], int(a), u_t[idx])
                    ns[idx], obs[idx], r[idx], term[idx] = ns_a, obs_a, r_a, term_a
            value += disc * np.bincount(origin, weights=r, minlength=n_origin)
            disc *= self._gamma
            if t + 1 >= end:
                break
            if term.any():
                alive = ~term
                if not alive.any():
                    break
                ns, obs, sids, origin, group = (ns[alive], obs[alive], sids[alive],
                                                origin[alive], group[alive])
            states = ns
            # Split each group by its new observation.
            omin = int(obs.min())
            span = int(obs.max()) - omin + 1
            if span == 1:
                pass                        # nothing splits: keep the groups as they are
            elif self._nb is not None and n_groups * span <= 1 << 22:
                group, n_groups = self._nb[1](group, obs.astype(np.int64), n_groups)
                continue
            elif n_groups * span <= 65536:
                # Small key space: a dense mark-and-rank is cheaper than hashing/sorting.
                key = group * span + (obs - omin)
                mark = np.zeros(n_groups * span, dtype=np.int64)
                mark[key] = 1
                group = np.cumsum(mark)[key] - 1
            elif n_groups * span < 2 ** 62:
                _, group = np.unique(group * span + (obs - omin), return_inverse=True)
            else:
                _, group = np.unique(np.stack([group, obs], axis=1), axis=0,
                                     return_inverse=True)
            group = group.reshape(-1)
            n_groups = int(group.max()) + 1
        return value, first

    # ------------------------------------------------------------------ backup
    @staticmethod
    def _update_v(v: _VNode) -> None:
        if v.children is None:
            return
        lower = upper = v.default_value
        uub = -np.inf
        for q in v.children:
            if q.lower > lower:
                lower = q.lower
            if q.upper > upper:
                upper = q.upper
            if q.uub > uub:
                uub = q.uub
        # Bounds only tighten: this is what makes the search anytime.
        if lower > v.lower:
            v.lower = lower
        if upper < v.upper:
            v.upper = upper
        if uub < v.uub:
            v.uub = uub

    def _update_q(self, q: _QNode) -> None:
        lower = upper = q.step_reward
        uub = q.step_reward + self.lam
        for c in q.children:
            lower += c.lower
            upper += c.upper
            uub += c.uub
        if lower > q.lower:
            q.lower = lower
        if upper < q.upper:
            q.upper = upper
        if uub < q.uub:
            q.uub = uub

    def _backup(self, vpath, qpath, i: int) -> None:
        """Update bounds from ``vpath[i]`` up to the root."""
        for j in range(i, -1, -1):
            self._update_v(vpath[j])
            if j > 0:
                self._update_q(qpath[j - 1])

    # ------------------------------------------------------------------ regularisation
    def _find_blocker(self, vpath, i: int):
        count = 1
        for j in range(i, -1, -1):
            v = vpath[j]
            if v.uub - count * self.lam <= v.default_value:
                return j
            count += 1
        return None

    def _exploit_blockers(self, vpath, qpath) -> None:
        """Reference ``ExploitBlockers``: where the subtree cannot beat the default policy by
        more than its size penalty, collapse it to the default policy's value."""
        i = len(vpath) - 1
        while i >= 0:
            j = self._find_blocker(vpath, i)
            if j is None:
                return
            nodes = [vpath[i]] if (i == 0 or j == i) else qpath[i - 1].children
            for n in nodes:
                n.lower = n.upper = n.uub = n.default_value
            self._backup(vpath, qpath, i)
            i -= 1

    def _optimal_action(self, root: _VNode) -> int:
        best_a, best_v = -1, -np.inf
        for q in root.children or ():
            if q.lower > best_v:
                best_a, best_v = q.action, q.lower
        # the default policy's action is a candidate only where it is legal at the root
        legal = ({q.action for q in root.children} if root.children is not None
                 else set(self._legal(root.states).tolist()))
        if root.default_action not in legal:
            return int(best_a) if best_a >= 0 else int(min(legal))
        if root.default_value > best_v:
            return int(root.default_action)
        # keep the default policy's action unless the search found one better by a margin: where
        # the sampled values tie (an action whose effect lies beyond the tree), acting by the
        # default beats acting on scenario noise. Each other action is ranked by its value less
        # its margin; the default action by its value.
        if (self.prefer_default > 0 or self.action_margin is not None) and root.children:
            margin = (self.action_margin if self.action_margin is not None
                      else np.full(max(q.action for q in root.children) + 1, self.prefer_default))
            best_a, best_v = -1, -np.inf
            for q in root.children:
                v = q.lower if q.action == root.default_action else q.lower - margin[q.action]
                if v > best_v or (v == best_v and q.action == root.default_action):
                    best_a, best_v = q.action, v
        return int(best_a)
