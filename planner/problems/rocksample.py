"""RockSample(n, k) (Smith & Simmons 2004) exactly as the reference DESPOT defines it
(``examples/cpp_models/rock_sample/src/{base/base_rock_sample.cpp,rock_sample/rock_sample.cpp}``).

State id = (y * n + x) * 2**k + rock bits (bit i set = rock i good). Actions: 0-3 move
N/E/S/W, 4 sample, 5+i check rock i. Moving east off the map pays +10 and ends the episode;
bumping any other wall costs 100 (robot stays); sampling pays +10 on a good rock (which then
turns bad), -10 on a bad one, -100 where there is no rock. Check i returns good/bad, right with
efficiency (1 + 2**(-d / 20)) / 2, d the Euclidean distance to rock i; other actions observe
"none". Bounds as the reference's defaults: upper = value of the fully observable MDP over
move/sample actions ("MDP"), lower = walking east at once ("EAST").
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numba import njit

from planner.solver.despot import Kernels, batch_step, discount_powers
from planner.problems._mdp import COMPASS, value_iteration
from planner.problems.belief import ExactUpdater, ParticleUpdater

SAMPLE = 4
BAD, GOOD, NONE = 0, 1, 2

# Reference layouts (BaseRockSample::Init_*): rock coordinates (x, y) and start position.
LAYOUTS = {
    (4, 4): ([(3, 1), (2, 1), (1, 3), (1, 0)], (0, 2)),
    (5, 5): ([(2, 4), (0, 4), (3, 3), (2, 2), (4, 1)], (0, 2)),
    (5, 7): ([(1, 0), (2, 1), (1, 2), (2, 2), (4, 2), (0, 3), (3, 4)], (0, 2)),
    (7, 8): ([(2, 0), (0, 1), (3, 1), (6, 3), (2, 4), (3, 4), (5, 5), (1, 6)], (0, 3)),
    (11, 11): (
        [(0, 3), (0, 7), (1, 8), (2, 4), (3, 3), (3, 8), (4, 3), (5, 8), (6, 1), (9, 3), (9, 9)],
        (0, 5),
    ),
}


# data = (next state [s, a], reward [s, a], exit [s, a], check efficiency [cell, rock],
#         number of rocks, MDP value, value of walking east)
@njit(cache=True)
def _step(data, S, i, a, U, k, d, out, j):
    nxt, rew, ext, eff, n_rocks = data[0], data[1], data[2], data[3], data[4]
    s = S[i, 0]
    out[j, 0] = nxt[s, a]
    obs = NONE
    if a > SAMPLE:
        rock = a - SAMPLE - 1
        good = (s >> rock) & 1
        obs = good if U[k, d, 0] < eff[s >> n_rocks, rock] else 1 - good
    return obs, rew[s, a], ext[s, a]


@njit(cache=True)
def _east(data, S, i):
    return 1


@njit(cache=True)
def _mdp_bound(data, S, i):
    return data[5][S[i, 0]]


@njit(cache=True)
def _east_bound(data, S, i):
    # Reference RockSampleEastScenarioLowerBound: walk east and exit.
    return data[6][S[i, 0]]


class RockSample:
    n_random = 1

    def __init__(
        self,
        size: int = 7,
        n_rocks: int = 8,
        discount: float = 0.95,
        half_efficiency_distance: float = 20.0,
    ):
        rocks, start = LAYOUTS[(size, n_rocks)]
        self.size, self.k = size, n_rocks
        self.n_actions = 5 + n_rocks
        self.discount = discount
        self.rock_pos = np.array(rocks, dtype=np.int64)
        self.start_pos = start
        self.n_states = size * size * (1 << n_rocks)  # the exit state is not enumerated
        self.rock_at = np.full(size * size, -1, dtype=np.int64)  # rock id per cell
        for i, (x, y) in enumerate(rocks):
            self.rock_at[y * size + x] = i
        cell = np.arange(size * size)
        cx, cy = cell % size, cell // size
        d = np.hypot(
            cx[:, None] - self.rock_pos[None, :, 0], cy[:, None] - self.rock_pos[None, :, 1]
        )
        self.efficiency = (1 + 2.0 ** (-d / half_efficiency_distance)) * 0.5  # (cells, k)
        self._next, self._reward, self._exit = self._tables()
        V, _ = value_iteration(
            self._next[:, : SAMPLE + 1, None],
            np.ones((self.n_states, SAMPLE + 1, 1)),
            self._reward[:, : SAMPLE + 1],
            self._exit[:, : SAMPLE + 1],
            discount,
        )
        self._mdp_v = V
        x_all = (np.arange(self.n_states) >> n_rocks) % size
        self._east_v = 10.0 * discount_powers(discount, size - 1)[size - x_all - 1]
        self.kernels = Kernels(
            (
                self._next,
                self._reward,
                self._exit,
                self.efficiency,
                self.k,
                self._mdp_v,
                self._east_v,
            ),
            _step,
            _east,
            _mdp_bound,
            _east_bound,
        )

    def _tables(self):
        """Deterministic successor, reward and exit flag for every (state, action)."""
        n, k, S = self.size, self.k, self.n_states
        s = np.arange(S)
        cell, bits = s >> k, s & ((1 << k) - 1)
        x, y = cell % n, cell // n
        nxt = np.repeat(s[:, None], self.n_actions, axis=1)
        rew = np.zeros((S, self.n_actions))
        ext = np.zeros((S, self.n_actions), dtype=bool)
        for a in range(4):
            nx, ny = x + COMPASS[a, 0], y + COMPASS[a, 1]
            inside = (nx >= 0) & (nx < n) & (ny >= 0) & (ny < n)
            nxt[:, a] = np.where(inside, ((ny * n + nx) << k) | bits, s)
            ext[:, a] = nx == n
            rew[:, a] = np.where(inside, 0.0, np.where(nx == n, 10.0, -100.0))
        rock = self.rock_at[cell]
        has = rock >= 0
        good = has & (((bits >> np.maximum(rock, 0)) & 1) == 1)
        rew[:, SAMPLE] = np.where(has, np.where(good, 10.0, -10.0), -100.0)
        nxt[:, SAMPLE] = np.where(good, s & ~(1 << np.maximum(rock, 0)), s)
        return nxt, rew, ext

    # -- generative interface -------------------------------------------------------------
    def step(self, states, action, u):
        return batch_step(self.kernels, states, action, u)

    # -- belief (kept out of the solver) --------------------------------------------------
    def initial_belief(self, kind: str = "exact", rng: np.random.Generator | None = None):
        """(belief, updater). ``"exact"``: Bayes filter over all states (position known, rocks
        hidden). ``"particle"``: the reference's default particle belief over the 256 start
        states, with ``rng`` driving its steps and resampling."""
        exact, prior = self._exact_updater()
        if kind == "exact":
            return exact.initial(prior), exact
        if kind != "particle":
            raise ValueError(f"unknown belief kind {kind!r}")
        if rng is None:
            raise ValueError("a particle belief needs an rng")
        start = (self.start_pos[1] * self.size + self.start_pos[0]) << self.k
        particles = ParticleUpdater(self, exact.likelihood, rng)
        return particles.initial(np.arange(start, start + (1 << self.k))), particles

    def _exact_updater(self) -> tuple[ExactUpdater, np.ndarray]:
        S, k = self.n_states, self.k
        s = np.arange(S)
        mats = []
        for a in range(self.n_actions):
            keep = ~self._exit[:, a]
            mats.append(sp.csr_matrix((keep.astype(float), (s, self._next[:, a])), shape=(S, S)))
        eff_all = self.efficiency[s >> k]  # (S, k)
        bits = (s[:, None] >> np.arange(k)) & 1  # (S, k)

        def likelihood(a, z):
            if a <= SAMPLE:
                return np.full(S, 1.0 if z == NONE else 0.0)
            i = a - SAMPLE - 1
            e = eff_all[:, i]
            return np.where(bits[:, i] == z, e, 1 - e)

        start = (self.start_pos[1] * self.size + self.start_pos[0]) << k
        prior = np.zeros(S)
        prior[start : start + (1 << k)] = 1.0
        return ExactUpdater(lambda a: mats[a], likelihood), prior

    def start_state(self, rng: np.random.Generator) -> int:
        start = (self.start_pos[1] * self.size + self.start_pos[0]) << self.k
        return int(start + rng.integers(1 << self.k))
