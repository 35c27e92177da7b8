"""The robot's model of the human (Sec. 6.2, 6.3): Agent Markov Model, Bayesian AMM learning, and
the complete model with compliance and response that the POMDP of Sec. 7 uses.

This is what the robot *believes* about people, learned from demonstration logs plus hand-set
compliance; it never looks at `commplan_study.participants` (the simulated ground truth).

AMM = (X_H, S_F, A_H, b_X, T_X, T_F, pi_H). X_H = SUBGOALS (L1..L5), A_H = HUMAN_ACTIONS, and one
timestep of the generative model is

    a_t     ~ pi_H(. | f_t, x_t)            pi_H[f, x, a]
    x_{t+1} ~ T_X(. | x_t, f_t, a_t)        T_X[f, x, a, x']
    f_{t+1} = g(s_{t+1}, ...)               T_F comes from the task MMDP, not from here

x_t is the subgoal the human holds when step t begins: the `human.subgoal` of a step record, i.e.
what an oracle sees when the robot decides. Her action at t is driven by the subgoal she may
switch to during t, so the model keeps the joint pi_H(a | x) T_X(x' | x, a): any joint of (a_t,
x_{t+1}) factors this way, so nothing is lost, and the action is what reveals the switch.

Interim features s_F = g(s) (Sec. 6.2, no communication), `KitchenFeatures`:
  "position"        the human's cell (the paper's s_H);
  "position-stage"  (cell, stage of the current sandwich);
plus, in both, a feature per cell for "all four sandwiches made": the AMM describes her while she
works; once she has finished she steps back to the pantry, out of the robot's way, and waits there.
Those features are specified (walk to L5, keep x) rather than learned. Demonstration sequences
stop where she finishes.

Learning (`fit_labelled`, `fit_em`): symmetric Dirichlet(alpha) priors on every row of b_X, pi_H
and T_X, plus `stickiness` extra prior mass on x' = x in T_X (without data, a subgoal persists, so
unseen contexts do not make the robot expect a random switch). Fully labelled data: the conjugate
posterior mean. Partly labelled or unlabelled: EM whose M-step takes the Dirichlet posterior mean
(= MAP-EM under Dirichlet(alpha + 1)), labelled steps clamped in a forward-backward over x_H that
is vectorised over sequences (one Python loop over time). With every label present the E-step is
exact and EM returns the conjugate posterior mean.

Complete model (`CompleteHumanModel`): the interim model in every communication context
c = (pending command, announced human subgoal) of s_RC, with compliance q_c (Sec. 6.2) acting on
the subgoal dynamics, and the response model P(utterance | x', a_RC) of Sec. 6.3.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner import comm
from planner.task import HUMAN_ACTIONS, HUMAN_MOVES, KitchenTask

N_SUBGOALS = len(comm.SUBGOALS)
N_ACTIONS = len(HUMAN_ACTIONS)
L1, L2, L3, L4, L5 = range(N_SUBGOALS)
WAIT = HUMAN_ACTIONS.index("wait")
NO_UTTERANCE = N_SUBGOALS  # the utterance index of silence in response(): u = 5
# the task's landmark cycle (Sec. 3): pantry -> a station -> its wrapping station -> pantry
TASK_SUCCESSORS = {L5: (L1, L2), L1: (L3,), L2: (L4,), L3: (L5,), L4: (L5,)}
WRAP_OF_STATION = {L1: L3, L2: L4}


def _normalize(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
            raise ValueError(f"AMM shapes disagree: b_x {self.b_x.shape}, pi_H {self.pi_H.shape}, "
                             f"T_X {self.T_X.shape}")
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
            raise ValueError("a sequence needs >= 1 step and equal lengths of features, actions, labels")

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
    def zeros(cls, n_features: int, n_subgoals: int = N_SUBGOALS, n_actions: int = N_ACTIONS):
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


@dataclass(frozen=True, eq=False)
class _Batch:
    """Sequences padded to one length, so forward-backward runs over all of them at once."""

    f: np.ndarray       # (N, T) feature, 0 where padded
    a: np.ndarray       # (N, T) action
    x: np.ndarray       # (N, T) label, -1 unknown or padded
    valid: np.ndarray   # (N, T) step exists
    pair: np.ndarray    # (N, T) a transition t -> t+1 exists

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


def labelled_counts(seqs: list[Sequence], n_features: int, n_subgoals: int = N_SUBGOALS,
                    n_actions: int = N_ACTIONS) -> Counts:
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
    c.T = np.bincount(idx, minlength=n_features * X * A * X).reshape(n_features, X, A, X).astype(float)
    return c


def fit_labelled(seqs: list[Sequence], n_features: int, prior: DirichletPrior = DirichletPrior(),
                 n_subgoals: int = N_SUBGOALS, n_actions: int = N_ACTIONS) -> AMM:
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
    alpha[:, 0], c[:, 0] = _normalize(amm.b_x[None] * E[:, 0])
    for t in range(1, T):
        pred = np.einsum("nx,nxy->ny", alpha[:, t - 1], M[:, t - 1])
        alpha[:, t], c[:, t] = _normalize(pred * E[:, t])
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
    gamma, _ = _normalize(alpha * beta)
    q = E[:, 1:] * beta[:, 1:] / cs[:, 1:, None]
    xi = alpha[:, :-1, :, None] * M[:, :-1] * q[:, :, None, :]
    xi = xi / np.maximum(xi.sum((-2, -1), keepdims=True), 1e-300)
    out = Counts.zeros(F, X, A)
    out.b = gamma[:, 0].sum(0)
    v = bt.valid
    idx = ((bt.f[v][:, None] * X + np.arange(X)) * A + bt.a[v][:, None])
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

    return float(prior.alpha * (log(amm.b_x).sum() + log(amm.pi_H).sum())
                 + ((prior.alpha + sticky) * log(amm.T_X)).sum())


@dataclass(frozen=True)
class EMResult:
    model: AMM
    iterations: int
    converged: bool
    objective: list[float] = field(default_factory=list)  # log p(data) + log prior, per iteration


def fit_em(seqs: list[Sequence], n_features: int, prior: DirichletPrior = DirichletPrior(), *,
           init: AMM | None = None, max_iter: int = 200, tol: float = 1e-7,
           n_subgoals: int = N_SUBGOALS, n_actions: int = N_ACTIONS) -> EMResult:
    """Bayesian AMM learning from partly labelled or unlabelled sequences (MAP-EM).

    Starts from `init`, else from the posterior mean of the labelled part; fully unlabelled data
    needs an `init` that says what the subgoals mean (see KitchenFeatures.landmark_guided_model),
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
    for it in range(1, max_iter + 1):
        counts, loglik = _e_step(model, bt)
        trace.append(loglik + _log_prior(model, prior))
        if len(trace) > 1 and trace[-1] - trace[-2] < tol * n_steps:
            converged = True
            break
        model = posterior_mean(counts, prior)
    return EMResult(model, it, converged, trace)


