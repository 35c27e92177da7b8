"""The online personalisation of the robot's human model (issue 31, item 2): a person type theta
folded into the latent state, so that the exact belief carries a posterior over who she is.

The paper's robot plans with one complete model for everyone (Sec. 6.2-6.3: compliance and
response "kept uniform across all participants"). Here the latent value is (theta, x_H): theta a
person type from a small grid, x_H her subgoal. theta never changes within a trial, so the
subgoal dynamics are block diagonal, one block per type, each block the complete model
(`CompleteHumanModel`) of that type:

    pi_H(a | f, (theta, x))                 = pi_H^theta(a | f, x)
    T_X((theta', x') | (theta, x), f, a)    = [theta' = theta] T_X^theta(x' | x, f, a)
    P(u | (theta, x'), a_RC)                = R^theta(u | x', a_RC)

and the exact belief update of `CompleteHumanModel` (Bayes over the latent values, here
|theta| x 5 of them) is the exact joint filter: its marginal over x_H is the belief over the
subgoal, its marginal over theta the posterior over her type (`theta_posterior`), updated by
every a_H and utterance she makes, in the communication context the robot's messages made.
The arrays have the shapes of `CompleteHumanModel`'s with X = |theta| x 5, so the POMDP's
compiled kernels (`planner.pomdp`) run them unchanged; the latent index is
theta * 5 + x_H (`subgoal_of`, `type_of`).

A type (`PersonType`) sets the model's compliance with commands p_c1 (Sec. 6.2) and her side
preference pref_l1, P(L1 | she leaves the pantry for a station), a re-weighting of the interim
model's pantry rows (`with_side_preference`: the learned mass of leaving is kept, so her pace
is; and the learned P(a | x, f, x'), so the hand still heads for the station she picked). Every
other parameter (p_c2, p_r, p_t, p_a) is the protocol's `[human_model]`. The simulated people
differ exactly there (issue 31: the study's heaviest Silent losses are people with a strong side
preference, and p_c1 is the parameter the robot's 0.9 gets most wrong).

Bounds (`planner.kitchen.bounds.BoundTables`): since theta never changes, the value of
(s, s_RC, (theta, x)) under any policy is its value in type theta's own POMDP, and the relaxed
MDP of the upper bound and the default policy of the lower bound both decompose by type; so the
typed tables are each type's tables side by side (`type_models`, read by `BoundTables`), valid
for the whole larger state, cached per type, and |theta| times the single model's solve, not
|theta|^2 times (the solver's inner loop runs over X').

This module reads nothing of the simulated people (`commplan_study.humans`): the grid and its
prior are the robot's assumptions, stated below, not the population the simulator draws from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from itertools import product
from pathlib import Path

import numpy as np

from planner.amm import AMM, normalize, t_px
from planner.kitchen import comm
from planner.kitchen.comm import N_SUBGOALS
from planner.kitchen.human_model import CompleteHumanModel, HumanModelParams, KitchenFeatures
from planner.kitchen.model_file import read_interim
from planner.kitchen.task import L1, L2, L5

# The type grid (assumption, no source fits it): three values of each parameter, the midpoints
# of three equal bins of [0, 1], so a posterior over the grid reads as a histogram over the
# whole unit interval (`bin_edges`) and nothing is ruled out in advance. Three per axis, 3 x 3 =
# 9 types (45 latent values): the fewest that tell "ignores commands" from "obeys them" and
# "left", "either", "right" apart; each type adds one bound solve (about 11 s, cached) and 5
# entries to the kernels' T_X rows, and a trial shows her choose a station only four times, too
# few to resolve a finer grid (a Beta(1, 1) prior after 4 choices has a 90 % interval about 0.6
# wide).
P_C1_GRID = (1 / 6, 1 / 2, 5 / 6)
PREF_L1_GRID = (1 / 6, 1 / 2, 5 / 6)
# the credible level of the intervals reported and drawn (issue 31: "the 90 % intervals")
THETA_LEVEL = 0.9
# the parameters a type sets, in a type's record order
TYPE_PARAMETERS = ("p_c1", "pref_l1")


@dataclass(frozen=True)
class PersonType:
    """One value of theta: p_c1, the model's compliance with a command at the pantry, and
    pref_l1, P(L1) when she leaves the pantry for a station (None: the interim model's learned
    choice, as the untyped model has it)."""

    p_c1: float
    pref_l1: float | None = None

    def __post_init__(self):
        for name in TYPE_PARAMETERS:
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")

    def record(self) -> dict:
        return {name: getattr(self, name) for name in TYPE_PARAMETERS}


def type_grid(
    p_c1: tuple[float, ...] = P_C1_GRID, pref_l1: tuple[float | None, ...] = PREF_L1_GRID
) -> tuple[PersonType, ...]:
    """The types of a grid, p_c1 major: (p_c1[0], pref_l1[0]), (p_c1[0], pref_l1[1]), ..."""
    return tuple(
        PersonType(float(c), None if w is None else float(w)) for c, w in product(p_c1, pref_l1)
    )


def bin_edges(grid) -> np.ndarray:
    """The edges of the bins whose representatives the sorted grid values are: halfway between
    neighbours, 0 and 1 at the ends (P_C1_GRID's: 0, 1/3, 2/3, 1)."""
    g = np.sort(np.asarray(grid, dtype=float))
    return np.concatenate([[0.0], (g[1:] + g[:-1]) / 2, [1.0]])


def with_side_preference(interim: AMM, pref_l1: float) -> AMM:
    """The interim model with her station choice re-weighted: in every row (feature f, x = L5)
    where she may leave the pantry for a station, P(x' = L1) : P(x' = L2) becomes
    pref_l1 : 1 - pref_l1 with their sum (the mass of leaving: her pace) kept, and P(a | x, f, x')
    kept as learned (where a station had no mass, her action is read from pi_H, as
    `CompleteHumanModel` does for a command). Rows without a station to leave for are untouched."""
    pi_H, T_X = interim.pi_H, interim.T_X
    J = pi_H[:, L5, :, None] * T_X[:, L5]  # (F, A, X'): P(a, x' | x = L5, f)
    marg = J.sum(1)  # (F, X')
    act_given = np.where(
        marg[:, None, :] > 0,
        J / np.where(marg > 0, marg, 1)[:, None, :],
        pi_H[:, L5, :, None],
    )  # P(a | x = L5, f, x')
    mass = marg[:, L1] + marg[:, L2]
    rows = mass > 0
    M = marg.copy()
    M[:, L1], M[:, L2] = mass * pref_l1, mass * (1.0 - pref_l1)
    Jw = M[:, None, :] * act_given
    pi, T = pi_H.copy(), T_X.copy()
    pi[rows, L5] = Jw.sum(-1)[rows]
    T[rows, L5] = normalize(Jw)[0][rows]
    return AMM(interim.b_x.copy(), pi, T)


class TypedHumanModel:
    """The robot's human model over (theta, x_H) (module doc), with `CompleteHumanModel`'s
    interface: pi_H, T_X, T_px, response, features, context, belief_update, b_x0, params; and
    `theta_posterior`, `subgoal_marginal`, `theta_record` over its beliefs.

    `type_models[k]` is type k's complete model; `prior` the prior over the types (the belief
    starts at prior(theta) b_x0(x)). `params` are `base_params` (the POMDP reads their
    `listen_slowdown`, which no type changes)."""

    def __init__(
        self,
        interim: AMM,
        features: KitchenFeatures,
        comm_model: comm.CommModel,
        base_params: HumanModelParams,
        types: tuple[PersonType, ...],
        prior: np.ndarray | None = None,
    ):
        types = tuple(types)
        if not types:
            raise ValueError("a typed model needs at least one person type")
        n = len(types)
        prior = np.full(n, 1.0 / n) if prior is None else np.asarray(prior, dtype=float)
        if prior.shape != (n,) or np.any(prior < 0) or not np.isclose(prior.sum(), 1.0):
            raise ValueError(f"prior must be {n} probabilities summing to 1, got {prior!r}")
        self.types, self.prior = types, prior
        self.interim, self.feature_map, self.comm_model = interim, features, comm_model
        self.params = base_params
        self.type_models = tuple(
            CompleteHumanModel(
                interim if t.pref_l1 is None else with_side_preference(interim, t.pref_l1),
                features,
                comm_model,
                dataclasses.replace(base_params, p_c1=t.p_c1),
            )
            for t in types
        )
        first = self.type_models[0]
        X = N_SUBGOALS
        self.n_types, self.n_latent = n, n * X
        self.n_features = first.n_features
        self.subgoal_of = np.tile(np.arange(X), n)  # latent index -> x_H
        self.type_of = np.repeat(np.arange(n), X)  # latent index -> theta
        F, _, A = first.pi_H.shape
        self.pi_H = np.concatenate([m.pi_H for m in self.type_models], axis=1)
        T = np.zeros((F, n * X, A, n * X))
        for k, m in enumerate(self.type_models):
            T[:, k * X : (k + 1) * X, :, k * X : (k + 1) * X] = m.T_X
        self.T_X = T
        self.T_px = t_px(self.pi_H, self.T_X)
        self.b_x0 = (prior[:, None] * np.stack([m.b_x0 for m in self.type_models])).ravel()
        # the features and contexts are the types' own (a type changes rows, not features)
        self._feature_of_state = first._feature_of_state
        self._context_of_comm_state = first._context_of_comm_state
        self._response = np.concatenate([m._response for m in self.type_models], axis=1)
        for arr in (self.pi_H, self.T_X, self.T_px, self._response, self.b_x0):
            arr.setflags(write=False)

    # the same functions as the untyped model's, over the larger latent set: one code path
    features = CompleteHumanModel.features
    context = CompleteHumanModel.context
    response = CompleteHumanModel.response
    belief_update = CompleteHumanModel.belief_update

    def theta_posterior(self, belief) -> np.ndarray:
        """P(theta | history) (..., n_types) of beliefs over the latent values (..., n_latent)."""
        b = np.asarray(belief, dtype=float)
        return b.reshape(*b.shape[:-1], self.n_types, N_SUBGOALS).sum(-1)

    def subgoal_marginal(self, belief) -> np.ndarray:
        """P(x_H | history) (..., 5) of beliefs over the latent values (..., n_latent)."""
        b = np.asarray(belief, dtype=float)
        return b.reshape(*b.shape[:-1], self.n_types, N_SUBGOALS).sum(-2)

    def parameter_posterior(self, belief) -> dict:
        """Each type parameter's marginal posterior: {name: (grid values, probabilities)}
        (`parameter_marginals`)."""
        rec = self.theta_record(belief)
        return parameter_marginals(rec["types"], rec["p"])

    def theta_record(self, belief) -> dict:
        """The log's `theta_belief` of a belief: the types column-wise and P(theta)."""
        p = self.theta_posterior(belief)
        return {
            "types": {name: [getattr(t, name) for t in self.types] for name in TYPE_PARAMETERS},
            "p": [float(v) for v in p],
        }


def parameter_marginals(types: dict, p) -> dict:
    """{name: (sorted grid values, P(value))} of a posterior `p` over types given column-wise
    (`theta_record`'s `types`); a parameter some type leaves None (the model's own) is left out."""
    p = np.asarray(p, dtype=float)
    out = {}
    for name, vals in types.items():
        if any(v is None for v in vals):
            continue
        vals = np.asarray(vals, dtype=float)
        grid = np.unique(vals)
        out[name] = (grid, np.array([p[vals == g].sum() for g in grid]))
    return out


def histogram_summary(grid, probs, level: float = THETA_LEVEL) -> dict:
    """The posterior over a parameter's grid read as a histogram over [0, 1] (each value the
    midpoint of its bin, `bin_edges`: uniform within a bin): its mean, and its central `level`
    interval (the (1 - level)/2 and (1 + level)/2 quantiles of that piecewise-uniform density).
    A grid of bins' midpoints has the mean sum p_k g_k."""
    grid, probs = np.asarray(grid, dtype=float), np.asarray(probs, dtype=float)
    probs = probs / probs.sum()
    edges = bin_edges(grid)
    cum = np.concatenate([[0.0], np.cumsum(probs)])

    def quantile(q):
        j = int(np.clip(np.searchsorted(cum, q, side="right") - 1, 0, len(probs) - 1))
        while probs[j] == 0 and j < len(probs) - 1:  # an empty bin holds no quantile
            j += 1
        frac = 0.0 if probs[j] == 0 else (q - cum[j]) / probs[j]
        return float(edges[j] + np.clip(frac, 0.0, 1.0) * (edges[j + 1] - edges[j]))

    centres = (edges[1:] + edges[:-1]) / 2
    return {
        "mean": float(probs @ centres),
        "lo": quantile((1 - level) / 2),
        "hi": quantile((1 + level) / 2),
    }


def online_model(
    interim: AMM,
    features: KitchenFeatures,
    comm_model: comm.CommModel,
    base_params: HumanModelParams,
    thetas: tuple[PersonType, ...] | None = None,
    prior: np.ndarray | None = None,
) -> TypedHumanModel:
    """The online-personalised model: `thetas` (default `type_grid()`, 3 x 3) with `prior`
    (default uniform: an assumption, the robot knows nothing of the population beforehand)
    over the complete model of `interim` with `base_params` (every other parameter)."""
    return TypedHumanModel(interim, features, comm_model, base_params, thetas or type_grid(), prior)


def load_online_model(
    task,
    comm_model: comm.CommModel,
    params: HumanModelParams | None = None,
    path: Path | None = None,
    thetas: tuple[PersonType, ...] | None = None,
    prior: np.ndarray | None = None,
) -> TypedHumanModel:
    """`online_model` of the interim model file at `path` (None: the embedded default), read as
    `planner.kitchen.model_file.load_human_model` reads it; for `make_policy(human_model=...)`."""
    params = params or HumanModelParams()
    amm, features = read_interim(task, params, path)
    return online_model(amm, features, comm_model, params, thetas, prior)
