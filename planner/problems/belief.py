"""Belief tracking over an enumerated state set, for the benchmark problems: beliefs are values
(`ExactBelief`, `ParticleBelief`, each with `sample`), updated by a `planner.solver.belief.BeliefUpdater`
(`ExactUpdater`, `ParticleUpdater`).

Kept apart from the solver on purpose: ``planner.solver.despot`` only ever sees sampled particles.
The reference DESPOT tracks the benchmark beliefs exactly too (``Tau`` in its Tag and
RockSample models: a particle set holding every reachable state with its exact weight).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ExactBelief:
    """A probability vector over state ids ``0..S-1``."""

    probs: np.ndarray

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n state ids drawn i.i.d. from the belief (the reference's ParticleBelief::Sample
        draws with replacement as well)."""
        return rng.choice(len(self.probs), size=n, p=self.probs)


class ExactUpdater:
    """Bayes' rule. ``transition(a)`` returns an (S, S) matrix (dense array or scipy.sparse) with
    rows the current state; ``likelihood(a, z)`` returns P(z | s', a) for every next state s'.
    States that end the episode are simply absent from the next-state support (their row mass
    is the termination probability), which is the reference's "ignore terminal state"."""

    def __init__(self, transition, likelihood):
        self.transition, self.likelihood = transition, likelihood

    @staticmethod
    def initial(prior: np.ndarray) -> ExactBelief:
        p = np.asarray(prior, dtype=float)
        return ExactBelief(p / p.sum())

    def update(self, belief: ExactBelief, action: int, obs: int) -> ExactBelief:
        predicted = self.transition(action).T @ belief.probs
        post = np.asarray(predicted).ravel() * self.likelihood(action, obs)
        total = post.sum()
        if not total > 0:
            raise ValueError(f"observation {obs} has zero probability after action {action}")
        return ExactBelief(post / total)


@dataclass(frozen=True)
class ParticleBelief:
    """Weighted particles (state ids) and the count a resampling restores."""

    states: np.ndarray
    weights: np.ndarray
    n_particles: int

    def _systematic(self, n: int, rng: np.random.Generator) -> np.ndarray:
        marks = (rng.random() + np.arange(n)) / n
        idx = np.searchsorted(np.cumsum(self.weights), marks)
        return self.states[np.minimum(idx, len(self.states) - 1)]

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n particles by systematic resampling, shuffled (the reference's ``Sample``)."""
        return rng.permutation(self._systematic(n, rng))


class ParticleUpdater:
    """The reference's ``ParticleBelief`` (``src/core/particle_belief.cpp``), used by its
    RockSample: the initial particles are split into copies until there are at least 2500,
    each update steps every particle with a fresh uniform and reweights it by the observation
    likelihood, and the set is resampled (systematic, back to the original count) when the
    effective number of particles drops below half. Approximate - unlike :class:`ExactUpdater`
    it loses diversity at every resampling - and kept to reproduce the reference's figures.
    ``rng`` drives the steps and the resampling.
    """

    def __init__(self, model, likelihood, rng: np.random.Generator):
        self._model, self._likelihood, self._rng = model, likelihood, rng

    @staticmethod
    def initial(particles: np.ndarray) -> ParticleBelief:
        p = np.asarray(particles, dtype=np.int64)
        n = len(p)
        while 2 * n < 5000:  # "maintain more particles to avoid degeneracy"
            n *= 2
        states = np.tile(p, n // len(p))
        return ParticleBelief(states, np.full(len(states), 1.0 / len(states)), len(states))

    def update(self, belief: ParticleBelief, action: int, obs: int) -> ParticleBelief:
        u = self._rng.random((len(belief.states), self._model.n_random))
        nxt, _, _, term = self._model.step(belief.states, action, u)
        w = belief.weights * self._likelihood(action, obs)[nxt] * ~term
        keep = w > 0
        if not keep.any():
            raise ValueError(f"particle set depleted by observation {obs}")
        out = ParticleBelief(nxt[keep], w[keep] / w[keep].sum(), belief.n_particles)
        if 1.0 / np.sum(out.weights**2) < out.n_particles / 2.0:
            n = out.n_particles
            out = ParticleBelief(out._systematic(n, self._rng), np.full(n, 1.0 / n), n)
        return out