def filter_beliefs(amm: AMM, seqs: list[Sequence]) -> list[np.ndarray]:
    """P(x_t | f_0..t, a_0..t) per sequence, labels unused: what the robot can know."""
    bt = _Batch.of(seqs, amm.n_features, amm.n_subgoals, amm.n_actions)
    alpha, _ = _forward(amm, _emissions(amm, bt, clamp=False), _transitions(amm, bt))
    return [alpha[n, :len(q)] for n, q in enumerate(seqs)]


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


# --- synthetic AMMs, for recovery checks ---------------------------------------------------------


def random_amm(rng: np.random.Generator, n_features: int, n_subgoals: int = N_SUBGOALS,
               n_actions: int = N_ACTIONS, concentration: float = 0.5, stickiness: float = 8.0) -> AMM:
    """An AMM with Dirichlet-drawn rows; `stickiness` makes subgoals persist, as people's do."""
    X = n_subgoals
    b = rng.dirichlet(np.ones(X))
    pi = rng.dirichlet(np.full(n_actions, concentration), size=(n_features, X))
    base = np.full(X, concentration)
    T = np.stack([rng.dirichlet(base + stickiness * (np.arange(X) == x), size=(n_features, n_actions))
                  for x in range(X)], axis=1)
    return AMM(b, pi, T)


def sample_sequences(amm: AMM, T_F: np.ndarray, n_sequences: int, length: int,
                     rng: np.random.Generator, *, f0: int = 0) -> tuple[list[Sequence], np.ndarray]:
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


# --- kitchen features ----------------------------------------------------------------------------

FEATURE_MAPS = ("position", "position-stage")
DEFAULT_FEATURE_MAP = "position-stage"  # predicts held-out demonstrations better (commplan_study.demos)
N_STAGES = 4  # need-ingredients, have-ingredients, cooked-at-L1, cooked-at-L2 (planner.task)


