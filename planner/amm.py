"""Agent Markov Models (Unhelkar and Shah, AAAI 2019) and their Bayesian learning, for any domain.

An AMM = (X_H, S_F, A_H, b_X, T_X, T_F, pi_H) describes a person who acts towards a latent
subgoal x; one timestep of the generative model is

    a_t     ~ pi_H(. | f_t, x_t)            pi_H[f, x, a]
    x_{t+1} ~ T_X(. | x_t, f_t, a_t)        T_X[f, x, a, x']
    f_{t+1} = g(s_{t+1}, ...)               T_F comes from the task, not from here

x_t is the subgoal the human holds when step t begins. Her action at t is driven by the subgoal she
may switch to during t, so the model keeps the joint pi_H(a | x) T_X(x' | x, a): any joint of
(a_t, x_{t+1}) factors this way, so nothing is lost, and the action is what reveals the switch.

Learning (`fit_labelled`, `fit_em`): symmetric Dirichlet(alpha) priors on every row of b_X, pi_H
and T_X, plus `stickiness` extra prior mass on x' = x in T_X (without data, a subgoal persists, so
unseen contexts do not make the robot expect a random switch). Fully labelled data: the conjugate
posterior mean. Partly labelled or unlabelled: EM whose M-step takes the Dirichlet posterior mean
(= MAP-EM under Dirichlet(alpha + 1)), labelled steps clamped in a forward-backward over x_H that
is vectorised over sequences (one Python loop over time). With every label present the E-step is
exact and EM returns the conjugate posterior mean.

This module knows no domain: the sizes (features, subgoals, actions) are the caller's. The
kitchen's features and the complete model with communication are `planner.kitchen.human_model`.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# a model file: an .npz of the interim AMM (b_x, pi_H, T_X) and `meta`, the JSON record of what
# data and settings made it (its `format` this, and the rest the domain's: the kitchen's feature
# map, Movers' `domain`); any domain writes and reads it here
MODEL_FORMAT = "commplan-study/interim-amm/1"


def normalize(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of p scaled to sum 1, and their sums; an all-zero row becomes uniform (never NaN)."""
    total = p.sum(-1, keepdims=True)
    ok = total > 0
    out = np.where(ok, p / np.where(ok, total, 1.0), 1.0 / p.shape[-1])
    return out, total[..., 0]


def _check_distribution(name: str, a: np.ndarray) -> None:
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name}: entries must be finite and >= 0")
    if not np.allclose(a.sum(-1), 1.0, atol=1e-9):
        raise ValueError(f"{name}: every conditional distribution must sum to 1")


def t_px(pi_H: np.ndarray, T_X: np.ndarray) -> np.ndarray:
    """Eq. (4): T_px(x' | x, s_A) = sum_a T_X(x' | x, s_A, a) pi_H(a | s_A, x), shape (F, X, X)."""
    return np.einsum("fxa,fxay->fxy", pi_H, T_X)


# --- the AMM and its data ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AMM:
    """The learned part of the AMM tuple: b_X (X,), pi_H (F, X, A), T_X (F, X, A, X)."""

    b_x: np.ndarray
    pi_H: np.ndarray
    T_X: np.ndarray

    def __post_init__(self):
        F, X, A = self.pi_H.shape
        if self.b_x.shape != (X,) or self.T_X.shape != (F, X, A, X):
            raise ValueError(
                f"AMM shapes disagree: b_x {self.b_x.shape}, pi_H {self.pi_H.shape}, "
                f"T_X {self.T_X.shape}"
            )
        for name in ("b_x", "pi_H", "T_X"):
            _check_distribution(name, getattr(self, name))

    @property
    def n_features(self) -> int:
        return self.pi_H.shape[0]

    @property
    def n_subgoals(self) -> int:
        return self.pi_H.shape[1]

    @property
    def n_actions(self) -> int:
        return self.pi_H.shape[2]

    @property
    def T_px(self) -> np.ndarray:
        return t_px(self.pi_H, self.T_X)


