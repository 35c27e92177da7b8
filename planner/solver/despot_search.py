"""The compiled DESPOT search (see :mod:`planner.solver.despot` for its semantics), as a template.

The search calls the problem's kernels as the six module globals below. Numba cannot cache a
function that takes functions as arguments (nor one that calls an argument in a loop), and
compiling the search takes ~10 s, so :func:`planner.solver.despot.bind` writes a copy of this file per
problem with that line replaced by imports of the problem's kernels and imports the copy: each
problem gets its own search, compiled once per machine and cached, with its kernels inlined.
``unowned`` is bound too: it rebuilds the problem's data tuple with each array as a view that
numba does not reference-count (``unowned_view``: no meminfo). Every access to an array held in a
tuple otherwise costs an atomic increment and decrement (~8 ns per table per kernel call,
measured: RockSample's step read 4 tables, and took 69 ns per scenario against 27 without).
The views live only inside one call of the search; the problem's Kernels keep the arrays.
"""

import numpy as np
from numba import njit
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

# the one line bind() replaces (kept on one line: the formatter must not split it)
step = default_action = upper_bound = lower_bound = legal = state_index = None  # BIND: the problem's kernels  # fmt: skip
MODE_POLICY = False  # BIND-MODE: True when the problem gives `state_index` (see `_group_actions`)


@intrinsic
def unowned_view(typingctx, arr):
    """The same array without its meminfo: numba neither counts references to it nor frees it."""

    def codegen(context, builder, sig, args):
        src = context.make_array(sig.args[0])(context, builder, value=args[0])
        out = context.make_array(sig.return_type)(context, builder)
        populate_array(
            out,
            data=src.data,
            shape=src.shape,
            strides=src.strides,
            itemsize=src.itemsize,
            meminfo=None,
        )
        return out._getvalue()

    return arr(arr), codegen


@njit(inline="always")
def unowned(data):
    return data  # BIND-DATA: the data's arrays as views without reference counting


# ------------------------------------------------------------------------------------------
# Array-backed tree. Belief nodes: vi[node] = (depth, n scenarios, first pool row, default
# action, first action child or -1 while a leaf, number of action children); vf[node] = (lower,
# upper, uub, default value). Action nodes: qi = (action, first belief child, number of them);
# qf = (lower, upper, uub, step reward). A node's scenarios are the pool rows
# [start, start + n): scenario id `pool_sid` and current state `pool_state`. Children of one
# expansion are created together, so they are contiguous in every array.
VD, VN, VS, VA, VQ, VNQ = range(6)
QA, QV, QNV = range(3)
LO, UP, UUB, DV = range(4)
RW = 3  # qf column of the step reward
NV, NQ, NP, TRIALS, EXPANDED, MAXDEPTH, SIMS = range(7)  # counters (SIMS: kernel steps)
RUN_BUDGET, RUN_CLOSED, RUN_FULL, RUN_CAP = range(4)  # why a chunk of trials returned


@njit(cache=True)
def _block_sum(a, lo, n):
    """numpy's pairwise summation below its block size (128): 8 accumulators."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _pairwise_sum(a, lo, n):
    """numpy's pairwise summation (``np.sum`` of a float64 vector), so the compiled search's
    bounds are bit for bit those of the numpy solver it replaced. numpy recurses on halves cut
    at multiples of 8; this walks the same tree with a stack (numba's cache cannot reload a
    recursive function)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    s_lo = np.empty(64, np.int64)
    s_n = np.empty(64, np.int64)
    s_left = np.empty(64)
    s_stage = np.empty(64, np.int64)  # 0 fresh, 1 left half pending, 2 right half pending
    s_lo[0], s_n[0], s_stage[0] = lo, n, 0
    sp = 1
    val = 0.0
    have = False  # `val` holds a finished half's sum
    while True:
        top = sp - 1
        if have:
            if s_stage[top] == 1:
                s_left[top] = val
                s_stage[top] = 2
                have = False
                n2 = s_n[top] // 2
                n2 -= n2 % 8
                s_lo[sp], s_n[sp], s_stage[sp] = s_lo[top] + n2, s_n[top] - n2, 0
                sp += 1
            else:
                val = s_left[top] + val
                sp -= 1
                if sp == 0:
                    return val
            continue
        if s_n[top] <= 128:
            val = _block_sum(a, s_lo[top], s_n[top])
            have = True
            sp -= 1
            continue
        n2 = s_n[top] // 2
        n2 -= n2 % 8
        s_stage[top] = 1
        s_lo[sp], s_n[sp], s_stage[sp] = s_lo[top], n2, 0
        sp += 1


