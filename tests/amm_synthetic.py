"""Synthetic AMMs and their sequences, for the recovery checks of `planner.amm`'s learning."""

from __future__ import annotations

import numpy as np

from planner.amm import AMM, Sequence


def random_amm(
    rng: np.random.Generator,
    n_features: int,
    *,
    n_subgoals: int,
    n_actions: int,
    concentration: float = 0.5,
    stickiness: float = 8.0,
) -> AMM:
    """An AMM with Dirichlet-drawn rows; `stickiness` makes subgoals persist, as people's do."""
    X = n_subgoals
    b = rng.dirichlet(np.ones(X))
    pi = rng.dirichlet(np.full(n_actions, concentration), size=(n_features, X))
    base = np.full(X, concentration)
    T = np.stack(
        [
            rng.dirichlet(base + stickiness * (np.arange(X) == x), size=(n_features, n_actions))
            for x in range(X)
        ],
        axis=1,
    )
    return AMM(b, pi, T)


def sample_sequences(
    amm: AMM,
    T_F: np.ndarray,
    n_sequences: int,
    length: int,
    rng: np.random.Generator,
    *,
    f0: int = 0,
) -> tuple[list[Sequence], np.ndarray]:
    """Draw fully labelled sequences from an AMM with feature dynamics T_F[f, a, f'].
    Returns (sequences, the subgoal following each sequence's last step)."""
    F, X, A = amm.pi_H.shape
    N = n_sequences
    f = np.full(N, f0)
    x = (rng.random(N)[:, None] < np.cumsum(amm.b_x)).argmax(1)
    fs, xs, as_ = (np.empty((N, length), np.int64) for _ in range(3))

    def draw(p):  # one categorical per row
        return (rng.random(len(p))[:, None] < np.cumsum(p, -1)).argmax(1)

    for t in range(length):
        a = draw(amm.pi_H[f, x])
        fs[:, t], xs[:, t], as_[:, t] = f, x, a
        x, f = draw(amm.T_X[f, x, a]), draw(T_F[f, a])
    return [Sequence(fs[n], as_[n], xs[n]) for n in range(N)], x


def total_variation(p: np.ndarray, q: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Mean over rows of TV(p_row, q_row) = 0.5 * sum |p - q|, weighted by `weights` (row shape)."""
    tv = 0.5 * np.abs(p - q).sum(-1)
    if weights is None:
        return float(tv.mean())
    w = np.broadcast_to(weights, tv.shape)
    return float((tv * w).sum() / w.sum())