@dataclass(frozen=True, eq=False)
class Sequence:
    """One demonstration: feature f_t, action a_t and subgoal label x_t (-1 = unknown) per step."""

    features: np.ndarray
    actions: np.ndarray
    labels: np.ndarray

    def __post_init__(self):
        n = len(self.features)
        if n == 0 or len(self.actions) != n or len(self.labels) != n:
            raise ValueError(
                "a sequence needs >= 1 step and equal lengths of features, actions, labels"
            )

    def __len__(self) -> int:
        return len(self.features)


@dataclass(frozen=True)
class DirichletPrior:
    """Hyper-parameters: Dirichlet(alpha, ..., alpha) on each row of b_X and pi_H; on each row
    T_X(. | x, f, a) Dirichlet(alpha + stickiness * [x' = x])."""

    alpha: float = 1.0
    stickiness: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"prior alpha must be > 0, got {self.alpha}")
        if not (np.isfinite(self.stickiness) and self.stickiness >= 0):
            raise ValueError(f"prior stickiness must be >= 0, got {self.stickiness}")


@dataclass
class Counts:
    """Sufficient statistics (expected counts under EM) of b_X, pi_H, T_X."""

    b: np.ndarray
    pi: np.ndarray
    T: np.ndarray

    @classmethod
    def zeros(cls, n_features: int, n_subgoals: int, n_actions: int):
        X, A = n_subgoals, n_actions
        return cls(np.zeros(X), np.zeros((n_features, X, A)), np.zeros((n_features, X, A, X)))


def posterior_mean(counts: Counts, prior: DirichletPrior) -> AMM:
    """The Dirichlet posterior mean of every row (the prior mean where a row has no data)."""
    X = counts.b.shape[0]
    sticky = prior.stickiness * np.eye(X)[None, :, None, :]
    b = counts.b + prior.alpha
    pi = counts.pi + prior.alpha
    T = counts.T + prior.alpha + sticky
    return AMM(b / b.sum(), pi / pi.sum(-1, keepdims=True), T / T.sum(-1, keepdims=True))