@njit(inline="always")
def _group_actions(
    data, S, lo, n, group, n_groups, n_actions, mode_count, choice, counts, rows_head, rows_link
):
    """The default policy's action of each group of scenarios (rows lo + i of S, i < n, in
    group[i]) into choice[g]. The policy acts on what the scenarios of a group share (their
    history), as the reference's default policies do:

    * with the problem's ``state_index`` (MODE_POLICY), the reference's ModeStatePolicy: the
      per-state ``default_action`` of the group's most frequent state, the first scenario (in
      order) whose state's count exceeds every count before it, as the reference picks it;
      ``mode_count`` (one zero per indexed state) is left zero again;
    * else its MajorityActionPolicy: the most frequent per-state ``default_action`` (ties ->
      lowest action id).
    ``counts`` (>= n_groups x n_actions), ``rows_head`` (>= n_groups) and ``rows_link`` (>= n)
    are the caller's scratch, allocated once per rollout rather than once per step."""
    if MODE_POLICY:
        # the rows of each group in scenario order: a list per group, pushed from the back
        head, link = rows_head, rows_link
        head[:n_groups] = -1
        for i in range(n - 1, -1, -1):
            link[i] = head[group[i]]
            head[group[i]] = i
        for g in range(n_groups):
            best = 0
            mode = head[g]
            i = head[g]
            while i >= 0:
                k = state_index(data, S, lo + i)
                mode_count[k] += 1
                if mode_count[k] > best:
                    best = mode_count[k]
                    mode = i
                i = link[i]
            i = head[g]
            while i >= 0:
                mode_count[state_index(data, S, lo + i)] = 0
                i = link[i]
            choice[g] = default_action(data, S, lo + mode)
    else:
        counts[:n_groups] = 0
        for i in range(n):
            counts[group[i], default_action(data, S, lo + i)] += 1
        for g in range(n_groups):
            best = 0
            for a in range(1, n_actions):
                if counts[g, a] > counts[g, best]:
                    best = a
            choice[g] = best


@njit(cache=True)
def _rollout(data, states, sids, u, d0, end, gamma, n_actions, mode_count):
    """Default-policy value of one new node (sum over its scenarios, discounted to depth d0).

    The policy is history-based, like the reference's DefaultPolicy: the scenarios that share a
    rollout history act together, by one action (`_group_actions`), and split by observation
    after each step. A per-scenario rollout would let each scenario act on its own hidden state -
    not a policy the robot could execute, so not a valid lower bound. Scenarios keep their order
    (sums are taken in it)."""
    n, W = states.shape
    cur = states.copy()
    nxt = np.empty_like(cur)
    sid = sids.copy()
    group = np.zeros(n, np.int64)
    n_groups = 1
    obs = np.empty(n, np.int64)
    choice = np.empty(n, np.int64)
    counts = np.empty((n, n_actions), np.int64)  # `_group_actions`' scratch
    rows_head = np.empty(n, np.int64)
    rows_link = np.empty(n, np.int64)
    # splitting: the new groups made from old group g form a chain head[g] -> link[...]
    head = np.empty(n, np.int64)
    link = np.empty(n, np.int64)
    new_obs = np.empty(n, np.int64)
    value = 0.0
    sims = 0
    disc = 1.0
    for t in range(d0, end):
        sims += n
        _group_actions(
            data,
            cur,
            0,
            n,
            group,
            n_groups,
            n_actions,
            mode_count,
            choice,
            counts,
            rows_head,
            rows_link,
        )
        # step, keeping the scenarios that did not terminate packed at the front of `nxt`
        step_sum = 0.0
        m = 0
        for i in range(n):
            o, r, te = step(data, cur, i, choice[group[i]], u, sid[i], t, nxt, m)
            step_sum += r
            if not te:
                sid[m], group[m], obs[m] = sid[i], group[i], o
                m += 1
        value += disc * step_sum
        disc *= gamma
        if t + 1 >= end or m == 0:
            break
        n = m
        cur, nxt = nxt, cur
        # split each group by its new observation (the numbering of groups does not matter)
        head[:n_groups] = -1
        n_new = 0
        for i in range(n):
            g = group[i]
            c = head[g]
            while c >= 0 and new_obs[c] != obs[i]:
                c = link[c]
            if c < 0:
                c = n_new
                n_new += 1
                new_obs[c] = obs[i]
                link[c] = head[g]
                head[g] = c
            group[i] = c
        n_groups = n_new
    return value, sims


