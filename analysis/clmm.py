"""The cumulative link mixed model of the questionnaires (R's ``ordinal::clmm``; Schrum et al.
2023 recommend it for Likert answers in HRI): per item, and per scale with its items stacked,

    logit P(answer <= j) = theta_j - eta - u_participant (- w_questionnaire, a scale),
    u ~ N(0, sigma^2),  w ~ N(0, tau^2),
    eta = condition effects (+ one effect per item for a scale)

by maximum likelihood, the random intercept integrated by adaptive Gauss-Hermite quadrature
(:data:`NAGQ` nodes, clmm's ``nAGQ = 10``; ``nagq = 1`` is the Laplace approximation, clmm's
default; :class:`analysis.glmm.RandomIntercept`). A scale's items, stacked, share the
questionnaire they were answered in (her state in that condition), so a scale's model also has
an intercept per questionnaire (participant x condition), clmm's ``(1 | participant) +
(1 | participant:condition)``, by the Laplace approximation (clmm's only one for two random
terms; :class:`analysis.glmm.NestedIntercepts`); without it the items would count as
independent replications and the condition's SE would be too small. Reported per item and scale: the answers and
participants, the thresholds ``theta_j`` and the fixed effects with their SEs (the inverse
negative Hessian of the log-likelihood over thresholds, effects and sigma, as clmm's
``summary``), the random intercept's variance and SD, the log odds ratio of each condition
against the first and of the hypotheses' contrasts (H1, H2) with Wald z, p, Holm over the
contrasts, the odds ratio and its 95% interval. A positive log odds ratio: answers higher under
``a`` than ``b``. Only the categories used are the model's (as clmm, which needs every level it
is given); a model that cannot be fitted (one category, too few answers) says why, and one
whose optimiser did not converge gets its estimates and a note instead of tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.special import expit

from analysis import glmm, mixed

#: an effect beyond this many log odds (an odds ratio over 3 million) is separation (every answer
#: of a condition above another's), not an estimate: the likelihood rises without bound
SEPARATED = 15.0
#: quadrature nodes: glmm's (adaptive Gauss-Hermite, clmm's nAGQ = 10; 1 is the Laplace)
NAGQ = glmm.NAGQ


def _log_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """log(F(a) - F(b)) for a > b, F the logistic: in the upper tail as log(F(-b) - F(-a))."""
    upper = (a + b) > 0
    a2 = np.where(upper, -b, a)
    b2 = np.where(upper, -a, b)
    return np.log(expit(a2) - expit(b2))


def cumulative_logit_obs(y: np.ndarray, thresholds: np.ndarray, eta: np.ndarray):
    """Each answer's log-likelihood and its first two derivatives in a shift ``z`` of
    ``eta``: ``p = F(theta_y - eta - z) - F(theta_{y-1} - eta - z)``."""
    cuts = np.concatenate(([-np.inf], thresholds, [np.inf]))
    hi, lo = cuts[y + 1], cuts[y]

    def obs(z, full=True):
        a = hi - eta - z
        b = lo - eta - z
        if not full:
            return _log_diff(a, b)
        fa, fb = expit(a), expit(b)
        da, db = fa * (1 - fa), fb * (1 - fb)  # densities (0 at the infinite cuts)
        d2a, d2b = da * (1 - 2 * fa), db * (1 - 2 * fb)
        ll = _log_diff(a, b)
        p = np.exp(ll)
        d1 = -(da - db) / p
        d2 = (d2a - d2b) / p - d1**2
        return ll, d1, d2

    return obs


@dataclass
class ClmmFit:
    names: list[str]
    params: np.ndarray  # the effects (eta's coefficients)
    thresholds: np.ndarray
    cov: np.ndarray  # of (thresholds, effects): the inverse negative Hessian's block
    sigma: float  # the participant SD (logit scale)
    loglik: float
    converged: bool
    nagq: int
    n_obs: int
    n_groups: int
    categories: list
    tau: float | None = None  # the subgroups' SD (a participant's questionnaire), if nested

    @property
    def se(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))[len(self.thresholds) :]

    @property
    def threshold_se(self) -> np.ndarray:
        return np.sqrt(np.diag(self.cov))[: len(self.thresholds)]

    @property
    def effects_cov(self) -> np.ndarray:
        k = len(self.thresholds)
        return self.cov[k:, k:]


def fit_clmm(answers, exog, groups, names: list[str], nagq: int = NAGQ, subgroups=None) -> ClmmFit:
    """The cumulative logit mixed model of ordered ``answers`` (numbers, their order the
    categories') on ``exog`` (no intercept: the thresholds are its intercepts) with a random
    intercept per ``groups``; with ``subgroups`` (nested in them: a participant's answers to one
    questionnaire) also one per subgroup, by the Laplace approximation (``nagq`` is then 1)."""
    values = np.asarray(answers, dtype=float)
    categories = sorted(np.unique(values).tolist())
    if len(categories) < 2:
        raise ValueError(f"every answer is {categories[0]:g}: one category, nothing to model")
    y = np.searchsorted(categories, values)
    x = np.asarray(exog, dtype=float)
    nested = subgroups is not None
    k, p, q = len(categories) - 1, x.shape[1], 2 if nested else 1
    if len(y) <= k + p + q:
        raise ValueError(f"{len(y)} answers for {k + p + q} parameters: too few to fit")
    codes = pd.factorize(np.asarray(groups))[0]
    if nested:
        nagq = 1
        ri = glmm.NestedIntercepts(codes, pd.factorize(np.asarray(subgroups))[0])
    else:
        ri = glmm.RandomIntercept(codes, nagq)

    def unpack(par):
        # the optimiser's thresholds: the first, then log increments (ordered by construction)
        theta = np.cumsum(np.concatenate(([par[0]], np.exp(par[1:k]))))
        return np.concatenate((theta, par[k:]))

    def negll_natural(par):
        theta, beta, sds = par[:k], par[k : k + p], par[k + p :]
        if np.any(np.diff(theta) <= 0):
            return 1e300
        value = ri.loglik(cumulative_logit_obs(y, theta, x @ beta), *sds)
        return -value if np.isfinite(value) else 1e300

    def negll(par):
        return negll_natural(unpack(par))

    # start: the thresholds of the answers' marginal shares, no effects, SDs of 1
    share = np.cumsum(np.bincount(y, minlength=k + 1))[:-1] / len(y)
    theta0 = np.log(share / (1 - share))
    start = np.concatenate(
        ([theta0[0]], np.log(np.maximum(np.diff(theta0), 1e-3)), np.zeros(p), np.ones(q))
    )
    par, converged, _ = glmm.maximise(negll, start)
    natural = unpack(par)
    natural[k + p :] = np.abs(natural[k + p :])  # even in each SD
    hess = glmm.numeric_hessian(negll_natural, natural)
    cov = glmm._inverse(hess)[: k + p, : k + p]
    return ClmmFit(
        names=list(names),
        params=natural[k : k + p],
        thresholds=natural[:k],
        cov=cov,
        sigma=float(natural[k + p]),
        loglik=-negll_natural(natural),
        converged=converged and bool(np.all(np.isfinite(cov))),
        nagq=nagq,
        n_obs=len(y),
        n_groups=ri.m,
        categories=categories,
        tau=float(natural[k + p + 1]) if nested else None,
    )


@dataclass
class ClmmResult:
    rows: pd.DataFrame  # one per (target, estimate): ordinal.ROW_COLUMNS
    models: list[dict] = field(default_factory=list)  # target, kind, thresholds, variance, ...
    failed: list[dict] = field(default_factory=list)  # target, kind, reason
    nagq: int = NAGQ
    tested: list[str] = field(default_factory=list)  # the hypotheses' names among the rows

    def to_json(self) -> dict:
        return {
            "model": "cumulative link mixed model (ordinal::clmm), logit, participant "
            "random intercept",
            "approximation": glmm.approximation(self.nagq),
            "estimates": self.rows.to_dict("records"),
            "models": self.models,
            "not_fitted": self.failed,
        }


def _rows(fit: ClmmFit, names, base: dict, conditions: list[str], cov, hypotheses) -> list[dict]:
    """The hypotheses' contrasts (Holm over them), then each condition against the first."""
    from analysis.ordinal import contrast_rows

    return contrast_rows(base, names, conditions, fit.params, cov, hypotheses)


def _model(
    target: str, kind: str, long: pd.DataFrame, conditions: list[str], nagq: int, hypotheses
):
    long = long.dropna(subset=["value"])
    missing = [c for c in conditions if not (long["condition"] == c).any()]
    if missing:
        raise ValueError(f"no answers for {', '.join(missing)}")
    names = [f"condition[{c}]" for c in conditions[1:]]
    cols = [(long["condition"] == c).to_numpy(float) for c in conditions[1:]]
    for item in list(pd.unique(long["item"]))[1:]:  # a scale: each item its own location
        names.append(f"item[{item}]")
        cols.append((long["item"] == item).to_numpy(float))
    # a scale stacks a questionnaire's items: they share her state in that condition beyond her
    # own level, so each questionnaire (participant x condition) has its own intercept too;
    # without it the items would count as independent replications of the condition's effect
    questionnaire = (
        long["participant"].astype(str) + "\x1f" + long["condition"].astype(str)
        if kind == "scale"
        else None
    )
    fit = fit_clmm(
        long["value"], np.column_stack(cols), long["participant"], names, nagq, questionnaire
    )
    note = ""
    if np.max(np.abs(fit.params), initial=0.0) > SEPARATED:
        note = "no test: separation (an odds ratio running off to infinity)"
    elif not fit.converged:
        note = "no test: the fit did not converge"
    base = {
        "target": target,
        "kind": kind,
        "n_answers": fit.n_obs,
        "n_participants": fit.n_groups,
        "converged": fit.converged,
        "note": note,
    }
    cov = fit.effects_cov
    with np.errstate(over="ignore"):  # a separated fit's odds ratio is inf: its note says why
        out = _rows(fit, names, base, conditions, cov, hypotheses)
    model = {
        "target": target,
        "kind": kind,
        "categories": fit.categories,
        "thresholds": [
            {"name": f"{lo:g}|{hi:g}", "estimate": float(t), "se": float(s)}
            for lo, hi, t, s in zip(
                fit.categories, fit.categories[1:], fit.thresholds, fit.threshold_se
            )
        ],
        "effects": [
            {"term": n, "estimate": float(b), "se": float(s)}
            for n, b, s in zip(fit.names, fit.params, fit.se)
        ],
        "participant_variance": fit.sigma**2,
        "participant_sd": fit.sigma,
        "questionnaire_variance": None if fit.tau is None else fit.tau**2,
        "approximation": glmm.approximation(fit.nagq),
        "loglik": fit.loglik,
        "converged": fit.converged,
        "n_answers": fit.n_obs,
        "n_participants": fit.n_groups,
    }
    return out, model


def analyze(
    items: pd.DataFrame,
    scales: dict[str, list[str]],
    conditions: list[str],
    nagq: int = NAGQ,
    hypotheses: dict[str, tuple[str, str]] | None = None,
) -> ClmmResult:
    """Every item of every scale, then every scale (its items stacked). ``items``: participant,
    condition, one column per item (reverse-scored); ``hypotheses``: a protocol's contrasts
    (None: `mixed.contrasts_to_test`'s)."""
    from analysis.ordinal import ROW_COLUMNS

    known = items[items["condition"].isin(conditions)]
    rows, models, failed = [], [], []
    targets = [(item, "item", [item]) for ids in scales.values() for item in ids]
    targets += [(scale, "scale", ids) for scale, ids in scales.items()]
    for target, kind, ids in targets:
        long = known.melt(
            id_vars=["participant", "condition"],
            value_vars=ids,
            var_name="item",
            value_name="value",
        )
        try:
            more, model = _model(target, kind, long, conditions, nagq, hypotheses)
        except (ValueError, np.linalg.LinAlgError) as exc:
            failed.append({"target": target, "kind": kind, "reason": str(exc)})
            continue
        rows += more
        models.append(model)
    return ClmmResult(
        rows=pd.DataFrame(rows, columns=ROW_COLUMNS),
        models=models,
        failed=failed,
        nagq=nagq,
        tested=list(mixed.contrasts_to_test(conditions, hypotheses)),
    )


__all__ = ["fit_clmm", "analyze", "ClmmFit", "ClmmResult", "NAGQ", "cumulative_logit_obs"]