def untrained_rows(
    amm: AMM, prior: DirichletPrior, atol: float = 1e-12
) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a posterior-mean model (`posterior_mean` under `prior`) that no data reached:
    (pi_H rows (F, X), T_X rows (F, X, A)) equal to the prior mean. A row with any count differs
    from it by at least about 1 / (n + prior mass), far above `atol`."""
    F, X, A = amm.pi_H.shape
    mean = posterior_mean(Counts.zeros(1, X, A), prior)
    pi = np.all(np.abs(amm.pi_H - mean.pi_H) <= atol, axis=-1)
    T = np.all(np.abs(amm.T_X - mean.T_X) <= atol, axis=-1)
    return pi, T


def fill_rows(amm: AMM, base: AMM, pi_rows: np.ndarray, T_rows: np.ndarray) -> AMM:
    """`amm` with the pi_H rows `pi_rows` (F, X) and the T_X rows `T_rows` (F, X, A) taken from
    `base` (same shapes); b_X and every other row unchanged."""
    pi = np.where(pi_rows[..., None], base.pi_H, amm.pi_H)
    T = np.where(T_rows[..., None], base.T_X, amm.T_X)
    return AMM(amm.b_x.copy(), pi, T)


@dataclass(frozen=True, eq=False)
class _Batch:
    """Sequences padded to one length, so forward-backward runs over all of them at once."""

    f: np.ndarray  # (N, T) feature, 0 where padded
    a: np.ndarray  # (N, T) action
    x: np.ndarray  # (N, T) label, -1 unknown or padded
    valid: np.ndarray  # (N, T) step exists
    pair: np.ndarray  # (N, T) a transition t -> t+1 exists

    @classmethod
    def of(cls, seqs: list[Sequence], n_features: int, n_subgoals: int, n_actions: int) -> "_Batch":
        if not seqs:
            raise ValueError("no sequences")
        N, T = len(seqs), max(len(q) for q in seqs)
        f, a, x = (np.zeros((N, T), np.int64) for _ in range(3))
        x[:] = -1
        valid = np.zeros((N, T), bool)
        for n, q in enumerate(seqs):
            k = len(q)
            f[n, :k], a[n, :k], x[n, :k], valid[n, :k] = q.features, q.actions, q.labels, True
        if f.min() < 0 or f.max() >= n_features:
            raise ValueError(f"features must be in 0..{n_features - 1}")
        if a[valid].min() < 0 or a.max() >= n_actions:
            raise ValueError(f"actions must be in 0..{n_actions - 1}")
        if x.min() < -1 or x.max() >= n_subgoals:
            raise ValueError(f"labels must be -1 (unknown) or in 0..{n_subgoals - 1}")
        pair = np.zeros_like(valid)
        pair[:, :-1] = valid[:, 1:]
        return cls(f, a, x, valid, pair)


def labelled_counts(
    seqs: list[Sequence], n_features: int, n_subgoals: int, n_actions: int
) -> Counts:
    """Counts from the labelled part: steps with x_t known (b_X, pi_H), pairs with x_t and x_{t+1}."""
    X, A = n_subgoals, n_actions
    bt = _Batch.of(seqs, n_features, X, A)
    c = Counts.zeros(n_features, X, A)
    first = bt.x[:, 0] >= 0
    c.b = np.bincount(bt.x[first, 0], minlength=X).astype(float)
    known = bt.valid & (bt.x >= 0)
    idx = (bt.f[known] * X + bt.x[known]) * A + bt.a[known]
    c.pi = np.bincount(idx, minlength=n_features * X * A).reshape(n_features, X, A).astype(float)
    both = bt.pair[:, :-1] & known[:, :-1] & (bt.x[:, 1:] >= 0)
    f, x, a, x2 = bt.f[:, :-1][both], bt.x[:, :-1][both], bt.a[:, :-1][both], bt.x[:, 1:][both]
    idx = ((f * X + x) * A + a) * X + x2
    c.T = (
        np.bincount(idx, minlength=n_features * X * A * X)
        .reshape(n_features, X, A, X)
        .astype(float)
    )
    return c


def fit_labelled(
    seqs: list[Sequence],
    n_features: int,
    prior: DirichletPrior = DirichletPrior(),
    *,
    n_subgoals: int,
    n_actions: int,
) -> AMM:
    """Conjugate Bayesian AMM learning from fully labelled sequences: the posterior mean."""
    if any(np.any(q.labels < 0) for q in seqs):
        raise ValueError("fit_labelled needs every step labelled; use fit_em for partial labels")
    return posterior_mean(labelled_counts(seqs, n_features, n_subgoals, n_actions), prior)


# --- inference over x_H ---------------------------------------------------------------------------


def _emissions(amm: AMM, bt: _Batch, clamp: bool) -> np.ndarray:
    """E[n, t, x] = pi_H(a_t | f_t, x), times [x = label] where clamped; 1 on padding."""
    X = amm.n_subgoals
    E = amm.pi_H[bt.f[..., None], np.arange(X), bt.a[..., None]]
    if clamp:
        known = bt.x >= 0
        E = np.where(known[..., None], E * (np.arange(X) == bt.x[..., None]), E)
    return np.where(bt.valid[..., None], E, 1.0)


def _transitions(amm: AMM, bt: _Batch) -> np.ndarray:
    """M[n, t, x, x'] = T_X(x' | x, f_t, a_t) for t -> t+1; identity where there is no t+1."""
    X = amm.n_subgoals
    M = amm.T_X[bt.f[..., None], np.arange(X), bt.a[..., None]]
    return np.where(bt.pair[..., None, None], M, np.eye(X))


def _forward(amm: AMM, E: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Filtering beliefs alpha[n, t] = P(x_t | a_0..t) and the scale c[n, t] = P(a_t | a_<t)."""
    N, T, X = E.shape
    alpha = np.empty((N, T, X))
    c = np.empty((N, T))
    alpha[:, 0], c[:, 0] = normalize(amm.b_x[None] * E[:, 0])
    for t in range(1, T):
        pred = np.einsum("nx,nxy->ny", alpha[:, t - 1], M[:, t - 1])
        alpha[:, t], c[:, t] = normalize(pred * E[:, t])
    return alpha, c


