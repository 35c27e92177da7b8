"""The linear mixed model of a within-subject study, on the trial level (every repetition):

    measure ~ condition + repetition + position + (1 | participant)        (REML)

``condition`` is treatment-coded against the first condition (Silent), ``repetition`` is a factor
(the first repetition the reference), ``position`` (the trial's place in the session, training
first) is linear, and each participant has a random intercept. It is lme4's
``lmer(measure ~ condition + factor(repetition) + position + (1 | participant), REML = TRUE)``;
statsmodels' ``MixedLM`` fits it (checked against lme4's published fits in
tests/test_analysis_mixed.py).

Reported: the fixed effects (estimate, SE, Wald z, p, 95% Wald CI), Wald tests of the
hypotheses' contrasts (H1: CommPlan - Silent, H2: CommPlan - Hand-crafted; for other conditions
the last one against each earlier one), the model-based mean of each condition (emmeans' way:
repetitions weighted equally, position at its mean over the analysed trials), the variance
components, the REML log-likelihood and whether the optimiser converged. Wald z rather than t
with Satterthwaite or Kenward-Roger degrees of freedom: statsmodels has neither, and the z test
is what it and lme4's ``summary`` give; with few participants the intervals are narrower than
those corrections would give, which the convergence line says.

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
#: Hand-crafted's (H2)
HYPOTHESES = {"H1": ("CommPlan", "Silent"), "H2": ("CommPlan", "Hand-crafted")}
#: a random-intercept variance below this share of the residual variance is at the boundary (0):
#: the fit is then the OLS fit and the participants' variance is not identified
BOUNDARY = 1e-6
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
    fixed: pd.DataFrame  # term, estimate, se, z, p, ci_low, ci_high
    contrasts: pd.DataFrame  # hypothesis, a, b, estimate, se, z, p, p_holm, ci_low, ci_high
    means: pd.DataFrame  # condition, estimate (the model-based mean), se, ci_low, ci_high
    at: dict = field(default_factory=dict)  # where the means are taken (position, repetitions)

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
            f"{f.llf:.2f}; {f.n_obs} trials, {f.n_groups} participants; Wald z tests"
        )
        if f.boundary:
            line += (
                "; the participant variance is at the boundary (0): the fixed effects "
                "are those of OLS"
            )
        return line

    def to_json(self) -> dict:
        f = self.fit
        return {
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
            "test": "Wald z",
            "level": LEVEL,
            "convergence": self.convergence(),
        }


def hypotheses(conditions: list[str]) -> dict[str, tuple[str, str]]:
    """The contrasts to test: the paper's H1 and H2 for its conditions, otherwise the last
    condition against each earlier one (named ``last - other``)."""
    if set(conditions) == set(PAPER_CONDITIONS):
        return dict(HYPOTHESES)
    last = conditions[-1]
    return {f"{last} - {c}": (last, c) for c in conditions[:-1]}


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


def lmm(table: pd.DataFrame, measure: str, conditions: list[str]) -> LmmResult:
    """The mixed model of ``measure`` on the trials of ``table`` (columns participant,
    condition, and repetition and position when there)."""
    d, x, names, dropped, at = design(table, measure, conditions)
    fit = fit_reml(d[measure].to_numpy(float), x, d["participant"].astype(str).to_numpy(), names)
    se = fit.se
    fixed = pd.DataFrame([{"term": n, **wald(b, s)} for n, b, s in zip(names, fit.params, se)])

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
        rows.append({"condition": c, **_linear(weights, fit)})
    means = pd.DataFrame(rows)

    rows = []
    for name, (a, b) in hypotheses(conditions).items():
        weights = np.zeros(len(names))
        for level, sign in ((a, 1.0), (b, -1.0)):
            if level != conditions[0]:
                weights[names.index(f"condition[{level}]")] += sign
        rows.append({"hypothesis": name, "a": a, "b": b, **_linear(weights, fit)})
    contrasts = pd.DataFrame(rows)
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
    )


def _linear(weights: np.ndarray, fit: RemlFit) -> dict:
    """Wald test of the linear combination ``weights . beta``."""
    estimate = float(weights @ fit.params)
    se = float(np.sqrt(weights @ fit.cov @ weights))
    return wald(estimate, se)


__all__ = [
    "fit_reml",
    "lmm",
    "hypotheses",
    "design",
    "wald",
    "RemlFit",
    "LmmResult",
    "HYPOTHESES",
    "LEVEL",
]
