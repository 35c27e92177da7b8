"""The linear mixed model of a within-subject study, on the trial level (every repetition):

    measure ~ condition + repetition + position + (1 | participant)        (REML)

``condition`` is treatment-coded against the first condition (Silent), ``repetition`` is a factor
(the first repetition the reference), ``position`` (the trial's place in the session, training
first) is linear, and each participant has a random intercept. It is lme4's
``lmer(measure ~ condition + factor(repetition) + position + (1 | participant), REML = TRUE)``;
statsmodels' ``MixedLM`` fits it (checked against lme4's published fits in
tests/test_analysis_mixed.py).

Every analysable trial is in the model (trials missing at random leave the estimates unbiased),
not only the rank tests' complete-case participants: a participant who lacks a condition still
informs the others' contrasts through her intercept.

Reported: the fixed effects (estimate, SE, df, t, p, 95% interval), t tests of the hypotheses'
contrasts (a protocol's, given as ``hypotheses``; without them, a table read alone, the paper's H1:
CommPlan - Silent, H2: CommPlan - Hand-crafted, and for other conditions the last one against each
earlier one, named so), the model-based mean of each condition (emmeans' way: repetitions
weighted equally, position at its mean over the analysed trials), the variance components, the
REML log-likelihood and whether the optimiser converged. The t tests' denominator degrees of
freedom are Satterthwaite's (lmerTest's default, :func:`satterthwaite`) or Kenward-Roger's
(pbkrtest's, :func:`kenward_roger`: the small-sample adjusted covariance and its df), computed
here, in Python, as those packages do (checked against R in tests/test_against_r.py).

A term that the data cannot estimate is left out and the formula says so: ``repetition`` with
one repetition, ``position`` without positions or when it is collinear with the other terms.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats as _sps

from analysis import bootstrap, stats
from analysis.trials import PAPER_CONDITIONS

#: level of the Wald intervals: that of every interval of the analysis
LEVEL = bootstrap.LEVEL
#: the paper's hypotheses (Sec. 8): CommPlan's shared reward higher than Silent's (H1) and than
#: Hand-crafted's (H2); a protocol's `[hypotheses]` (commplan_study.design.hypotheses) is built on
#: them and, when a study is analysed, passed in as ``hypotheses``
HYPOTHESES = {"H1": ("CommPlan", "Silent"), "H2": ("CommPlan", "Hand-crafted")}
#: a random-intercept variance below this share of the residual variance is at the boundary (0):
#: the fit is then the OLS fit and the participants' variance is not identified
BOUNDARY = 1e-6
#: the denominator degrees of freedom of the t tests, as lmerTest names them; the first is the default
DDF = ("Satterthwaite", "Kenward-Roger")
#: lmerTest's tolerance: eigenvalues of the variance parameters' Hessian below it are dropped
#: (a pseudo-inverse), as at a boundary fit
EIGEN_TOL = 1e-8
#: optimisers tried in turn until one converges; statsmodels' BFGS reaches lme4's digits
#: (tests), Powell then BFGS rescues fits at the boundary
OPTIMISERS = (("bfgs",), ("powell", "bfgs"))
GTOL = 1e-8


@dataclass
class RemlFit:
    """A random-intercept REML fit: the fixed effects and their covariance, the variances."""

    names: list[str]
    params: np.ndarray
    cov: np.ndarray  # covariance of the fixed effects (lme4's vcov)
    var_group: float  # random-intercept variance (lme4's VarCorr, the group's)
    scale: float  # residual variance (lme4's sigma^2)
    llf: float  # REML log-likelihood (lme4's logLik(REML = TRUE))
    converged: bool
    optimiser: str
    n_obs: int
    n_groups: int
    # the data, for the degrees of freedom (field order: what the fit was given)
    exog: np.ndarray = field(default=None, repr=False)
    endog: np.ndarray = field(default=None, repr=False)
    groups: np.ndarray = field(default=None, repr=False)

    @property
    def boundary(self) -> bool:
        return self.var_group <= BOUNDARY * self.scale

    @property
    def se(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))


def fit_reml(endog, exog, groups, names: list[str]) -> RemlFit:
    """REML fit of ``endog = exog beta + u_group + e`` (one random intercept per group)."""
    from statsmodels.regression.mixed_linear_model import MixedLM

    endog = np.asarray(endog, dtype=float)
    exog = np.asarray(exog, dtype=float)
    model = MixedLM(endog, exog, np.asarray(groups))
    fit, used = None, ""
    for methods in OPTIMISERS:
        with warnings.catch_warnings():
            # a boundary fit warns; it is reported through `converged` and `boundary`
            warnings.simplefilter("ignore")
            try:
                candidate = model.fit(reml=True, method=list(methods), gtol=GTOL)
            except (np.linalg.LinAlgError, ValueError):
                continue
        if fit is None or candidate.converged:
            fit, used = candidate, "+".join(methods)
        if candidate.converged:
            break
    if fit is None:
        raise np.linalg.LinAlgError("the mixed model could not be fitted")
    if not float(fit.scale) > 1e-12 * max(1.0, float(np.var(endog))):
        # every value an exact function of the fixed effects (a constructed table): no
        # residual variance, so no standard error and no test
        raise np.linalg.LinAlgError("no residual variance (the values fit the design exactly)")
    var_group = max(float(np.asarray(fit.cov_re).ravel()[0]), 0.0)  # already times scale
    return RemlFit(
        names=list(names),
        params=np.asarray(fit.fe_params, dtype=float),
        cov=gls_cov(exog, np.asarray(groups), var_group, float(fit.scale)),
        var_group=var_group,
        scale=float(fit.scale),
        llf=float(fit.llf),
        converged=bool(fit.converged),
        optimiser=used,
        n_obs=len(endog),
        n_groups=int(pd.unique(np.asarray(groups)).size),
        exog=exog,
        endog=endog,
        groups=np.asarray(groups),
    )


def gls_cov(exog: np.ndarray, groups: np.ndarray, var_group: float, scale: float) -> np.ndarray:
    """``(X' V^-1 X)^-1`` at the estimated variances, lme4's ``vcov``: per group
    ``V_i^-1 = (I - g / (1 + n_i g) J) / scale`` with ``g = var_group / scale``. (statsmodels'
    ``cov_params`` inverts the Hessian over the variances too, which differs from lme4 in the
    third digit.)"""
    g = var_group / scale
    info = exog.T @ exog
    for level in pd.unique(groups):
        rows = exog[groups == level]
        s = rows.sum(axis=0)
        info -= g / (1 + len(rows) * g) * np.outer(s, s)
    return scale * np.linalg.inv(info)


class _Blocks:
    """The marginal covariance of a random-intercept fit, participant by participant, and the
    sums the df methods need of it. ``V`` is block-diagonal, ``V_g = scale I + var_group J``
    (``J`` all ones), and so is every derivative of it, each block ``a I + b J``: a matrix of
    this kind is given as the pair ``(a, b)``. With ``W = V^-1``, the fixed effects' covariance
    ``C = (X'WX)^-1`` and the REML projection ``P = W - W X C X' W``, every trace and quadratic
    form in ``P`` reduces to sums over the blocks and ``p x p`` products, so the memory is that
    of the data (a dense ``P`` of 10,000 trials would be 800 MB)."""

    def __init__(self, fit: RemlFit):
        codes = pd.factorize(fit.groups)[0]
        self.blocks = []
        for g in range(codes.max() + 1):
            rows = codes == g
            n = int(rows.sum())
            w = np.linalg.inv(fit.scale * np.eye(n) + fit.var_group * np.ones((n, n)))
            self.blocks.append((fit.exog[rows], fit.endog[rows], w, n))
        self.c = np.linalg.inv(sum(x.T @ w @ x for x, _, w, _ in self.blocks))
        beta = self.c @ sum(x.T @ w @ y for x, y, w, _ in self.blocks)
        self.r = [w @ (y - x @ beta) for x, y, w, _ in self.blocks]  # the blocks of P y

    @staticmethod
    def _m(ab, n):
        return ab[0] * np.eye(n) + ab[1] * np.ones((n, n))

    def xax(self, a) -> np.ndarray:
        """``X' W A W X``."""
        return sum(x.T @ w @ self._m(a, n) @ w @ x for x, _, w, n in self.blocks)

    def xabx(self, a, b) -> np.ndarray:
        """``X' W A W B W X``."""
        return sum(
            x.T @ w @ self._m(a, n) @ w @ self._m(b, n) @ w @ x for x, _, w, n in self.blocks
        )

    def tr_pa(self, a) -> float:
        """``tr(P A) = tr(W A) - tr(C X'WAWX)``."""
        own = sum(np.trace(w @ self._m(a, n)) for _, _, w, n in self.blocks)
        return float(own - np.sum(self.c * self.xax(a)))

    def tr_papb(self, a, b) -> float:
        """``tr(P A P B) = tr(WAWB) - 2 tr(C X'WBWAWX) + tr(C X'WAWX C X'WBWX)``."""
        own = sum(np.trace(w @ self._m(a, n) @ w @ self._m(b, n)) for _, _, w, n in self.blocks)
        return float(
            own
            - 2 * np.trace(self.c @ self.xabx(b, a))
            + np.trace(self.c @ self.xax(a) @ self.c @ self.xax(b))
        )

    def rar(self, a) -> float:
        """``y'P A P y``."""
        return float(sum(r @ self._m(a, n) @ r for r, (_, _, _, n) in zip(self.r, self.blocks)))

    def rapbr(self, a, b) -> float:
        """``y'P A P B P y = (A r)' W (B r) - (X'W A r)' C (X'W B r)``, ``r = P y``."""
        ar = [self._m(a, n) @ r for r, (_, _, _, n) in zip(self.r, self.blocks)]
        br = [self._m(b, n) @ r for r, (_, _, _, n) in zip(self.r, self.blocks)]
        own = sum(u @ w @ v for u, v, (_, _, w, _) in zip(ar, br, self.blocks))
        xa = sum(x.T @ w @ u for u, (x, _, w, _) in zip(ar, self.blocks))
        xb = sum(x.T @ w @ v for v, (x, _, w, _) in zip(br, self.blocks))
        return float(own - xa @ self.c @ xb)


def satterthwaite(fit: RemlFit) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """lmerTest's ingredients of Satterthwaite's df: the covariance ``C`` of the fixed effects, its
    derivatives in the variance parameters ``(theta, sigma)`` (lme4's: ``theta`` the participant
    SD over the residual SD, ``sigma`` the residual SD) and the asymptotic covariance of those
    parameters, twice the (pseudo-)inverse of the REML deviance's Hessian. lmerTest
    differentiates numerically; here the derivatives are exact: with
    ``V = sigma^2 (I + theta^2 ZZ')`` and ``P`` the REML projection, the Hessian of
    ``-2 log L`` is ``tr(P V_ij) - tr(P V_i P V_j) + 2 y'P V_i P V_j P y - y'P V_ij P y``."""
    b = _Blocks(fit)
    sigma = np.sqrt(fit.scale)
    theta = np.sqrt(fit.var_group / fit.scale)
    dv = [(0.0, 2 * theta * sigma**2), (2 * sigma, 2 * sigma * theta**2)]
    d2v = [
        [(0.0, 2 * sigma**2), (0.0, 4 * theta * sigma)],
        [(0.0, 4 * theta * sigma), (2.0, 2 * theta**2)],
    ]
    hess = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            hess[i, j] = (
                b.tr_pa(d2v[i][j])
                - b.tr_papb(dv[i], dv[j])
                + 2 * b.rapbr(dv[i], dv[j])
                - b.rar(d2v[i][j])
            )
    values, vectors = np.linalg.eigh(hess)
    keep = values > EIGEN_TOL
    a = 2 * (vectors[:, keep] / values[keep]) @ vectors[:, keep].T
    jac = [b.c @ b.xax(d) @ b.c for d in dv]
    return b.c, jac, a


def satterthwaite_df(weights: np.ndarray, cov, jac, a) -> float:
    """``2 (L C L')^2 / (g' A g)``, ``g`` the gradient of ``L C L'`` (lmerTest's contest1D)."""
    var = weights @ cov @ weights
    g = np.array([weights @ j @ weights for j in jac])
    denom = g @ a @ g
    return float(2 * var**2 / denom) if denom > 0 else float("inf")


def kenward_roger(fit: RemlFit) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """pbkrtest's ``vcovAdj``: the Kenward-Roger adjusted covariance of the fixed effects
    ``Phi_A = Phi + 2 Phi U Phi`` with ``U = sum_ij W_ij (Q_ij - P_i Phi P_j)``, in the
    variance parameters ``(var_group, scale)`` (``V`` linear in them, so no second-derivative
    term), ``P_i = -X'V^-1 G_i V^-1 X``, ``Q_ij = X'V^-1 G_i V^-1 G_j V^-1 X``, ``W`` twice the
    inverse of the expected REML information ``tr(P G_i P G_j)``; also ``P_i`` and ``W``, for
    :func:`kenward_roger_df`."""
    b = _Blocks(fit)
    phi = b.c
    gs = [(0.0, 1.0), (1.0, 0.0)]  # d V / d var_group = J, d V / d scale = I
    pp = [-b.xax(g) for g in gs]
    qq = [[b.xabx(gi, gj) for gj in gs] for gi in gs]
    info = np.array([[b.tr_papb(gi, gj) for gj in gs] for gi in gs])
    singular = min(abs(np.linalg.eigvalsh(info))) <= 1e-10
    w = 2 * (np.linalg.pinv(info) if singular else np.linalg.inv(info))
    u = sum(w[i, j] * (qq[i][j] - pp[i] @ phi @ pp[j]) for i in range(2) for j in range(2))
    return phi + 2 * phi @ u @ phi, pp, w


def kenward_roger_df(weights: np.ndarray, phi: np.ndarray, pp, w) -> float:
    """pbkrtest's ``Lb_ddf`` for one contrast ``L`` (q = 1): the df of Kenward and Roger (1997)
    from ``Theta = L'(L Phi L')^-1 L``, ``A1``, ``A2`` (``Phi`` the unadjusted covariance)."""
    lv = weights[None, :]
    theta = lv.T @ np.linalg.inv(lv @ phi @ lv.T) @ lv
    u = [theta @ phi @ p @ phi for p in pp]
    a1 = sum(w[i, j] * np.trace(u[i]) * np.trace(u[j]) for i in range(2) for j in range(2))
    a2 = sum(w[i, j] * np.sum(u[i] * u[j].T) for i in range(2) for j in range(2))
    q = 1
    b = (a1 + 6 * a2) / (2 * q)
    g = ((q + 1) * a1 - (q + 4) * a2) / ((q + 2) * a2)
    c1 = g / (3 * q + 2 * (1 - g))
    c2 = (q - g) / (3 * q + 2 * (1 - g))
    c3 = (q + 2 - g) / (3 * q + 2 * (1 - g))
    v0 = 1 + c1 * b
    v0 = 0.0 if abs(v0) < 1e-10 else v0
    v1, v2 = 1 - c2 * b, 1 - c3 * b
    ratio = 1.0 if abs(1 - a2 / q) < 1e-14 and abs(v1) < 1e-14 else (1 - a2 / q) / v1
    rho = ratio**2 * v0 / v2 / q
    return float(4 + (q + 2) / (q * rho - 1))


class Tests:
    """The t tests of linear combinations of a fit's fixed effects under one df method."""

    def __init__(self, fit: RemlFit, ddf: str = DDF[0]):
        if ddf not in DDF:
            raise ValueError(f"ddf: expected one of {', '.join(DDF)}, not {ddf!r}")
        self.fit, self.ddf = fit, ddf
        if ddf == "Satterthwaite":
            self.cov, self._jac, self._a = satterthwaite(fit)
        else:
            self._phi = gls_cov(fit.exog, fit.groups, fit.var_group, fit.scale)
            self.cov, self._pp, self._w = kenward_roger(fit)

    def df(self, weights: np.ndarray) -> float:
        if self.ddf == "Satterthwaite":
            return satterthwaite_df(weights, self.cov, self._jac, self._a)
        return kenward_roger_df(weights, self._phi, self._pp, self._w)

    def test(self, weights: np.ndarray) -> dict:
        """t test of ``weights . beta`` with its df and :data:`LEVEL` interval."""
        weights = np.asarray(weights, dtype=float)
        estimate = float(weights @ self.fit.params)
        se = float(np.sqrt(weights @ self.cov @ weights))
        return t_test(estimate, se, self.df(weights))


def t_test(estimate: float, se: float, df: float) -> dict:
    """t, two-sided p and the :data:`LEVEL` interval of an estimate with ``df`` degrees of
    freedom (lmerTest's contest1D)."""
    t = estimate / se if se > 0 else float("nan")
    q = _sps.t.ppf(0.5 + LEVEL / 2, df)
    p = float(2 * _sps.t.sf(abs(t), df)) if np.isfinite(t) else float("nan")
    return {
        "estimate": float(estimate),
        "se": float(se),
        "df": float(df),
        "t": float(t),
        "p": p,
        "ci_low": float(estimate - q * se),
        "ci_high": float(estimate + q * se),
    }


def wald(estimate: float, se: float) -> dict:
    """Wald z, two-sided p and the :data:`LEVEL` interval of an estimate."""
    z = estimate / se if se > 0 else float("nan")
    q = _sps.norm.ppf(0.5 + LEVEL / 2)
    p = float(2 * _sps.norm.sf(abs(z))) if np.isfinite(z) else float("nan")
    return {
        "estimate": float(estimate),
        "se": float(se),
        "z": float(z),
        "p": p,
        "ci_low": float(estimate - q * se),
        "ci_high": float(estimate + q * se),
    }


@dataclass
class LmmResult:
    measure: str
    formula: str
    dropped: list[str]  # terms the data could not estimate, with why
    fit: RemlFit
    fixed: pd.DataFrame  # term, estimate, se, df, t, p, ci_low, ci_high
    contrasts: pd.DataFrame  # hypothesis, a, b, estimate, se, df, t, p, p_holm, ci_low, ci_high
    means: pd.DataFrame  # condition, estimate (the model-based mean), se, df, ci_low, ci_high
    at: dict = field(default_factory=dict)  # where the means are taken (position, repetitions)
    ddf: str = DDF[0]  # the t tests' degrees of freedom: Satterthwaite or Kenward-Roger
    # TOST of each contrast against the measure's margin (analysis.equivalence), if one is given
    equivalence: pd.DataFrame | None = None

    @property
    def icc(self) -> float:
        total = self.fit.var_group + self.fit.scale
        return self.fit.var_group / total if total > 0 else float("nan")

    def convergence(self) -> str:
        """One line: the optimiser, whether it converged, a boundary fit, the variances."""
        f = self.fit
        state = "converged" if f.converged else "did NOT converge (estimates unreliable)"
        line = (
            f"REML fit by {f.optimiser} {state}; participant variance {f.var_group:.4g}, "
            f"residual variance {f.scale:.4g}, ICC {self.icc:.3f}, REML log-likelihood "
            f"{f.llf:.2f}; {f.n_obs} trials, {f.n_groups} participants; t tests with "
            f"{self.ddf} df"
        )
        if f.boundary:
            line += (
                "; the participant variance is at the boundary (0): the fixed effects "
                "are those of OLS"
            )
        return line

    def to_json(self) -> dict:
        f = self.fit
        doc = {
            "formula": self.formula,
            "dropped": self.dropped,
            "n_trials": f.n_obs,
            "n_participants": f.n_groups,
            "fixed": self.fixed.to_dict("records"),
            "contrasts": self.contrasts.to_dict("records"),
            "means": self.means.to_dict("records"),
            "means_at": self.at,
            "variance": {"participant": f.var_group, "residual": f.scale, "icc": self.icc},
            "reml_loglik": f.llf,
            "converged": f.converged,
            "boundary": f.boundary,
            "optimiser": f.optimiser,
            "test": f"t, {self.ddf} df",
            "ddf": self.ddf,
            "level": LEVEL,
            "convergence": self.convergence(),
        }
        if self.equivalence is not None:
            doc["equivalence"] = self.equivalence.to_dict("records")
        return doc


def contrasts_to_test(
    conditions: list[str], declared: dict[str, tuple[str, str]] | None = None
) -> dict[str, tuple[str, str]]:
    """The contrasts to test. ``declared`` (a protocol's hypotheses, {name: (A, B)}): each one
    whose two conditions are among ``conditions`` (:func:`untested` names the others), whatever
    the number of conditions. Without it (a table read alone): the paper's H1 and H2 for its
    conditions, otherwise the last condition against each earlier one (named ``last - other``)."""
    if declared is not None:
        return {n: (a, b) for n, (a, b) in declared.items() if {a, b} <= set(conditions)}
    if set(conditions) == set(PAPER_CONDITIONS):
        return dict(HYPOTHESES)
    last = conditions[-1]
    return {f"{last} - {c}": (last, c) for c in conditions[:-1]}


def untested(conditions: list[str], declared: dict[str, tuple[str, str]] | None) -> list[str]:
    """The declared hypotheses a model of ``conditions`` cannot test, each with why."""
    return [
        f"{n} ({', '.join(c for c in (a, b) if c not in conditions)} not in the model)"
        for n, (a, b) in (declared or {}).items()
        if not {a, b} <= set(conditions)
    ]


def design(
    table: pd.DataFrame, measure: str, conditions: list[str]
) -> tuple[pd.DataFrame, np.ndarray, list[str], list[str], dict]:
    """The analysed rows, the fixed-effects matrix, its column names, the dropped terms and the
    averaging of the means (``at``)."""
    cols = ["participant", "condition"] + [
        c for c in ("repetition", "position") if c in table.columns
    ]
    d = (
        table.loc[table["condition"].isin(conditions), cols + [measure]]
        .dropna(subset=["participant", "condition", measure])
        .reset_index(drop=True)
    )
    names = ["(Intercept)"] + [f"condition[{c}]" for c in conditions[1:]]
    blocks = [np.ones((len(d), 1))] + [
        (d["condition"] == c).to_numpy(float)[:, None] for c in conditions[1:]
    ]
    dropped, at = [], {}
    reps = sorted(pd.unique(d["repetition"].dropna())) if "repetition" in d else []
    if len(reps) > 1 and d["repetition"].notna().all():
        for r in reps[1:]:
            names.append(f"repetition[{r:g}]" if isinstance(r, float) else f"repetition[{r}]")
            blocks.append((d["repetition"] == r).to_numpy(float)[:, None])
        at["repetition"] = "each repetition weighted equally"
    else:
        dropped.append(
            "repetition (one repetition)" if "repetition" in d else "repetition (no column)"
        )
    if "position" in d and d["position"].notna().all() and d["position"].nunique() > 1:
        x = np.column_stack(blocks + [d["position"].to_numpy(float)[:, None]])
        if np.linalg.matrix_rank(x) == x.shape[1]:
            names.append("position")
            blocks.append(d["position"].to_numpy(float)[:, None])
            at["position"] = float(d["position"].mean())
        else:
            dropped.append("position (collinear with condition and repetition)")
    else:
        dropped.append("position (missing or constant)")
    return d, np.column_stack(blocks), names, dropped, at


def lmm(
    table: pd.DataFrame,
    measure: str,
    conditions: list[str],
    ddf: str = DDF[0],
    margin: float | None = None,
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> LmmResult:
    """The mixed model of ``measure`` on the trials of ``table`` (columns participant,
    condition, and repetition and position when there): every trial with a value, t tests with
    ``ddf`` degrees of freedom of the contrasts of ``hypotheses`` (a protocol's; see
    :func:`contrasts_to_test` for None); with ``margin`` (the protocol's equivalence margin of the
    measure, in its units) also the TOST of each contrast (:mod:`analysis.equivalence`)."""
    from analysis import equivalence

    if ddf not in DDF:
        raise ValueError(f"ddf: expected one of {', '.join(DDF)}, not {ddf!r}")
    d, x, names, dropped, at = design(table, measure, conditions)
    dropped += untested(conditions, hypotheses)
    fit = fit_reml(d[measure].to_numpy(float), x, d["participant"].astype(str).to_numpy(), names)
    tests = Tests(fit, ddf)
    eye = np.eye(len(names))
    fixed = pd.DataFrame([{"term": n, **tests.test(eye[i])} for i, n in enumerate(names)])

    # the model-based mean of a condition: intercept + its effect + the averaged covariates
    base = np.zeros(len(names))
    base[0] = 1.0
    reps = [i for i, n in enumerate(names) if n.startswith("repetition[")]
    base[reps] = 1.0 / (len(reps) + 1)  # the reference repetition weighs as much as each other
    if "position" in names:
        base[names.index("position")] = at["position"]
    rows = []
    for c in conditions:
        weights = base.copy()
        if c != conditions[0]:
            weights[names.index(f"condition[{c}]")] = 1.0
        r = tests.test(weights)
        rows.append({"condition": c, **{k: r[k] for k in MEAN_COLUMNS}})
    means = pd.DataFrame(rows)

    rows, tost = [], []
    for name, (a, b) in contrasts_to_test(conditions, hypotheses).items():
        weights = np.zeros(len(names))
        for level, sign in ((a, 1.0), (b, -1.0)):
            if level != conditions[0]:
                weights[names.index(f"condition[{level}]")] += sign
        r = tests.test(weights)
        rows.append({"hypothesis": name, "a": a, "b": b, **r})
        if margin is not None:
            tost.append(
                {
                    "hypothesis": name,
                    "a": a,
                    "b": b,
                    **equivalence.tost(r["estimate"], r["se"], r["df"], margin),
                }
            )
    # columns named even without a row (a protocol whose hypotheses no model here can test)
    contrasts = pd.DataFrame(rows, columns=["hypothesis", "a", "b", *t_test(0.0, 1.0, 1.0)])
    contrasts["p_holm"] = stats.holm(contrasts["p"].to_numpy(float))
    formula = (
        f"{measure} ~ condition"
        + "".join(
            f" + {t}" for t in ("repetition", "position") if any(n.startswith(t) for n in names)
        )
        + " + (1 | participant)"
    )
    return LmmResult(
        measure=measure,
        formula=formula,
        dropped=dropped,
        fit=fit,
        fixed=fixed,
        contrasts=contrasts,
        means=means,
        at=at,
        ddf=ddf,
        equivalence=pd.DataFrame(tost) if margin is not None else None,
    )


def order_effect(trials: pd.DataFrame, dv: str, ddf: str = DDF[0]) -> pd.DataFrame:
    """Order (learning / fatigue) check: the linear mixed model ``dv ~ condition + position``
    with a random intercept per participant (REML), on every trial that has the values; the
    position's slope tested with ``ddf`` degrees of freedom, as the mixed model's effects are.

    Returns one row: ``n_trials``, ``n_participants``, ``position_coef`` (change of dv per
    position in the session), ``se``, ``df``, ``t``, ``p``, ``ddf``, ``converged``. A clear
    position effect says the counterbalancing is carrying a real order effect, and the
    condition means should be read with it in mind.
    """
    d = trials[["participant", "condition", "position", dv]].dropna()
    nan = float("nan")
    row = {
        "n_trials": len(d),
        "n_participants": int(d["participant"].nunique()),
        "position_coef": nan,
        "se": nan,
        "df": nan,
        "t": nan,
        "p": nan,
        "ddf": ddf,
        "converged": False,
    }
    if len(d) < 4 or d["participant"].nunique() < 2 or d["position"].nunique() < 2:
        return pd.DataFrame([row])
    levels = list(pd.unique(d["condition"]))
    x = np.column_stack(
        [np.ones(len(d))]
        + [(d["condition"] == c).to_numpy(float) for c in levels[1:]]
        + [d["position"].to_numpy(float)]
    )
    if np.linalg.matrix_rank(x) < x.shape[1] or len(d) <= x.shape[1] + 1:
        return pd.DataFrame([row])  # position collinear with the conditions: no check
    names = ["(Intercept)"] + [f"condition[{c}]" for c in levels[1:]] + ["position"]
    try:
        fit = fit_reml(d[dv].to_numpy(float), x, d["participant"].astype(str).to_numpy(), names)
    except np.linalg.LinAlgError:
        return pd.DataFrame([row])
    r = Tests(fit, ddf).test(np.eye(len(names))[-1])
    row.update(
        position_coef=r["estimate"],
        se=r["se"],
        df=r["df"],
        t=r["t"],
        p=r["p"],
        converged=fit.converged,
    )
    return pd.DataFrame([row])


#: the columns of a model-based mean
MEAN_COLUMNS = ("estimate", "se", "df", "ci_low", "ci_high")


__all__ = [
    "fit_reml",
    "order_effect",
    "satterthwaite",
    "kenward_roger",
    "Tests",
    "t_test",
    "DDF",
    "lmm",
    "contrasts_to_test",
    "untested",
    "design",
    "wald",
    "RemlFit",
    "LmmResult",
    "HYPOTHESES",
    "LEVEL",
]