def _e_step(amm: AMM, bt: _Batch) -> tuple[Counts, float]:
    """Expected counts given the labels (clamped) and the data log-likelihood."""
    F, X, A = amm.pi_H.shape
    E = _emissions(amm, bt, clamp=True)
    M = _transitions(amm, bt)
    alpha, c = _forward(amm, E, M)
    N, T, _ = E.shape
    cs = np.where(c > 0, c, 1.0)  # a zero-probability step was reset to uniform by _normalize
    beta = np.ones((N, T, X))
    for t in range(T - 2, -1, -1):
        q = E[:, t + 1] * beta[:, t + 1] / cs[:, t + 1, None]
        beta[:, t] = np.einsum("nxy,ny->nx", M[:, t], q)
    gamma, _ = normalize(alpha * beta)
    q = E[:, 1:] * beta[:, 1:] / cs[:, 1:, None]
    xi = alpha[:, :-1, :, None] * M[:, :-1] * q[:, :, None, :]
    xi = xi / np.maximum(xi.sum((-2, -1), keepdims=True), 1e-300)
    out = Counts.zeros(F, X, A)
    out.b = gamma[:, 0].sum(0)
    v = bt.valid
    idx = (bt.f[v][:, None] * X + np.arange(X)) * A + bt.a[v][:, None]
    out.pi = np.bincount(idx.ravel(), gamma[v].ravel(), minlength=F * X * A).reshape(F, X, A)
    p = bt.pair[:, :-1]
    base = (bt.f[:, :-1][p][:, None] * X + np.arange(X)) * A + bt.a[:, :-1][p][:, None]
    idx = base[:, :, None] * X + np.arange(X)
    out.T = np.bincount(idx.ravel(), xi[p].ravel(), minlength=F * X * A * X).reshape(F, X, A, X)
    loglik = float(np.log(np.where(v, np.maximum(c, 1e-300), 1.0)).sum())
    return out, loglik


def _log_prior(amm: AMM, prior: DirichletPrior) -> float:
    """log Dirichlet(alpha + 1) density, up to a constant: the prior that MAP-EM maximises with."""
    X = amm.n_subgoals
    sticky = prior.stickiness * np.eye(X)[None, :, None, :]

    def log(p):  # a hand-made start may hold zeros; every later iterate is positive
        return np.log(np.maximum(p, 1e-300))

    return float(
        prior.alpha * (log(amm.b_x).sum() + log(amm.pi_H).sum())
        + ((prior.alpha + sticky) * log(amm.T_X)).sum()
    )


@dataclass(frozen=True)
class EMResult:
    model: AMM
    iterations: int
    converged: bool
    objective: list[float] = field(default_factory=list)  # log p(data) + log prior, per iteration