@njit(cache=True)
def _init_node(
    has_lb,
    data,
    v,
    vi,
    vf,
    pool_sid,
    pool_state,
    u,
    gpow,
    K,
    D,
    lam,
    rollout_depth,
    n_actions,
    mode_count,
):
    """Bounds and default action of a new belief node; returns the steps its rollout took."""
    d, n, st = vi[v, VD], vi[v, VN], vi[v, VS]
    ub_sum = 0.0
    for i in range(st, st + n):
        ub_sum += upper_bound(data, pool_state, i)
    scale = gpow[d] / K
    first = np.empty(1, np.int64)
    _group_actions(
        data,
        pool_state,
        st,
        n,
        np.zeros(n, np.int64),
        1,
        n_actions,
        mode_count,
        first,
        np.empty((1, n_actions), np.int64),
        np.empty(1, np.int64),
        np.empty(n, np.int64),
    )
    lb_sum = 0.0
    sims = 0
    if has_lb:
        for i in range(st, st + n):
            lb_sum += lower_bound(data, pool_state, i)
    else:
        end = min(D, d + rollout_depth)
        if end > d:
            lb_sum, sims = _rollout(
                data,
                pool_state[st : st + n],
                pool_sid[st : st + n],
                u,
                d,
                end,
                gpow[1],
                n_actions,
                mode_count,
            )
    lb = lb_sum * scale
    ub = ub_sum * scale
    vf[v, DV] = lb
    vf[v, LO] = lb
    vi[v, VA] = first[0]
    vf[v, UUB] = ub
    vf[v, UP] = ub - lam
    # As the reference: no search below the last level, and a bound pair that crossed
    # (inadmissible heuristic or the -lam charge) is closed at the lower bound.
    if d >= D - 1 or vf[v, UP] < vf[v, LO]:
        vf[v, UP] = vf[v, LO]
    vi[v, VQ] = -1
    vi[v, VNQ] = 0
    return sims


@njit(cache=True)
def _offered(has_legal, data, pool_state, st, n, n_actions):
    """The actions offered at a node of pool rows [st, st + n): those legal in every scenario
    there (the model's step is undefined otherwise; models whose legality depends only on
    observable state make this the same as "legal here"), or if none is, those legal in any."""
    ok = np.ones(n_actions, np.bool_)
    if has_legal:
        anyok = np.zeros(n_actions, np.bool_)
        for a in range(n_actions):
            for i in range(st, st + n):
                if legal(data, pool_state, i, a):
                    anyok[a] = True
                else:
                    ok[a] = False
        if not ok.any():
            ok = anyok
    return ok