class KitchenFeatures:
    """The interim feature map g(s) of the kitchen: "position" or "position-stage" (module doc)."""

    def __init__(self, task: KitchenTask, kind: str = DEFAULT_FEATURE_MAP):
        if kind not in FEATURE_MAPS:
            raise ValueError(f"feature map must be one of {', '.join(FEATURE_MAPS)}, got {kind!r}")
        self.task, self.kind = task, kind
        self.n_cells = task.n_cells
        self.n_working = self.n_cells * (N_STAGES if kind == "position-stage" else 1)
        self.finished = self.n_working  # features >= this: "all sandwiches made", one per cell
        self.n_features = self.n_working + self.n_cells
        f = np.arange(self.n_working)
        self.cell_of_feature = f // N_STAGES if kind == "position-stage" else f
        self.of_task_state = self.index(task.human_cell, task.stage(np.arange(task.n_states)))
        self.of_task_state.setflags(write=False)
        self.pantry_cell = task.landmark_cell["L5"]

    def index(self, cell, stage) -> np.ndarray:
        """Feature of (human cell, stage); stage -1 = all sandwiches made."""
        cell, stage = np.asarray(cell), np.asarray(stage)
        f = cell * N_STAGES + stage if self.kind == "position-stage" else cell
        return np.where(stage < 0, self.finished + cell, f).astype(np.int64)

    def at_pantry(self) -> np.ndarray:
        """(n_features,) bool: the feature puts the human at the pantry L5."""
        out = np.zeros(self.n_features, bool)
        out[:self.n_working] = self.cell_of_feature == self.pantry_cell
        return out

    def specify_finished(self, amm: AMM) -> AMM:
        """The specified rows of the finished features: she walks back to the pantry along a
        shortest path (an x step or a y step, evenly, where both shorten it) and waits there; her
        subgoal stays. Not x first: from (3,2) that walks into the arm refilling at L6 (2,2) for
        ever, and the bounds then valued the last refill at -16,500."""
        pi, T = amm.pi_H.copy(), amm.T_X.copy()
        px, py = self.pantry_cell % self.task.nx, self.pantry_cell // self.task.nx
        for cell in range(self.n_cells):
            x, y = cell % self.task.nx, cell // self.task.nx
            # HUMAN_ACTIONS: wait, up (y+1), down (y-1), left (x-1), right (x+1)
            moves = [a for a, go in ((4, x < px), (3, x > px), (1, y < py), (2, y > py)) if go]
            pi[self.finished + cell] = np.eye(N_ACTIONS)[moves or [WAIT]].mean(axis=0)
            T[self.finished + cell] = np.eye(N_SUBGOALS)[:, None, :]
        return AMM(amm.b_x.copy(), pi, T)

    def landmark_guided_model(self, sharpness: float = 2.0, switch: float = 0.05) -> AMM:
        """A hand-made AMM that gives the subgoals their meaning, as EM's start on unlabelled data:
        pi_H moves the hand toward landmark x (softmax of -sharpness * distance after the move,
        waiting at it), and T_X keeps x, or with probability `switch` moves along the task's cycle."""
        task = self.task
        X, A = N_SUBGOALS, N_ACTIONS
        cells = np.arange(self.n_working)
        hx, hy = self.cell_of_feature % task.nx, self.cell_of_feature // task.nx
        nx_ = np.clip(hx[:, None] + HUMAN_MOVES[:, 0], 0, task.nx - 1)  # (F, A)
        ny_ = np.clip(hy[:, None] + HUMAN_MOVES[:, 1], 0, task.ny - 1)
        goals = np.array([task.landmarks[g] for g in comm.SUBGOALS])  # (X, 2)
        d = np.abs(nx_[:, None] - goals[None, :, 0, None]) + np.abs(ny_[:, None] - goals[None, :, 1, None])
        pi = np.empty((self.n_features, X, A))
        pi[cells] = _normalize(np.exp(-sharpness * d))[0]
        T1 = np.zeros((X, X))
        for x, nexts in TASK_SUCCESSORS.items():
            T1[x, x] = 1.0 - switch
            T1[x, list(nexts)] = switch / len(nexts)
        T = np.broadcast_to(T1[None, :, None, :], (self.n_features, X, A, X)).copy()
        pi[self.finished:] = 1.0 / A  # no data reaches them: specify_finished sets them after learning
        return AMM(np.full(X, 1.0 / X), pi, T)


# --- the complete model ----------------------------------------------------------------------------


