"""Tag (Pineau, Gordon, Thrun 2003) exactly as the reference DESPOT defines it
(``examples/cpp_models/tag/src/{base/base_tag.cpp,tag/tag.cpp}``).

Floor: 5 rows x 10 columns, rows 0-2 open only in columns 5-7, rows 3-4 fully open: 29 cells,
indexed row by row. State id = robot_cell * 29 + opponent_cell (841 states). Actions 0-3 move
N/E/S/W (blocked moves stay), 4 = tag. Rewards: -1 per move, tag +10 (terminal) on the
opponent's cell, -10 elsewhere. The opponent moves away from the robot's *current* cell:
0.4 along each axis where they differ (0.2 each way when aligned), 0.2 stays; blocked moves
stay. Observation: the robot's cell, or 29 when robot and opponent share a cell.
Bounds as the reference's defaults: upper "SP" (shortest path to the opponent, as if it
stood still), lower "MODE-MDP": the rollout's scenarios that share a history act by the MDP
policy's action at their most frequent state (``Kernels.state_index``). ``default_policy=
"majority"`` gives the reference's MAJORITY-MDP instead (the most frequent MDP action).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import scipy.sparse as sp
from numba import njit

from planner.solver.despot import Kernels, batch_step, discount_powers
from planner.problems._mdp import COMPASS, value_iteration
from planner.problems.belief import ExactBelief, ExactUpdater

_MAP = ["#####...##", "#####...##", "#####...##", "..........", ".........."]
TAG = 4


# data = (next state [s, a, fifth of u], observation of a state, reward [s, a], terminal [s, a],
#         MDP policy, upper bound)
@njit(cache=True)
def _step(data, S, i, a, U, k, d, out, j):
    s = S[i, 0]
    nxt = data[0][s, a, min(int(U[k, d, 0] * 5), 4)]
    out[j, 0] = nxt
    return data[1][nxt], data[2][s, a], data[3][s, a]


@njit(cache=True)
def _mdp_action(data, S, i):
    return data[4][S[i, 0]]


@njit(cache=True)
def _shortest_path_bound(data, S, i):
    return data[5][S[i, 0]]


@njit(cache=True)
def _state_id(data, S, i):
    return S[i, 0]


class Tag:
    n_actions = 5
    n_random = 1
    tag_reward = 10.0

    def __init__(self, discount: float = 0.95, default_policy: str = "mode"):
        if default_policy not in ("mode", "majority"):
            raise ValueError(f"default_policy must be 'mode' or 'majority', not {default_policy!r}")
        self.discount = discount
        cells = [(x, y) for y, row in enumerate(_MAP) for x, ch in enumerate(row) if ch != "#"]
        self.cells = np.array(cells, dtype=np.int64)
        index = {c: i for i, c in enumerate(cells)}
        N = self.n_cells = len(cells)
        self.same_loc_obs = N
        self.n_states = N * N
        # next_rob[cell, action]
        self.next_rob = np.empty((N, 5), dtype=np.int64)
        for i, (x, y) in enumerate(cells):
            for a in range(4):
                self.next_rob[i, a] = index.get((x + COMPASS[a, 0], y + COMPASS[a, 1]), i)
            self.next_rob[i, TAG] = i
        # Opponent successor distribution per state, outcomes sorted by cell id as the
        # reference's std::map, so the same uniform picks the same outcome.
        self.opp_next = np.zeros((self.n_states, 5), dtype=np.int64)
        self.opp_cum = np.full((self.n_states, 5), 2.0)
        self.opp_prob = np.zeros((self.n_states, 5))
        for s in range(self.n_states):
            dist = self._opp_distribution(s // N, s % N, index)
            ids = sorted(dist)
            self.opp_next[s, : len(ids)] = ids
            self.opp_next[s, len(ids) :] = ids[-1]
            self.opp_prob[s, : len(ids)] = [dist[i] for i in ids]
            self.opp_cum[s, : len(ids)] = np.cumsum([dist[i] for i in ids])
        self.rob = np.arange(self.n_states) // N
        self.opp = np.arange(self.n_states) % N
        self.obs_of = np.where(self.rob == self.opp, N, self.rob)
        self.dist = self._shortest_paths(index)
        d = self.dist[self.rob, self.opp]
        g, g_d = discount, discount_powers(discount, int(d.max()))[d]
        # Reference TagSPParticleUpperBound.
        self._ub = -(1 - g_d) / (1 - g) + self.tag_reward * g_d
        self._mdp_v, self._mdp_policy = self._mdp()
        # Every opponent probability is a multiple of 0.2, so the reference's inverse-CDF pick
        # ("first outcome with cumulative >= u") is a lookup on floor(5u): one gather per step.
        S = self.n_states
        s = np.arange(S)
        q = (np.arange(5) + 0.5) / 5  # a u inside each fifth
        pick = (self.opp_cum[:, None, :] < q[None, :, None]).sum(axis=2)  # (S, 5)
        self._next_table = np.empty((S, 5, 5), dtype=np.int64)  # [s, a, fifth]
        for a in range(5):
            nr = self.next_rob[self.rob, a]
            self._next_table[:, a, :] = nr[:, None] * N + np.take_along_axis(
                self.opp_next, pick, axis=1
            )
        same = self.rob == self.opp
        self._next_table[same, TAG, :] = s[same, None]  # no transition upon termination
        self._reward = np.full((S, 5), -1.0)
        self._reward[:, TAG] = np.where(same, self.tag_reward, -self.tag_reward)
        self._term = np.zeros((S, 5), dtype=bool)
        self._term[:, TAG] = same
        mode = default_policy == "mode"
        self.kernels = Kernels(
            (
                self._next_table,
                self.obs_of,
                self._reward,
                self._term,
                self._mdp_policy.astype(np.int64),
                self._ub,
            ),
            _step,
            _mdp_action,
            _shortest_path_bound,
            state_index=_state_id if mode else None,
            n_states=self.n_states if mode else 0,
        )

    # -- construction helpers -------------------------------------------------------------
    def _opp_distribution(self, rob, opp, index):
        rx, ry = self.cells[rob]
        ox, oy = self.cells[opp]
        out: dict[int, float] = {}

        def add(dx, dy, p):
            j = index.get((ox + dx, oy + dy), opp)
            out[j] = out.get(j, 0.0) + p

        if ox == rx:
            add(1, 0, 0.2)
            add(-1, 0, 0.2)
        else:
            add(1 if ox > rx else -1, 0, 0.4)
        if oy == ry:
            add(0, 1, 0.2)
            add(0, -1, 0.2)
        else:
            add(0, 1 if oy > ry else -1, 0.4)
        add(0, 0, 0.2)
        return out

    def _shortest_paths(self, index):
        N = self.n_cells
        dist = np.full((N, N), -1, dtype=np.int64)
        for src in range(N):
            dist[src, src] = 0
            queue = deque([src])
            while queue:
                c = queue.popleft()
                for a in range(4):
                    n = self.next_rob[c, a]
                    if dist[src, n] < 0:
                        dist[src, n] = dist[src, c] + 1
                        queue.append(n)
        return dist

    def _successors(self, s, a):
        """(ids, probs) of next states: robot moves, opponent moves from the pre-move state."""
        nr = self.next_rob[self.rob[s], a]
        return np.asarray(nr)[..., None] * self.n_cells + self.opp_next[s], self.opp_prob[s]

    def _mdp(self):
        S = self.n_states
        nxt = np.empty((S, 5, 5), dtype=np.int64)
        prob = np.empty((S, 5, 5))
        s = np.arange(S)
        for a in range(5):
            nxt[:, a], prob[:, a] = self._successors(s, a)
        rew = np.full((S, 5), -1.0)
        same = self.rob == self.opp
        rew[:, TAG] = np.where(same, self.tag_reward, -self.tag_reward)
        ends = np.zeros((S, 5), dtype=bool)
        ends[:, TAG] = same
        return value_iteration(nxt, prob, rew, ends, self.discount, tol=1e-6)

    # -- generative interface -------------------------------------------------------------
    def step(self, states, action, u):
        return batch_step(self.kernels, states, action, u)

    # -- belief (kept out of the solver) --------------------------------------------------
    def initial_belief(self) -> tuple[ExactBelief, ExactUpdater]:
        """The uniform prior and its exact updater."""
        S = self.n_states
        mats = []
        s = np.arange(S)
        for a in range(5):
            ids, p = self._successors(s, a)
            rows = np.repeat(s, 5)
            vals = p.ravel().copy()
            if a == TAG:
                vals[np.repeat(self.rob == self.opp, 5)] = 0.0  # the episode ended
            mats.append(sp.csr_matrix((vals, (rows, ids.ravel())), shape=(S, S)))
        obs_of = self.obs_of
        updater = ExactUpdater(lambda a: mats[a], lambda a, z: (obs_of == z).astype(float))
        return updater.initial(np.full(S, 1.0 / S)), updater

    def start_state(self, rng: np.random.Generator) -> int:
        return int(rng.integers(self.n_states))