@njit(cache=True)
def _first_not_below(sorted_obs, n, o):
    """The first index of sorted_obs[:n] whose value is not below o (n if none): bisection."""
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_obs[mid] < o:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _expand(
    has_lb,
    has_legal,
    data,
    v,
    vi,
    vf,
    qi,
    qf,
    pool_sid,
    pool_state,
    counters,
    u,
    gpow,
    K,
    D,
    lam,
    rollout_depth,
    n_actions,
    ns,
    obs,
    rew,
    term,
    d_obs,
    mode_count,
):
    """Create an action node per legal action and a belief node per observation under it."""
    counters[EXPANDED] += 1
    d, n, st = vi[v, VD], vi[v, VN], vi[v, VS]
    W = pool_state.shape[1]
    # scratch: the distinct observations (d_obs, K entries), their counts and where each
    d_cnt = np.empty(n, np.int64)  # child's next scenario goes
    d_fill = np.empty(n, np.int64)
    ok = _offered(has_legal, data, pool_state, st, n, n_actions)
    disc_d = gpow[d]
    q0 = counters[NQ]
    vi[v, VQ] = q0
    nq = 0
    v_first = counters[NV]
    for a in range(n_actions):
        if not ok[a]:
            continue
        q = q0 + nq
        nq += 1
        qi[q, QA] = a
        for i in range(n):
            o, r, te = step(data, pool_state, st + i, a, u, pool_sid[st + i], d, ns, i)
            obs[i], rew[i], term[i] = o, r, te
        counters[SIMS] += n
        qf[q, RW] = disc_d * _pairwise_sum(rew, 0, n) / K - lam
        qi[q, QV] = counters[NV]
        qi[q, QNV] = 0
        # the surviving scenarios by observation, children in increasing observation, scenario
        # order d_obs inside a child (a counting sort over the sorted distinct observations)
        nd = 0
        for i in range(n):
            if term[i]:
                continue
            o = obs[i]
            lo = _first_not_below(d_obs, nd, o)
            if lo == nd or d_obs[lo] != o:
                for j in range(nd, lo, -1):
                    d_obs[j] = d_obs[j - 1]
                    d_cnt[j] = d_cnt[j - 1]
                d_obs[lo] = o
                d_cnt[lo] = 0
                nd += 1
            d_cnt[lo] += 1
        if nd == 0:
            continue
        p = counters[NP]
        for j in range(nd):
            child = counters[NV] + j
            vi[child, VD] = d + 1
            vi[child, VS] = p
            vi[child, VN] = d_cnt[j]
            d_fill[j] = p
            p += d_cnt[j]
        for i in range(n):
            if term[i]:
                continue
            lo = _first_not_below(d_obs, nd, obs[i])
            r = d_fill[lo]
            d_fill[lo] += 1
            pool_sid[r] = pool_sid[st + i]
            for w in range(W):
                pool_state[r, w] = ns[i, w]
        counters[NV] += nd
        qi[q, QNV] = nd
        counters[NP] = p
    counters[NQ] = q0 + nq
    vi[v, VNQ] = nq
    for c in range(v_first, counters[NV]):
        counters[SIMS] += _init_node(
            has_lb,
            data,
            c,
            vi,
            vf,
            pool_sid,
            pool_state,
            u,
            gpow,
            K,
            D,
            lam,
            rollout_depth,
            n_actions,
            mode_count,
        )
    for q in range(q0, q0 + nq):
        lo_sum = 0.0
        up_sum = 0.0
        uub_sum = 0.0
        for c in range(qi[q, QV], qi[q, QV] + qi[q, QNV]):
            lo_sum += vf[c, LO]
            up_sum += vf[c, UP]
            uub_sum += vf[c, UUB]
        qf[q, LO] = qf[q, RW] + lo_sum
        qf[q, UP] = qf[q, RW] + up_sum
        qf[q, UUB] = qf[q, RW] + lam + uub_sum


@njit(cache=True)
def _update_v(v, vi, vf, qf):
    q0 = vi[v, VQ]
    if q0 < 0:
        return
    lower = vf[v, DV]
    upper = vf[v, DV]
    uub = -np.inf
    for q in range(q0, q0 + vi[v, VNQ]):
        if qf[q, LO] > lower:
            lower = qf[q, LO]
        if qf[q, UP] > upper:
            upper = qf[q, UP]
        if qf[q, UUB] > uub:
            uub = qf[q, UUB]
    # Bounds only tighten: this is what makes the search anytime.
    if lower > vf[v, LO]:
        vf[v, LO] = lower
    if upper < vf[v, UP]:
        vf[v, UP] = upper
    if uub < vf[v, UUB]:
        vf[v, UUB] = uub