@dataclass(frozen=True)
class HumanModelParams:
    """Compliance and response of the robot's model (Sec. 6.2, 6.3). p_r, p_t, p_a are the
    paper's values; it gives no figures for p_c1, p_c2 and these defaults are ours. A protocol
    sets them all."""

    p_c1: float = 0.9   # command obeyed (only at the pantry)
    p_c2: float = 0.8   # after inform: avoid the robot's announced subgoal
    p_r: float = 0.9    # responsivity: answers an ask
    p_t: float = 0.9    # the sensed answer is truthful
    p_a: float = 0.01   # volunteers her subgoal unasked, per step

    def __post_init__(self):
        for name in ("p_c1", "p_c2", "p_r", "p_t", "p_a"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")


# s_RC's committed intent (comm.INTENTS: none, L3, L4, L6) as the human subgoal it announces;
# L6 (the refill) is not a subgoal of hers, so it changes nothing
_ANNOUNCED_VALUES = (-1, L3, L4)
_ANNOUNCED_SLOT = np.array([{"L3": 1, "L4": 2}.get(name, 0) for name in comm.INTENTS])  # -> slot
N_CONTEXTS = comm.N_PENDING * len(_ANNOUNCED_VALUES)  # (pending command, announced subgoal)


def comply(M: np.ndarray, pending: int, announced: int, at_pantry: np.ndarray,
           params: HumanModelParams) -> np.ndarray:
    """q_c: the subgoal dynamics M[f, x, x'] = P(x' | x, f) under a communication context.

    - Command (pending station L1/L2, comm.PENDING index 1/2): where she chooses a station, i.e.
      from x = L5, and only at the pantry, she takes the commanded one with p_c1, else her own
      choice. The command lasts in s_RC until she cooks, so one sent early acts when she chooses.
    - Inform (announced L3 or L4): she avoids the robot's subgoal with p_c2: choosing a station
      from L5 she drops, with p_c2, the one whose wrapping station is announced, and from any
      other x she keeps x instead of heading for the announced landmark, with p_c2.
    A command leaves the mass of staying at L5 (her dwell) alone: it changes her choice, not her
    pace. Inform L6 (the refill) is not about her subgoals and changes nothing.
    """
    M = M.copy()
    choice = M[:, L5, [L1, L2]]                       # (F, 2) moves from the pantry to a station
    mass = choice.sum(-1, keepdims=True)
    own = _normalize(choice)[0]                       # her preference
    if announced >= 0:
        avoid = [k for k, wrap in WRAP_OF_STATION.items() if wrap == announced][0]
        moved = params.p_c2 * own[:, avoid]
        own[:, avoid] -= moved
        own[:, 1 - avoid] += moved
    if pending > 0:
        told = np.eye(2)[comm.SUBGOALS.index(comm.PENDING[pending])]  # PENDING: none, L1, L2
        own = np.where(at_pantry[:, None], params.p_c1 * told + (1 - params.p_c1) * own, own)
    # rewrite only the rows a message acts on, so that every other row stays bit-identical
    acts = np.full(len(M), announced >= 0) | (at_pantry if pending > 0 else False)
    M[acts, L5, L1], M[acts, L5, L2] = (mass * own)[acts].T
    if announced >= 0:
        X = M.shape[1]
        others = np.array([x for x in range(X) if x != announced])
        moved = params.p_c2 * M[:, others, announced]
        M[:, others, announced] -= moved
        M[:, others, others] += moved
    return M


class CompleteHumanModel:
    """The human model the POMDP uses: pi_H and T_X for every (s_F, a_RC, s_RC) context, and the
    response model. Feature f = interim feature * N_CONTEXTS + communication context; all queries
    are array lookups over batches.

    A communication context acts on the joint P(a, x' | x, f) = pi_H T_X of the interim model: q_c
    replaces the subgoal marginal P(x' | x, f) and keeps P(a | x, f, x'), so an obeyed command
    also moves her hand toward the commanded station (Sec. 6.2: the indirect influence)."""

    def __init__(self, interim: AMM, features: KitchenFeatures, comm_model: comm.CommModel,
                 params: HumanModelParams = HumanModelParams()):
        if interim.n_features != features.n_features:
            raise ValueError(f"interim model has {interim.n_features} features, the "
                             f"{features.kind!r} map has {features.n_features}")
        self.interim, self.feature_map, self.comm_model, self.params = interim, features, comm_model, params
        F0, X, A = interim.pi_H.shape
        self.n_features = F0 * N_CONTEXTS
        self.b_x0 = interim.b_x.copy()
        J = interim.pi_H[..., None] * interim.T_X                      # (F0, X, A, X')
        marg = J.sum(2)                                                 # (F0, X, X')
        act_given = np.where(marg[:, :, None, :] > 0, J / np.where(marg > 0, marg, 1)[:, :, None, :],
                             interim.pi_H[..., None])                  # P(a | x, f, x')
        pi = np.empty((F0, N_CONTEXTS, X, A))
        T = np.empty((F0, N_CONTEXTS, X, A, X))
        at_pantry = features.at_pantry()
        for pending in range(comm.N_PENDING):
            for j, announced in enumerate(_ANNOUNCED_VALUES):
                c = pending * len(_ANNOUNCED_VALUES) + j
                if pending == 0 and announced < 0:  # silent: the interim model itself
                    pi[:, c], T[:, c] = interim.pi_H, interim.T_X
                    continue
                Mc = comply(marg, pending, announced, at_pantry, params)
                Jc = Mc[:, :, None, :] * act_given
                same = np.all(Mc == marg, axis=-1)[..., None]  # (F0, X, 1): q_c left it alone
                pi[:, c] = np.where(same, interim.pi_H, Jc.sum(-1))
                T[:, c] = np.where(same[..., None], interim.T_X, _normalize(Jc)[0])
        self.pi_H = pi.reshape(self.n_features, X, A)
        self.T_X = T.reshape(self.n_features, X, A, X)
        self.T_px = t_px(self.pi_H, self.T_X)
        _, _, intent, pending = comm_model.decode(np.arange(comm_model.n_states))
        self._context_of_comm_state = (pending * len(_ANNOUNCED_VALUES)
                                       + _ANNOUNCED_SLOT[intent]).astype(np.int64)
        self._feature_of_state = features.of_task_state * N_CONTEXTS
        self._response = self._response_table(params)
        for arr in (self.pi_H, self.T_X, self.T_px, self._response, self.b_x0):
            arr.setflags(write=False)

    @staticmethod
    def _response_table(p: HumanModelParams) -> np.ndarray:
        """R[message + 1, x', u]: P(utterance u | x', a_RC), u = 5 silence (Sec. 6.3)."""
        X = N_SUBGOALS
        eye = np.eye(X)
        unasked = np.concatenate([p.p_a * eye, np.full((X, 1), 1 - p.p_a)], axis=1)
        wrong = (1 - eye) * (1 - p.p_t) / (X - 1)
        asked = np.concatenate([p.p_r * (p.p_t * eye + wrong), np.full((X, 1), 1 - p.p_r)], axis=1)
        R = np.repeat(unasked[None], len(comm.ROBOT_MESSAGES) + 1, axis=0)
        R[comm.ASK + 1] = asked
        return R

    def features(self, s, s_rc_after_message) -> np.ndarray:
        """s_F for task states s (K,) and comm states after this step's message is applied (K,)."""
        return self._feature_of_state[s] + self._context_of_comm_state[s_rc_after_message]

    def context(self, s_rc) -> np.ndarray:
        """The communication context (pending command * 3 + announced subgoal slot) of s_RC."""
        return self._context_of_comm_state[s_rc]

    def response(self, message) -> np.ndarray:
        """P(utterance u | x', a_RC) (K, 5, 6) for messages (K,) (-1 = silence)."""
        return self._response[np.asarray(message) + 1]

    def belief_update(self, b, s, s_rc_after, a_h, utterance, message) -> np.ndarray:
        """Exact Bayes over the subgoals for one step: the belief over x_t (K, 5), the task state s
        and comm state s_rc_after (after the message) at t, the observed a_H and utterance (0..4,
        or 5 / -1 for none) -> the belief over x_{t+1} (K, 5).

        b'(x') ∝ P(u | x', a_RC) sum_x b(x) pi_H(a_H | f, x) T_X(x' | x, f, a_H). Where the model
        gives the observation probability 0 it falls back: first it drops the utterance, then the
        action too (b' = T_px-predicted belief), then the prior b_x0; it never returns NaN."""
        b = np.asarray(b, dtype=float)
        a_h = np.asarray(a_h)
        u = np.asarray(utterance)
        u = np.where(u < 0, NO_UTTERANCE, u)
        f = self.features(s, s_rc_after)
        X = N_SUBGOALS
        w = b * self.pi_H[f, :, a_h]                                   # (K, X)
        Tk = self.T_X[f, :, a_h]                                       # (K, X, X')
        with_action = np.einsum("kx,kxy->ky", w, Tk)
        lik_u = self.response(message)[np.arange(len(f)), :, u]        # (K, X')
        post = with_action * lik_u
        ok = post.sum(-1) > 0
        if not ok.all():
            no_u = with_action
            no_a = np.einsum("kx,kxy->ky", b, self.T_px[f])
            fallback = np.where((no_u.sum(-1) > 0)[:, None], no_u,
                                np.where((no_a.sum(-1) > 0)[:, None], no_a, self.b_x0))
            post = np.where(ok[:, None], post, fallback)
        return _normalize(post)[0]
