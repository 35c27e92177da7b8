"""Generalised mixed models with one random intercept per participant, by maximum likelihood on
adaptive Gauss-Hermite quadrature (:data:`NAGQ` nodes, the default) or the Laplace approximation
(``nagq = 1``, lme4's and ordinal's default), and the Poisson model of a trial's counts:

    count ~ condition + repetition + position + (1 | participant),  log link

lme4's ``glmer(..., family = poisson)`` (checked against it in tests/test_against_r.py). The
counts are the robot's messages (``n_robot_comm``), collisions and, where a table has them, the
steps the arm stood still for her safety (``stop_steps``). A condition whose every count is 0
(Silent sends no message) has no rate to estimate (its log rate is -infinity): it is left out
of that measure's model and the model says so.

The random intercept is integrated in its spherical form, ``u = sigma v`` with ``v ~ N(0, 1)``
(lme4's): the marginal likelihood is then smooth in ``sigma`` through 0, so a boundary fit
(``sigma = 0``, no variance between participants) is a fit like another, not a failure.
``sigma`` is the random intercept's SD on the link scale; the fixed effects' covariance is the
inverse of the negative Hessian of the approximate log-likelihood over (fixed effects, sigma),
as lme4's ``vcov`` of a glmer fit (finite differences, Richardson-extrapolated). Contrasts are
Wald z tests, as glmer's and clmm's summaries give: no small-sample df exists for these models.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import optimize
from scipy.special import gammaln, logsumexp

from analysis import mixed, stats

#: the counts of a trial a Poisson model is fitted to, when the table has them
COUNT_MEASURES = ("n_robot_comm", "collisions", "stop_steps")
#: adaptive Gauss-Hermite nodes (1: the Laplace approximation). With one random intercept the
#: quadrature is cheap and more exact, and R computes it alike at its defaults: R's Laplace
#: finds the modes to a looser tolerance by default (lme4's tolPwrss 1e-7: its SEs up to 2 %
#: off the exact-mode Laplace's; at 1e-10 they are ours; tests/test_against_r.py)
NAGQ = 10
#: Newton on each participant's mode stops when the step is below this (in SD units)
MODE_TOL = 1e-12
MODE_STEPS = 100
#: a Newton step on the mode is at most this long (SD units): the Poisson's exp overshoots
MAX_STEP = 3.0
#: the outer optimiser's gradient tolerance (scipy BFGS, central-difference gradient)
GTOL = 1e-7


class RandomIntercept:
    """The marginal log-likelihood of a model with one random intercept per cluster: ``obs(z)``
    gives each observation's log-likelihood and its first two derivatives in its linear
    predictor's shift ``z = sigma v`` (the model's ``eta`` is inside ``obs``); ``obs(z, False)``
    the log-likelihood alone, for ``z`` of any shape ending in the observations."""

    def __init__(self, codes: np.ndarray, nagq: int = NAGQ):
        if nagq < 1:
            raise ValueError(f"nagq: expected a positive number of nodes, not {nagq}")
        self.codes = np.asarray(codes)
        self.m = int(self.codes.max()) + 1
        self.member = np.zeros((len(self.codes), self.m))
        self.member[np.arange(len(self.codes)), self.codes] = 1.0
        self.nagq = nagq
        nodes, weights = np.polynomial.hermite.hermgauss(nagq)
        self.nodes, self.log_weights = nodes[:, None], (np.log(weights) + nodes**2)[:, None]
        self.v = np.zeros(self.m)  # the last modes: the next call starts there

    def loglik(self, obs, sigma: float) -> float:
        v = self.v.copy()
        for _ in range(MODE_STEPS):
            _, d1, d2 = obs(sigma * v[self.codes])
            g = sigma * (d1 @ self.member) - v
            h = sigma**2 * (d2 @ self.member) - 1.0
            step = np.clip(g / h, -MAX_STEP, MAX_STEP)
            v = v - step
            if not np.all(np.isfinite(v)):
                return -np.inf
            if np.max(np.abs(step)) < MODE_TOL:
                break
        self.v = v
        _, _, d2 = obs(sigma * v[self.codes])
        h = sigma**2 * (d2 @ self.member) - 1.0
        if np.any(h >= 0):
            return -np.inf
        spread = np.sqrt(2.0 / -h)
        vk = v + spread * self.nodes  # (nodes, clusters)
        lk = obs(sigma * vk[:, self.codes], False) @ self.member
        terms = self.log_weights + lk - vk**2 / 2
        per = logsumexp(terms, axis=0) + np.log(spread) - 0.5 * np.log(2 * np.pi)
        return float(per.sum())


class NestedIntercepts:
    """The Laplace approximation of a model with a random intercept per cluster (a participant,
    ``sigma v``) and one per sub-cluster within it (her answers to one questionnaire,
    ``tau w_k``): each cluster's mode of ``(v, w_1..w_K)`` by Newton on its arrow-shaped
    Hessian (``v`` against every ``w_k``, the ``w_k`` apart), solved in closed form through the
    Schur complement, so every cluster is one vectorised step. ``obs`` as for
    :class:`RandomIntercept`."""

    def __init__(self, codes: np.ndarray, sub_codes: np.ndarray):
        self.codes = np.asarray(codes)  # the cluster of each observation
        self.sub = np.asarray(sub_codes)  # its sub-cluster (numbered over all clusters)
        self.m = int(self.codes.max()) + 1
        self.k = int(self.sub.max()) + 1
        parent = np.full(self.k, -1)
        parent[self.sub] = self.codes
        self.parent = parent  # the cluster of each sub-cluster
        self.v, self.w = np.zeros(self.m), np.zeros(self.k)

    def _by(self, codes, values, n):
        return np.bincount(codes, values, n)

    def _parts(self, obs, sigma, tau, v, w):
        z = sigma * v[self.codes] + tau * w[self.sub]
        ll, d1, d2 = obs(z)
        gv = sigma * self._by(self.codes, d1, self.m) - v
        gw = tau * self._by(self.sub, d1, self.k) - w
        s2 = self._by(self.sub, d2, self.k)  # per sub-cluster
        hvv = sigma**2 * self._by(self.codes, d2, self.m) - 1.0
        hvw = sigma * tau * s2
        hww = tau**2 * s2 - 1.0
        schur = hvv - self._by(self.parent, hvw**2 / hww, self.m)
        return ll, gv, gw, hvw, hww, schur

    def loglik(self, obs, sigma: float, tau: float) -> float:
        v, w = self.v.copy(), self.w.copy()
        for _ in range(MODE_STEPS):
            _, gv, gw, hvw, hww, schur = self._parts(obs, sigma, tau, v, w)
            dv = (gv - self._by(self.parent, hvw * gw / hww, self.m)) / schur
            dw = (gw - hvw * dv[self.parent]) / hww
            dv, dw = np.clip(dv, -MAX_STEP, MAX_STEP), np.clip(dw, -MAX_STEP, MAX_STEP)
            v, w = v - dv, w - dw
            if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
                return -np.inf
            if max(np.max(np.abs(dv)), np.max(np.abs(dw))) < MODE_TOL:
                break
        self.v, self.w = v, w
        ll, _, _, _, hww, schur = self._parts(obs, sigma, tau, v, w)
        if np.any(hww >= 0) or np.any(schur >= 0):
            return -np.inf
        # log det(-H) of each cluster: its Schur complement times its sub-clusters' diagonal
        logdet = np.log(-schur) + self._by(self.parent, np.log(-hww), self.m)
        f = self._by(self.codes, ll, self.m) - v**2 / 2 - self._by(self.parent, w**2, self.m) / 2
        return float(np.sum(f - logdet / 2))


def numeric_gradient(f, x: np.ndarray, step: float = 1e-5) -> np.ndarray:
    g = np.empty_like(x)
    for i in range(len(x)):
        h = step * max(1.0, abs(x[i]))
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (f(x + e) - f(x - e)) / (2 * h)
    return g


def numeric_hessian(f, x: np.ndarray, step: float = 1e-3, richardson: bool = True) -> np.ndarray:
    """Central second differences at steps ``h`` and ``h / 2``, Richardson-extrapolated (or at
    ``h / 2`` alone)."""

    def at(scale):
        n = len(x)
        hs = np.array([scale * max(1.0, abs(v)) for v in x])
        f0 = f(x)
        out = np.empty((n, n))
        for i in range(n):
            ei = np.zeros(n)
            ei[i] = hs[i]
            out[i, i] = (f(x + ei) - 2 * f0 + f(x - ei)) / hs[i] ** 2
            for j in range(i):
                ej = np.zeros(n)
                ej[j] = hs[j]
                out[i, j] = out[j, i] = (
                    f(x + ei + ej) - f(x + ei - ej) - f(x - ei + ej) + f(x - ei - ej)
                ) / (4 * hs[i] * hs[j])
        return out

    if not richardson:
        return at(step / 2)
    return (4 * at(step / 2) - at(step)) / 3


def maximise(negll, start: np.ndarray) -> tuple[np.ndarray, bool, str]:
    """BFGS on a central-difference gradient, then at most :data:`POLISH` Newton steps on a
    numeric Hessian (BFGS alone stops in the 5th digit); the optimum and whether it converged
    (the largest gradient below :data:`GRADIENT_OK`)."""
    res = optimize.minimize(
        negll,
        start,
        jac=lambda x: numeric_gradient(negll, x),
        method="BFGS",
        options={"gtol": GTOL, "maxiter": 1000},
    )
    x, message = res.x, str(res.message)
    g = numeric_gradient(negll, x)
    for _ in range(POLISH):
        if np.max(np.abs(g)) < 1e-9:
            break
        try:
            step = np.linalg.solve(numeric_hessian(negll, x, richardson=False), g)
        except np.linalg.LinAlgError:
            break
        if not negll(x - step) <= negll(x) + 1e-12:
            break
        x = x - step
        g = numeric_gradient(negll, x)
    converged = bool(np.all(np.isfinite(x)) and np.max(np.abs(g)) < GRADIENT_OK)
    return x, converged, message


#: Newton steps after BFGS; the largest gradient of a converged fit
POLISH = 3
GRADIENT_OK = 1e-4


@dataclass
class GlmmFit:
    names: list[str]
    params: np.ndarray  # the fixed effects (log rate ratios)
    cov: np.ndarray  # their covariance (the inverse negative Hessian's block)
    sigma: float  # the random intercept's SD (log scale)
    loglik: float
    converged: bool
    nagq: int
    n_obs: int
    n_groups: int
    tau: float | None = None  # the trials' SD (log scale) of an observation-level effect

    @property
    def boundary(self) -> bool:
        return self.sigma < 1e-4

    @property
    def se(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))


def poisson_obs(y: np.ndarray, eta: np.ndarray):
    const = gammaln(y + 1)

    def obs(z, full=True):
        lp = eta + z
        mu = np.exp(lp)
        ll = y * lp - mu - const
        return (ll, y - mu, -mu) if full else ll

    return obs


def fit_poisson(
    counts, exog, groups, names: list[str], nagq: int = NAGQ, per_trial: bool = False
) -> GlmmFit:
    """The Poisson GLMM ``log E[y] = X beta + sigma v_group``, ``v ~ N(0, 1)``; with
    ``per_trial`` also ``+ tau w_trial``, an observation-level random effect (Harrison 2014:
    the Poisson-lognormal model of overdispersed counts, glmer's ``(1 | trial)``), by Laplace
    (``nagq`` is then 1)."""
    y = np.asarray(counts, dtype=float)
    x = np.asarray(exog, dtype=float)
    codes = pd.factorize(np.asarray(groups))[0]
    if per_trial:
        nagq = 1
        ri = NestedIntercepts(codes, np.arange(len(y)))
    else:
        ri = RandomIntercept(codes, nagq)
    k = x.shape[1]

    def negll(par):
        value = ri.loglik(poisson_obs(y, x @ par[:k]), *par[k:])
        return -value if np.isfinite(value) else 1e300

    # the GLM (sigma = 0) as the start, then SDs of one half on the log scale
    start_beta, *_ = np.linalg.lstsq(x, np.log(y + 0.5), rcond=None)
    par, converged, _ = maximise(
        negll, np.concatenate((start_beta, [0.5] * (2 if per_trial else 1)))
    )
    par[k:] = np.abs(par[k:])  # the likelihood is even in each SD
    hess = numeric_hessian(negll, par)
    cov = _inverse(hess)[:k, :k]
    return GlmmFit(
        names=list(names),
        params=par[:k],
        cov=cov,
        sigma=float(par[k]),
        loglik=-negll(par),
        converged=converged and bool(np.all(np.isfinite(cov))),
        nagq=nagq,
        n_obs=len(y),
        n_groups=ri.m,
        tau=float(par[k + 1]) if per_trial else None,
    )


def _inverse(hess: np.ndarray) -> np.ndarray:
    """The inverse of a negative log-likelihood's Hessian; a non-positive-definite one (no
    curvature in some direction, as at a boundary) gives NaN rather than a number."""
    try:
        np.linalg.cholesky(hess)
    except np.linalg.LinAlgError:
        return np.full_like(hess, np.nan)
    return np.linalg.inv(hess)


@dataclass
class CountResult:
    measure: str
    formula: str
    dropped: list[str]  # terms and conditions left out, with why
    conditions: list[str]  # those modelled
    fit: GlmmFit
    fixed: pd.DataFrame  # term, estimate, se, z, p, ci_low, ci_high, rate_ratio
    contrasts: pd.DataFrame  # hypothesis, a, b, estimate (log rate ratio), ..., p_holm
    means: pd.DataFrame = field(default_factory=pd.DataFrame)  # condition, rate [CI]
    dispersion: float = float("nan")  # Pearson chi^2 / residual df: > 1 is overdispersion
    # overdispersed (dispersion > OVERDISPERSED): the model with a random effect per trial too
    per_trial: CountResult | None = None

    def to_json(self) -> dict:
        f = self.fit
        return {
            "model": "Poisson GLMM, log link, participant random intercept",
            "formula": self.formula,
            "dropped": self.dropped,
            "conditions": self.conditions,
            "n_trials": f.n_obs,
            "n_participants": f.n_groups,
            "fixed": self.fixed.to_dict("records"),
            "contrasts": self.contrasts.to_dict("records"),
            "means": self.means.to_dict("records"),
            "participant_sd": f.sigma,
            "participant_variance": f.sigma**2,
            "loglik": f.loglik,
            "nagq": f.nagq,
            "approximation": approximation(f.nagq),
            "converged": f.converged,
            "boundary": f.boundary,
            "dispersion": self.dispersion,
            "trial_sd": f.tau,
            "overdispersed": None if self.per_trial is None else self.per_trial.to_json(),
            "test": "Wald z",
        }

    def summary(self) -> str:
        f = self.fit
        state = "converged" if f.converged else "did NOT converge"
        line = f"Poisson GLMM ({approximation(f.nagq)}) {state}; participant SD {f.sigma:.4g}"
        if f.tau is not None:
            line += f", trial SD {f.tau:.4g}"
        line += f" (log scale); {f.n_obs} trials, {f.n_groups} participants"
        if f.tau is None:
            line += f"; Pearson dispersion {self.dispersion:.2f}"
            if self.dispersion > OVERDISPERSED:
                line += " (overdispersed: these SEs are too small; the model with a random "
                line += "effect per trial follows)"
        return line + "; Wald z tests"


def approximation(nagq: int) -> str:
    return "Laplace" if nagq == 1 else f"adaptive Gauss-Hermite, {nagq} nodes"


def _wald_row(estimate: float, se: float) -> dict:
    r = mixed.wald(estimate, se)
    r["rate_ratio"] = float(np.exp(estimate))
    return r


#: a Pearson dispersion above this is overdispersion: the Poisson SEs are too small, and the
#: model with an observation-level random effect is fitted beside it (Harrison 2014)
OVERDISPERSED = 1.5


def counts(
    table: pd.DataFrame,
    measure: str,
    conditions: list[str],
    nagq: int = NAGQ,
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> CountResult:
    """The Poisson GLMM of ``measure`` (a count per trial) on every trial of ``table`` that has
    it; when its Pearson dispersion exceeds :data:`OVERDISPERSED`, also the Poisson-lognormal
    model (an observation-level random effect, ``per_trial``). Raises ``ValueError`` when it
    cannot be fitted (fewer than two conditions with a count above 0, a count that is not a
    non-negative integer). Its contrasts: ``hypotheses`` (a protocol's) among the conditions
    kept, the others named in ``dropped`` (None: `mixed.contrasts_to_test`'s)."""
    d = table.loc[table["condition"].isin(conditions)].dropna(subset=[measure])
    values = d[measure].to_numpy(float)
    if np.any(values < 0) or np.any(values != np.round(values)):
        raise ValueError(f"{measure}: not a count (a negative or fractional value)")
    zero = [c for c in conditions if (d.loc[d["condition"] == c, measure] == 0).all()]
    kept = [c for c in conditions if c not in zero]
    dropped = [f"condition {c} (every count 0: no rate to estimate)" for c in zero]
    if len(kept) < 2:
        raise ValueError(
            f"{measure}: {len(kept)} condition(s) with a count above 0; a model needs two"
        )
    d, x, names, more, at = mixed.design(d, measure, kept)
    more += mixed.untested(kept, hypotheses)
    res = _count_result(d, x, names, dropped + more, at, measure, kept, nagq, False, hypotheses)
    if res.dispersion > OVERDISPERSED:
        res.per_trial = _count_result(
            d, x, names, dropped + more, at, measure, kept, 1, True, hypotheses
        )
    return res


def _count_result(
    d, x, names, dropped, at, measure, kept, nagq, per_trial, hypotheses
) -> CountResult:
    y = d[measure].to_numpy(float)
    groups = d["participant"].astype(str)
    fit = fit_poisson(y, x, groups, names, nagq, per_trial)
    fixed = pd.DataFrame(
        [{"term": n, **_wald_row(b, s)} for n, b, s in zip(names, fit.params, fit.se)]
    )
    rows = []
    for name, (a, b) in mixed.contrasts_to_test(kept, hypotheses).items():
        w = np.zeros(len(names))
        for level, sign in ((a, 1.0), (b, -1.0)):
            if level != kept[0]:
                w[names.index(f"condition[{level}]")] += sign
        rows.append(
            {
                "hypothesis": name,
                "a": a,
                "b": b,
                **_wald_row(w @ fit.params, np.sqrt(w @ fit.cov @ w)),
            }
        )
    # columns named even without a row (no hypothesis testable among the conditions kept)
    contrasts = pd.DataFrame(rows, columns=["hypothesis", "a", "b", *_wald_row(0.0, 1.0)])
    contrasts["p_holm"] = stats.holm(contrasts["p"].to_numpy(float))
    # the rate of a typical participant (v = 0) per condition, covariates as the LMM's means
    base = np.zeros(len(names))
    base[0] = 1.0
    reps = [i for i, n in enumerate(names) if n.startswith("repetition[")]
    base[reps] = 1.0 / (len(reps) + 1)
    if "position" in names:
        base[names.index("position")] = at["position"]
    means = []
    for c in kept:
        w = base.copy()
        if c != kept[0]:
            w[names.index(f"condition[{c}]")] = 1.0
        r = mixed.wald(w @ fit.params, np.sqrt(w @ fit.cov @ w))
        means.append(
            {
                "condition": c,
                "rate": float(np.exp(r["estimate"])),
                "ci_low": float(np.exp(r["ci_low"])),
                "ci_high": float(np.exp(r["ci_high"])),
            }
        )
    dispersion = float("nan")
    if not per_trial:
        # Pearson chi^2 over the residual df at the conditional modes (Bolker's check)
        codes = pd.factorize(groups)[0]
        ri = RandomIntercept(codes, nagq)
        ri.loglik(poisson_obs(y, x @ fit.params), fit.sigma)
        mu = np.exp(x @ fit.params + fit.sigma * ri.v[codes])
        resid_df = len(y) - len(names) - 1
        if resid_df > 0:
            dispersion = float(np.sum((y - mu) ** 2 / mu) / resid_df)
    formula = (
        f"{measure} ~ condition"
        + "".join(
            f" + {t}" for t in ("repetition", "position") if any(n.startswith(t) for n in names)
        )
        + " + (1 | participant)"
        + (" + (1 | trial)" if per_trial else "")
        + ", poisson"
    )
    return CountResult(
        measure=measure,
        formula=formula,
        dropped=dropped,
        conditions=kept,
        fit=fit,
        fixed=fixed,
        contrasts=contrasts,
        means=pd.DataFrame(means),
        dispersion=dispersion,
    )


__all__ = [
    "RandomIntercept",
    "NestedIntercepts",
    "fit_poisson",
    "counts",
    "CountResult",
    "GlmmFit",
    "COUNT_MEASURES",
    "NAGQ",
    "maximise",
    "numeric_hessian",
]