@njit(cache=True)
def _update_q(q, qi, qf, vf, lam):
    lower = qf[q, RW]
    upper = qf[q, RW]
    uub = qf[q, RW] + lam
    for c in range(qi[q, QV], qi[q, QV] + qi[q, QNV]):
        lower += vf[c, LO]
        upper += vf[c, UP]
        uub += vf[c, UUB]
    if lower > qf[q, LO]:
        qf[q, LO] = lower
    if upper < qf[q, UP]:
        qf[q, UP] = upper
    if uub < qf[q, UUB]:
        qf[q, UUB] = uub


@njit(cache=True)
def _backup(vpath, qpath, i, vi, vf, qi, qf, lam):
    """Update bounds from ``vpath[i]`` up to the root."""
    for j in range(i, -1, -1):
        _update_v(vpath[j], vi, vf, qf)
        if j > 0:
            _update_q(qpath[j - 1], qi, qf, vf, lam)


@njit(cache=True)
def _exploit_blockers(vpath, qpath, n_path, vi, vf, qi, qf, lam):
    """Reference ``ExploitBlockers``: where the subtree cannot beat the default policy by more
    than its size penalty, collapse it to the default policy's value."""
    i = n_path - 1
    while i >= 0:
        j = -1  # the reference's FindBlocker
        count = 1
        for jj in range(i, -1, -1):
            v = vpath[jj]
            if vf[v, UUB] - count * lam <= vf[v, DV]:
                j = jj
                break
            count += 1
        if j < 0:
            return
        if i == 0 or j == i:
            lo, hi = vpath[i], vpath[i] + 1
        else:
            q = qpath[i - 1]
            lo, hi = qi[q, QV], qi[q, QV] + qi[q, QNV]
        for c in range(lo, hi):
            vf[c, LO] = vf[c, DV]
            vf[c, UP] = vf[c, DV]
            vf[c, UUB] = vf[c, DV]
        _backup(vpath, qpath, i, vi, vf, qi, qf, lam)
        i -= 1


@njit(cache=True)
def _search(
    has_lb,
    has_legal,
    data,
    vi,
    vf,
    qi,
    qf,
    pool_sid,
    pool_state,
    counters,
    u,
    gpow,
    K,
    D,
    lam,
    xi,
    rollout_depth,
    n_actions,
    max_trials,
    max_sims,
    ns,
    obs,
    rew,
    term,
    d_obs,
    vpath,
    qpath,
    mode_count,
):
    """Run trials from the root (node 0) until ``max_trials`` have run, the root gap closes, the
    node arrays might not hold one more trial, or ``max_sims`` simulated steps are reached (a
    wall-clock budget: no new expansion past it; simulated steps are the search's cost, far more
    uniform than expansions, whose scenario counts vary). Returns why it stopped (RUN_*)."""
    root = 0
    worst = D * n_actions * K  # most belief nodes (and pool rows) one trial can add
    while counters[TRIALS] < max_trials:
        if vf[root, UP] - vf[root, LO] <= 1e-6:
            return RUN_CLOSED
        if (
            counters[NV] + worst > vi.shape[0]
            or counters[NP] + worst > pool_sid.shape[0]
            or counters[NQ] + D * n_actions > qi.shape[0]
        ):
            return RUN_FULL
        # one trial
        cur = root
        n_path = 1
        vpath[0] = root
        capped = False
        while True:
            if lam > 0:
                _exploit_blockers(vpath, qpath, n_path, vi, vf, qi, qf, lam)
            if vf[cur, UP] - vf[cur, LO] <= 0:
                break
            if vi[cur, VQ] < 0:
                if cur != root and counters[SIMS] >= max_sims:
                    capped = True
                    break
                _expand(
                    has_lb,
                    has_legal,
                    data,
                    cur,
                    vi,
                    vf,
                    qi,
                    qf,
                    pool_sid,
                    pool_state,
                    counters,
                    u,
                    gpow,
                    K,
                    D,
                    lam,
                    rollout_depth,
                    n_actions,
                    ns,
                    obs,
                    rew,
                    term,
                    d_obs,
                    mode_count,
                )
            nq = vi[cur, VNQ]
            if nq == 0:  # no legal action anywhere: nothing to search
                break
            q0 = vi[cur, VQ]
            qstar = q0  # first max, as the reference
            for q in range(q0 + 1, q0 + nq):
                if qf[q, UP] > qf[qstar, UP]:
                    qstar = q
            nxt = -1
            weu_star = -np.inf
            root_gap = vf[root, UP] - vf[root, LO]
            for c in range(qi[qstar, QV], qi[qstar, QV] + qi[qstar, QNV]):
                weu = (vf[c, UP] - vf[c, LO]) - xi * (vi[c, VN] / K) * root_gap
                if weu >= weu_star:
                    weu_star = weu
                    nxt = c
            if nxt < 0:  # every scenario terminated under qstar
                break
            cur = nxt
            qpath[n_path - 1] = qstar
            vpath[n_path] = cur
            n_path += 1
            if not (
                vi[cur, VD] < D
                and (vf[cur, UP] - vf[cur, LO]) - xi * (vi[cur, VN] / K) * root_gap > 0
            ):
                break
        if vi[cur, VD] > counters[MAXDEPTH]:
            counters[MAXDEPTH] = vi[cur, VD]
        # stopping early (the cap) is safe: backing up a partial path only tightens bounds
        _backup(vpath, qpath, n_path - 1, vi, vf, qi, qf, lam)
        counters[TRIALS] += 1
        if capped:
            return RUN_CAP
    return RUN_BUDGET


