"""Fast tests of planner.solver.despot: exactness on tiny trees, bounds, anytime, determinism, terminal
and legality handling, and Tiger decisions against the exact optimum."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from numba import njit

from planner.solver import despot
from planner.solver.despot import Despot, Kernels, PlanStats, batch_step, root_action
from planner.problems import tiger
from planner.problems.rocksample import RockSample
from planner.problems.tag import Tag
from planner.problems.tiger import LISTEN, OPEN_LEFT, OPEN_RIGHT, Tiger, optimal_values


def _tiger_particles(p_right: float, k: int, seed: int) -> np.ndarray:
    return (np.random.default_rng(seed).random(k) < p_right).astype(np.int64)


# --------------------------------------------------------------------------- brute force
def _despot_value(model, solver: Despot, particles, u) -> float:
    """Optimal regularised (lam = 0) value of the full DESPOT over the given scenarios and
    streams, by exhaustive recursion with a per-scenario loop: the independent reference the
    vectorised solver must agree with. Leaf/default values follow the solver's definition:
    the model's lower bound if it has one, else the constant default action's rollout."""
    K, D, g = len(particles), solver.D, model.discount
    k = model.kernels
    has_lb = k.lower_bound is not None

    def default_value(states, sids, d):
        if has_lb:
            return g**d * sum(k.lower_bound(k.data, np.array([[s]]), 0) for s in states) / K
        total = 0.0
        for s, sid in zip(states, sids):  # Tiger's default (listen) is state-independent
            st = np.array([s])
            disc = 1.0
            for t in range(d, min(D, d + solver.rollout_depth)):
                a = int(k.default_action(k.data, st.reshape(1, 1), 0))
                st, _, r, term = model.step(st, a, u[[sid], t])
                total += g**d * disc * float(r[0])
                disc *= g
                if term[0]:
                    break
        return total / K

    def value(states, sids, d):
        lb = default_value(states, sids, d)
        if d >= D - 1:
            return lb
        best = lb
        for a in range(model.n_actions):
            q = 0.0
            children: dict[int, list[int]] = {}
            nxt = []
            for i, (s, k) in enumerate(zip(states, sids)):
                ns, o, r, term = model.step(np.array([s]), a, u[[k], d])
                q += g**d * float(r[0]) / K
                nxt.append(ns[0])
                if not term[0]:
                    children.setdefault(int(o[0]), []).append(i)
            for idx in children.values():
                q += value(np.array([nxt[i] for i in idx]), sids[idx], d + 1)
            best = max(best, q)
        return best

    return value(np.asarray(particles), np.arange(K), 0)


@pytest.mark.parametrize("analytic_lb", [True, False])
def test_bounds_bracket_and_converge_to_exact_despot_value(analytic_lb):
    model = Tiger(analytic_lower_bound=analytic_lb)
    solver = Despot(model, K=12, D=4, lam=0.0, xi=0.95, rollout_depth=3)
    particles = _tiger_particles(0.5, 12, seed=3)
    u = np.random.default_rng(7).random((12, 4, model.n_random))
    exact = _despot_value(model, solver, particles, u)

    _, first = solver.plan(particles, np.random.default_rng(7), trials=1)
    assert first.root_lower <= exact + 1e-9 <= first.root_upper + 2e-9
    _, full = solver.plan(particles, np.random.default_rng(7), trials=100_000)
    # Search stops only when the root gap closes; both bounds then equal the exact value.
    assert full.root_upper - full.root_lower <= 1e-6
    assert full.root_lower == pytest.approx(exact, abs=1e-9)


def test_upper_at_least_lower_at_root_on_benchmarks():
    rng = np.random.default_rng(0)
    for model, budget in [(RockSample(), 30), (Tag(), 3)]:
        particles = model.initial_belief()[0].sample(200, rng)
        _, st = Despot(model, K=200).plan(particles, np.random.default_rng(1), trials=budget)
        assert st.root_upper >= st.root_lower
        assert st.trials == budget and st.nodes_expanded >= 1


@pytest.mark.parametrize("lam", [0.0, 0.01])
def test_anytime_more_trials_never_worsen_root_bounds(lam):
    model = RockSample()
    particles = model.initial_belief()[0].sample(300, np.random.default_rng(5))
    solver = Despot(model, K=300, lam=lam)
    lowers, uppers = [], []
    for n in [1, 2, 4, 8, 16, 32, 64]:
        _, st = solver.plan(particles, np.random.default_rng(11), trials=n)
        lowers.append(st.root_lower)
        uppers.append(st.root_upper)
    assert all(b >= a - 1e-12 for a, b in zip(lowers, lowers[1:])), lowers
    assert all(b <= a + 1e-12 for a, b in zip(uppers, uppers[1:])), uppers
    assert lowers[-1] > lowers[0]  # the search does improve the lower bound here


def test_effort_budget_is_deterministic():
    model = Tag()
    belief, updater = model.initial_belief()
    belief = updater.update(belief, 0, 20)
    particles = belief.sample(500, np.random.default_rng(2))
    solver = Despot(model, lam=0.01)
    a1, s1 = solver.plan(particles, np.random.default_rng(42), trials=6)
    a2, s2 = Despot(model, lam=0.01).plan(particles.copy(), np.random.default_rng(42), trials=6)
    assert a1 == a2
    assert (s1.trials, s1.nodes_expanded, s1.depth_reached) == (
        s2.trials,
        s2.nodes_expanded,
        s2.depth_reached,
    )
    assert s1.root_lower == s2.root_lower and s1.root_upper == s2.root_upper
    assert s1.trials == 6


@njit(cache=True)
def _stop_or_wait_step(data, S, i, a, U, k, d, out, j):
    out[j, 0] = S[i, 0]
    if a == 0:
        return 0, 1.0, True
    if a == 2:  # _IllegalBest's action: pays 50 - if it were ever stepped
        return 0, 50.0, False
    return 0, 0.0, False


@njit(cache=True)
def _wait(data, S, i):
    return 1  # waiting: value 0


@njit(cache=True)
def _loose_bound(data, S, i):
    return 100.0


@njit(cache=True)
def _never_action_2(data, S, i, a):
    return a != 2


class _StopOrWait:
    """Action 0 stops (+1, terminal); action 1 waits (0, stay). Optimal value 1. The upper
    bound is loose (100): only terminal handling (zero future value) closes the gap."""

    n_actions, discount, n_random = 2, 0.9, 1
    kernels = Kernels((0,), _stop_or_wait_step, _wait, _loose_bound)

    def step(self, states, action, u):
        return batch_step(self.kernels, states, action, u)


def test_terminal_states_have_zero_future_value():
    solver = Despot(_StopOrWait(), K=10, D=5)
    action, st = solver.plan(np.zeros(10, np.int64), np.random.default_rng(0), trials=1000)
    assert action == 0
    assert st.root_lower == pytest.approx(1.0)
    assert st.root_upper == pytest.approx(1.0)  # gap closed: no value after termination


class _IllegalBest(_StopOrWait):
    """As _StopOrWait plus action 2 paying 50 - but action 2 is never legal."""

    n_actions = 3
    kernels = Kernels((0,), _stop_or_wait_step, _wait, _loose_bound, legal=_never_action_2)


def test_illegal_actions_are_never_searched_or_chosen():
    action, _ = Despot(_IllegalBest(), K=5, D=4).plan(
        np.zeros(5, np.int64), np.random.default_rng(0), trials=200
    )
    assert action == 0


def test_budget_validation_and_stats_type():
    solver = Despot(Tiger(), K=10, D=5)
    p = np.zeros(10, np.int64)
    with pytest.raises(ValueError):
        solver.plan(p, np.random.default_rng(0))
    with pytest.raises(ValueError):
        solver.plan(p, np.random.default_rng(0), time_s=0.1, trials=3)
    _, st = solver.plan(p, np.random.default_rng(0), time_s=0.05)
    assert isinstance(st, PlanStats) and st.wall_s < 0.5


@pytest.mark.parametrize(
    "p_right,expected",
    [(0.5, LISTEN), (0.75, LISTEN), (0.25, LISTEN), (0.995, OPEN_LEFT), (0.005, OPEN_RIGHT)],
)
def test_tiger_root_action_matches_exact_optimal_policy(p_right, expected):
    grid, _, Q = optimal_values()
    # The expected action is the exact optimum, by a clear margin (so sampling 500 particles
    # cannot flip it).
    q = Q[int(round(p_right * (len(grid) - 1)))]
    assert q.argmax() == expected and np.sort(q)[-1] - np.sort(q)[-2] > 1.0
    model = Tiger()
    particles = _tiger_particles(p_right, 500, seed=int(p_right * 1000))
    action, _ = Despot(model, K=500, D=90).plan(particles, np.random.default_rng(0), trials=300)
    assert action == expected


@njit(cache=True)
def _wide_step(data, S, i, a, U, k, d, out, j):
    o, r, term = tiger._step(data, S, i, a, U, k, d, out, j)  # reads and writes column 0
    out[j, 1], out[j, 2] = S[i, 1], S[i, 2]
    return o, r, term


@njit(cache=True)
def _wide_listen(data, S, i):
    return tiger._listen(data, S, i)


@njit(cache=True)
def _wide_upper(data, S, i):
    return tiger._upper_bound(data, S, i)


@njit(cache=True)
def _wide_lower(data, S, i):
    return tiger._lower_bound(data, S, i)


class _WideTiger(Tiger):
    """Tiger with (K, 3) int64 states [tiger, 7, scenario tag]: trailing state axes must pass
    through the solver untouched (the kitchen model's states are (K, 3))."""

    def __init__(self):
        super().__init__()
        self.kernels = Kernels(
            self.kernels.data, _wide_step, _wide_listen, _wide_upper, _wide_lower
        )


def test_states_with_trailing_axes_give_the_same_search():
    flat = _tiger_particles(0.6, 200, seed=9)
    wide = np.stack([flat, np.full(200, 7), np.arange(200)], axis=1).astype(np.int64)
    a1, s1 = Despot(Tiger(), K=200, D=20).plan(flat, np.random.default_rng(4), trials=40)
    a2, s2 = Despot(_WideTiger(), K=200, D=20).plan(wide, np.random.default_rng(4), trials=40)
    assert a1 == a2
    assert (s1.root_lower, s1.root_upper, s1.nodes_expanded) == (
        s2.root_lower,
        s2.root_upper,
        s2.nodes_expanded,
    )


def test_rocksample_particle_belief_matches_exact_before_resampling():
    model = RockSample()
    exact, exact_updater = model.initial_belief()
    particle, particle_updater = model.initial_belief("particle", np.random.default_rng(0))
    assert particle.n_particles == 4096  # 256 split to >= 2500, as the reference
    for a, z in [(5, 1), (1, 2)]:  # one check (ESS stays above half), a move
        exact = exact_updater.update(exact, a, z)
        particle = particle_updater.update(particle, a, z)
    p = np.bincount(particle.states, weights=particle.weights, minlength=model.n_states)
    np.testing.assert_allclose(p, exact.probs, atol=1e-12)


def test_root_keeps_the_default_action_unless_another_beats_it_by_its_margin():
    """Per-action margins: an action is ranked by its value less its margin, the default by its
    value; with no margins the rule is the reference's (the best lower bound)."""
    actions, lowers = [0, 1, 2], [-10.0, -9.0, -7.0]

    def pick(prefer_default=0.0, margin=None):
        return root_action(0, -10.0, actions, lowers, set(actions), prefer_default, margin)

    assert pick() == 2
    assert pick(margin=[0.5, 0.5, 3.5]) == 1  # 2 is 3 better than the default: not by 3.5
    assert pick(margin=[0.5, 0.5, 1.0]) == 2
    assert pick(margin=[0.5, 1.5, 3.5]) == 0  # neither clears its margin
    assert pick(prefer_default=3.5) == 0


@njit(cache=True)
def _illegal_default(data, S, i):
    return 2


@njit(cache=True)
def _stop_value(data, S, i):
    return 1.0


class _IllegalDefault(_IllegalBest):
    """As _IllegalBest, but the default policy takes the illegal action 2, and the lower bound is
    the true value 1 (stopping): with the regularisation charged on every searched node, the
    default policy's value beats every searched action's."""

    kernels = Kernels(
        (0,),
        _stop_or_wait_step,
        _illegal_default,
        _loose_bound,
        lower_bound=_stop_value,
        legal=_never_action_2,
    )


@pytest.mark.parametrize("trials", [0, 50])  # 0: the root is never expanded
@pytest.mark.parametrize("prefer_default", [0.0, 0.5])
def test_root_never_returns_an_illegal_default_action(prefer_default, trials):
    solver = Despot(_IllegalDefault(), K=5, D=4, lam=0.1, prefer_default=prefer_default)
    action, _ = solver.plan(np.zeros(5, np.int64), np.random.default_rng(0), trials=trials)
    assert action == 0  # the best legal action, not the default policy's illegal one


def test_full_node_arrays_grow_under_an_effort_budget_and_stop_a_wall_clock_search(monkeypatch):
    """Growing copies the arrays (it once took 2.4 s of a 0.3 s step): an effort budget grows
    them and runs every trial it was given; a wall-clock search stops where they are full."""
    monkeypatch.setattr(Despot, "NODE_TRIALS", 1)
    monkeypatch.setattr(Despot, "POOL_TRIALS", 1)
    monkeypatch.setattr(despot, "_NODE_ARRAYS", threading.local())  # no other test's arrays
    model = RockSample()
    particles = model.initial_belief()[0].sample(50, np.random.default_rng(5))
    grown = Despot(model, K=50, D=10)
    grown.plan(particles, np.random.default_rng(1), trials=1)
    size = grown._tree[0][0].shape[0]
    _, st = grown.plan(particles, np.random.default_rng(1), trials=400)
    assert st.trials == 400 and grown._tree[0][0].shape[0] > size
    monkeypatch.setattr(despot, "_NODE_ARRAYS", threading.local())  # not the grown arrays
    timed = Despot(model, K=50, D=10)
    _, st = timed.plan(particles, np.random.default_rng(1), time_s=30.0)
    # stopped by the full arrays (the effort run shows 400 trials do not close the root's gap)
    assert timed._tree[0][0].shape[0] == size and st.wall_s < 30.0 and st.trials < 400


def test_prefault_allocates_the_searchs_arrays_and_touches_their_head():
    model = RockSample()
    solver = Despot(model, K=40, D=6)
    assert solver.prefault(40, 1) >= 0.0
    vi, *_, pool_state, _ = solver._tree[0]
    worst = 6 * model.n_actions * 40
    assert (
        vi.shape[0] >= Despot.NODE_TRIALS * worst
        and pool_state.shape[0] >= Despot.POOL_TRIALS * worst
    )
    assert not vi[: int(Despot.PREFAULT_NODE_TRIALS * worst)].any()  # written (zeros), not garbage
    particles = model.initial_belief()[0].sample(40, np.random.default_rng(5))
    before = solver._tree[0][0]
    solver.plan(particles, np.random.default_rng(1), trials=5)
    assert solver._tree[0][0] is before  # the search used the prefaulted arrays


def test_the_solvers_of_a_thread_share_node_arrays_and_decide_as_with_new_ones(monkeypatch):
    """A study worker makes a solver per trial: the next one reuses the arrays (new memory cost
    seconds of page faults a trial), and what an earlier search left in them changes nothing."""
    model = RockSample()
    particles = model.initial_belief()[0].sample(60, np.random.default_rng(5))

    def fresh_decision():
        monkeypatch.setattr(despot, "_NODE_ARRAYS", threading.local())
        return Despot(model, K=60, D=20).plan(particles, np.random.default_rng(2), trials=80)

    expected = fresh_decision()
    first = Despot(model, K=60, D=20)
    first.plan(
        model.initial_belief()[0].sample(60, np.random.default_rng(9)),
        np.random.default_rng(3),
        trials=300,
    )  # leaves another tree in the arrays
    for a in first._tree[0][:6]:
        a[first._tree[0][6][despot.NV] + 1 :] = 7  # and what is past it is garbage
    second = Despot(model, K=60, D=20)
    action, st = second.plan(particles, np.random.default_rng(2), trials=80)
    assert second._tree[0][0] is first._tree[0][0]
    assert (action, st.trials, st.nodes_expanded, st.simulations, st.root_lower, st.root_upper) == (
        expected[0],
        expected[1].trials,
        expected[1].nodes_expanded,
        expected[1].simulations,
        expected[1].root_lower,
        expected[1].root_upper,
    )
    other = []  # another thread has arrays of its own
    t = threading.Thread(
        target=lambda: other.append(Despot(model, K=60, D=20)._buffers(60, 1, model.n_actions))
    )
    t.start(), t.join()
    assert other[0][0][0] is not first._tree[0][0]


# --------------------------------------------------------------------------- default policies
def _reference_rollout(model, states, u, d, end, mode: bool) -> float:
    """The reference's DefaultPolicy::RecursiveValue over equally weighted scenarios, written
    as it reads: the group's action (ModeStatePolicy: the MDP action of the first scenario whose
    state's count exceeds every count before it; MajorityActionPolicy: the most frequent MDP
    action, lowest on ties), every scenario stepped with its own stream, the non-terminal ones
    partitioned by observation and each partition valued on at the next depth. Returns the sum
    over scenarios (weight 1)."""
    if d >= end or not states:
        return 0.0
    policy = model.kernels.data[4]
    if mode:
        counts: dict[int, int] = {}
        best, pick = 0, None
        for s, _ in states:
            counts[s] = counts.get(s, 0) + 1
            if counts[s] > best:
                best, pick = counts[s], s
        action = int(policy[pick])
    else:
        freq = np.bincount([policy[s] for s, _ in states], minlength=model.n_actions)
        action = int(np.argmax(freq))
    value, parts = 0.0, {}
    for s, k in states:
        nxt, obs, r, term = model.step(np.array([s]), action, u[k, d][None, :])
        value += float(r[0])
        if not term[0]:
            parts.setdefault(int(obs[0]), []).append((int(nxt[0]), k))
    return value + model.discount * sum(
        _reference_rollout(model, p, u, d + 1, end, mode) for p in parts.values()
    )


@pytest.mark.parametrize("policy", ["mode", "majority"])
def test_tag_rollout_is_the_references_default_policy(policy):
    """The root's lower bound (no trial run) is the default policy's rollout value over the K
    scenarios: equal to the recursive reading of the reference, for both of its policies, on
    beliefs where the two policies act differently."""
    model = Tag(default_policy=policy)
    other = Tag(default_policy="majority" if policy == "mode" else "mode")
    belief, updater = model.initial_belief()
    rng = np.random.default_rng(3)
    differ = 0
    for start in (100, 400, 700):
        _, o, _, _ = model.step(np.array([start]), 0, np.array([[0.5]]))
        obs = int(o[0])
        b = updater.update(belief, 0, obs)
        particles = b.sample(40, rng)
        solver = Despot(model, K=40, D=25, rollout_depth=25, lam=0.01)
        _, st = solver.plan(particles, np.random.default_rng(obs), trials=0)
        u = np.random.default_rng(obs).random((40, 25, model.n_random))
        ref = _reference_rollout(
            model, [(int(s), k) for k, s in enumerate(particles)], u, 0, 25, policy == "mode"
        )
        assert st.trials == 0
        assert st.root_lower == pytest.approx(ref / 40, abs=1e-9)
        _, st_other = Despot(other, K=40, D=25, rollout_depth=25, lam=0.01).plan(
            particles, np.random.default_rng(obs), trials=0
        )
        differ += st_other.root_lower != st.root_lower
    assert differ >= 1  # the two policies are told apart by these beliefs


def test_state_index_needs_its_number_of_states():
    from planner.solver.despot import bind

    tag = Tag()
    with pytest.raises(ValueError, match="n_states"):
        bind(tag.kernels._replace(n_states=0))
