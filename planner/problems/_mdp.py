"""Helpers shared by the grid benchmark problems: compass moves and tabular value iteration."""

from __future__ import annotations

import numpy as np

# The reference's Compass::DIRECTIONS order: North, East, South, West as (dx, dy).
COMPASS = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]], dtype=np.int64)


def value_iteration(
    next_ids: np.ndarray,
    probs: np.ndarray,
    rewards: np.ndarray,
    ends: np.ndarray,
    discount: float,
    tol: float = 1e-3,
    max_iter: int = 10_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal values and greedy actions of a fully observable MDP given as tables.

    ``next_ids``/``probs`` are (S, A, M): up to M successor ids with their probabilities (pad
    with probability 0); ``rewards`` is (S, A); ``ends`` (S, A) marks actions that end the
    episode (no future value). Stops when the summed absolute change is below ``tol`` - the
    reference's stopping rule (``ComputeOptimalSamplingPolicy``).
    """
    S = next_ids.shape[0]
    V = np.zeros(S)
    live = ~ends
    for _ in range(max_iter):
        Q = rewards + discount * live * _expected(probs, V[next_ids])
        V_new = Q.max(axis=1)
        diff = np.abs(V_new - V).sum()
        V = V_new
        if diff < tol:
            break
    Q = rewards + discount * live * _expected(probs, V[next_ids])
    return V, Q.argmax(axis=1)


def _expected(probs: np.ndarray, values: np.ndarray) -> np.ndarray:
    """sum_m probs[..., m] * values[..., m], added in the order m = 0, 1, ...: elementwise
    IEEE operations in a fixed order, so the tables are the same on every CPU (``np.einsum``
    picks its summation kernel, and with it the order of the additions, by instruction set)."""
    out = probs[..., 0] * values[..., 0]
    for m in range(1, probs.shape[-1]):
        out = out + probs[..., m] * values[..., m]
    return out