def fit_em(
    seqs: list[Sequence],
    n_features: int,
    prior: DirichletPrior = DirichletPrior(),
    *,
    init: AMM | None = None,
    max_iter: int = 200,
    tol: float = 1e-7,
    n_subgoals: int,
    n_actions: int,
) -> EMResult:
    """Bayesian AMM learning from partly labelled or unlabelled sequences (MAP-EM).

    Starts from `init`, else from the posterior mean of the labelled part; fully unlabelled data
    needs an `init` that says what the subgoals mean (see planner.kitchen.human_model.KitchenFeatures.landmark_guided_model),
    otherwise the subgoals are only defined up to a permutation. Stops when the objective gains
    less than `tol` per step.
    """
    bt = _Batch.of(seqs, n_features, n_subgoals, n_actions)
    if init is None:
        if not np.any(bt.x >= 0):
            raise ValueError("unlabelled data: fit_em needs an initial model (init=...)")
        init = posterior_mean(labelled_counts(seqs, n_features, n_subgoals, n_actions), prior)
    model, trace = init, []
    n_steps = int(bt.valid.sum())
    converged = False
    for it in range(1, max_iter + 1):  # noqa: B007 (the count of iterations is returned)
        counts, loglik = _e_step(model, bt)
        trace.append(loglik + _log_prior(model, prior))
        if len(trace) > 1 and trace[-1] - trace[-2] < tol * n_steps:
            converged = True
            break
        model = posterior_mean(counts, prior)
    return EMResult(model, it, converged, trace)


def action_log_likelihood(amm: AMM, seqs: list[Sequence]) -> tuple[float, int]:
    """(sum over steps of log P(a_t | f_0..t, a_0..t-1), number of steps), x_H filtered, labels
    unused. Divide for the per-step figure."""
    bt = _Batch.of(seqs, amm.n_features, amm.n_subgoals, amm.n_actions)
    _, c = _forward(amm, _emissions(amm, bt, clamp=False), _transitions(amm, bt))
    return float(np.log(np.maximum(c[bt.valid], 1e-300)).sum()), int(bt.valid.sum())


def next_subgoal_predictions(amm: AMM, seqs: list[Sequence]) -> tuple[np.ndarray, np.ndarray]:
    """For every t with a label at t+1: P(x_{t+1} | f_0..t, a_0..t) = sum_x b_t(x) T_X(. | x, f_t,
    a_t), the robot's belief about x_H when it decides at t+1. Returns (predictions (K, X), true
    labels (K,))."""
    bt = _Batch.of(seqs, amm.n_features, amm.n_subgoals, amm.n_actions)
    M = _transitions(amm, bt)
    alpha, _ = _forward(amm, _emissions(amm, bt, clamp=False), M)
    pred = np.einsum("ntx,ntxy->nty", alpha, M)
    use = bt.pair & np.pad(bt.x[:, 1:] >= 0, ((0, 0), (0, 1)))
    return pred[use], bt.x[:, 1:][use[:, :-1]]


def argmax_accuracy(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean of [argmax pred = truth], ties broken uniformly at random (its expectation)."""
    if len(truth) == 0:
        return float("nan")
    top = pred >= pred.max(-1, keepdims=True) - 1e-12
    return float((top[np.arange(len(truth)), truth] / top.sum(-1)).mean())


# --- the model file -------------------------------------------------------------------------


class ModelFileError(ValueError):
    """A file that is not a model file of this format; the message names the file."""


def model_file_bytes(amm: AMM, provenance: dict) -> bytes:
    """The model file of `amm` with `provenance` (its meta, which gets the `format`)."""
    meta = {"format": MODEL_FORMAT, **provenance}
    buf = io.BytesIO()
    np.savez(
        buf,
        b_x=amm.b_x,
        pi_H=amm.pi_H,
        T_X=amm.T_X,
        meta=np.array(json.dumps(meta, sort_keys=True)),
    )
    return buf.getvalue()


def read_model(path: Path) -> tuple[AMM, dict]:
    """(interim AMM, its provenance `meta`) from a model file; ModelFileError if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in ("b_x", "pi_H", "T_X")}
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such model file") from None
    except (OSError, ValueError, KeyError) as exc:
        raise ModelFileError(
            f"{path}: not a model file of `learn` ({type(exc).__name__})"
        ) from None
    if meta.get("format") != MODEL_FORMAT:
        raise ModelFileError(
            f"{path}: field format is {meta.get('format')!r}, expected {MODEL_FORMAT!r}"
        )
    try:
        return AMM(**arrays), meta
    except ValueError as exc:
        raise ModelFileError(f"{path}: {exc}") from None
