"""Tiger (Kaelbling, Littman, Cassandra 1998) as a generative POMDP, plus its exact optimum.

States: 0 = tiger behind the left door, 1 = right. Actions: 0 listen, 1 open left, 2 open
right. Observations: 0 hear left, 1 hear right. Listening costs 1 and is right with p 0.85;
opening the tiger's door costs 100, the other door pays 10; after an opening the tiger is
placed again uniformly at random and the observation is uninformative (as in the reference
``examples/cpp_models/tiger``). Never terminal.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.solver.despot import Kernels, batch_step
from planner.problems.belief import ExactBelief, ExactUpdater

LISTEN, OPEN_LEFT, OPEN_RIGHT = 0, 1, 2


# data = (accuracy, discount)
@njit(cache=True)
def _step(data, S, i, a, U, k, d, out, j):
    tiger = S[i, 0]
    if a == LISTEN:
        out[j, 0] = tiger
        return (tiger if U[k, d, 0] < data[0] else 1 - tiger), -1.0, False
    tiger_side = 0 if a == OPEN_LEFT else 1
    out[j, 0] = 1 if U[k, d, 1] < 0.5 else 0
    return (1 if U[k, d, 0] < 0.5 else 0), (-100.0 if tiger == tiger_side else 10.0), False


@njit(cache=True)
def _listen(data, S, i):
    return 0  # listen: needs no hidden information


@njit(cache=True)
def _upper_bound(data, S, i):
    return 10.0 / (1 - data[1])  # knowing the tiger, open the other door every step


@njit(cache=True)
def _lower_bound(data, S, i):
    return -1.0 / (1 - data[1])  # listening forever: a policy, hence a lower bound


class Tiger:
    n_actions = 3
    n_random = 2  # [0]: observation noise, [1]: where the tiger goes after an opening

    def __init__(
        self, discount: float = 0.95, accuracy: float = 0.85, analytic_lower_bound: bool = True
    ):
        self.discount = discount
        self.accuracy = accuracy
        # without the closed form the solver's default-policy rollout is exercised instead
        self.kernels = Kernels(
            (float(accuracy), float(discount)),
            _step,
            _listen,
            _upper_bound,
            _lower_bound if analytic_lower_bound else None,
        )

    def step(self, states, action, u):
        return batch_step(self.kernels, states, action, u)

    # -- belief (kept out of the solver) ------------------------------------------------
    def initial_belief(self) -> tuple[ExactBelief, ExactUpdater]:
        """The uniform prior and its exact updater."""
        T_listen = np.eye(2)
        T_open = np.full((2, 2), 0.5)
        acc = self.accuracy

        def likelihood(a, z):
            if a == LISTEN:
                return np.where(np.arange(2) == z, acc, 1 - acc)
            return np.full(2, 0.5)

        updater = ExactUpdater(lambda a: T_listen if a == LISTEN else T_open, likelihood)
        return updater.initial(np.array([0.5, 0.5])), updater

    def start_state(self, rng: np.random.Generator) -> int:
        return int(rng.random() < 0.5)


def optimal_values(
    discount: float = 0.95,
    accuracy: float = 0.85,
    horizon: int | None = None,
    n_grid: int = 4001,
    tol: float = 1e-10,
):
    """Exact optimal value V(b) and Q(b, a) of Tiger on a belief grid b = P(tiger right).

    Bellman backups over the 1-D belief simplex with linear interpolation between grid
    points; V is piecewise linear and convex, so a 4001-point grid is exact to ~1e-4 here.
    ``horizon`` None iterates to the infinite-horizon fixed point, else exactly that many
    stages (undiscounted count of decisions). Returns (grid, V, Q) with Q shaped (n_grid, 3).
    """
    b = np.linspace(0.0, 1.0, n_grid)
    # Listening: P(hear right) and the posterior for both observations.
    p_r = b * accuracy + (1 - b) * (1 - accuracy)
    b_r = b * accuracy / np.maximum(p_r, 1e-300)
    b_l = b * (1 - accuracy) / np.maximum(1 - p_r, 1e-300)
    r_open_left = (1 - b) * -100 + b * 10  # tiger left with prob 1-b
    r_open_right = b * -100 + (1 - b) * 10
    V = np.zeros(n_grid)
    steps = 0
    while True:
        v_half = np.interp(0.5, b, V)
        Q = np.stack(
            [
                -1 + discount * (p_r * np.interp(b_r, b, V) + (1 - p_r) * np.interp(b_l, b, V)),
                r_open_left + discount * v_half,
                r_open_right + discount * v_half,
            ],
            axis=1,
        )
        V_new = Q.max(axis=1)
        steps += 1
        done = (steps >= horizon) if horizon is not None else np.abs(V_new - V).max() < tol
        V = V_new
        if done:
            return b, V, Q