@njit(cache=True)
def _init_root(
    has_lb,
    data,
    vi,
    vf,
    pool_sid,
    pool_state,
    counters,
    u,
    gpow,
    K,
    D,
    lam,
    rollout_depth,
    n_actions,
    mode_count,
):
    vi[0, VD] = 0
    vi[0, VN] = K
    vi[0, VS] = 0
    counters[:] = 0
    counters[NV] = 1
    counters[NP] = K
    counters[SIMS] += _init_node(
        has_lb,
        data,
        0,
        vi,
        vf,
        pool_sid,
        pool_state,
        u,
        gpow,
        K,
        D,
        lam,
        rollout_depth,
        n_actions,
        mode_count,
    )


@njit(cache=True)
def run(init, data, tree, scratch, params, max_trials, max_sims):
    """The compiled search's one entry: with ``init`` bound the root (pool rows [0, K) hold the
    scenarios), else run trials (see ``_search``)."""
    data = unowned(data)
    vi, vf, qi, qf, pool_sid, pool_state, counters = tree
    ns, obs, rew, term, d_obs, vpath, qpath, mode_count = scratch
    u, gpow, K, D, lam, xi, rollout_depth, n_actions, has_lb, has_legal = params
    if init:
        _init_root(
            has_lb,
            data,
            vi,
            vf,
            pool_sid,
            pool_state,
            counters,
            u,
            gpow,
            K,
            D,
            lam,
            rollout_depth,
            n_actions,
            mode_count,
        )
        return RUN_BUDGET
    return _search(
        has_lb,
        has_legal,
        data,
        vi,
        vf,
        qi,
        qf,
        pool_sid,
        pool_state,
        counters,
        u,
        gpow,
        K,
        D,
        lam,
        xi,
        rollout_depth,
        n_actions,
        max_trials,
        max_sims,
        ns,
        obs,
        rew,
        term,
        d_obs,
        vpath,
        qpath,
        mode_count,
    )


@njit(cache=True)
def root_offered(data, tree, n_actions, has_legal):
    """The actions offered at the root (its action children once it is expanded)."""
    data = unowned(data)
    vi, vf, qi, qf, pool_sid, pool_state, counters = tree
    return _offered(has_legal, data, pool_state, vi[0, VS], vi[0, VN], n_actions)


@njit(cache=True)
def batch_step(data, states, action, u):
    data = unowned(data)
    n = states.shape[0]
    out = np.empty_like(states)
    obs = np.empty(n, np.int64)
    rew = np.empty(n)
    term = np.empty(n, np.bool_)
    for k in range(n):
        o, r, te = step(data, states, k, action, u, k, 0, out, k)
        obs[k], rew[k], term[k] = o, r, te
    return out, obs, rew, term
