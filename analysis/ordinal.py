"""Ordinal analysis of the questionnaires: Likert answers as ordered categories, not numbers.

Each item, and each scale, gets a cumulative-link (proportional-odds) logistic model,

    logit P(answer <= j) = zeta_j - eta,    eta = condition effects (+ item effects for a scale)

R's ``MASS::polr(method = "logistic")``, fitted by statsmodels' ``OrderedModel`` by maximum
likelihood (checked against polr's published output in tests/test_analysis_ordinal.py). A
participant answers once per condition, so her answers are not independent: the standard errors
are cluster-robust by participant (the sandwich over participants, statsmodels' ``cluster``
covariance), which is the GEE route to a population-averaged cumulative logit with an
independence working model. A scale's model stacks the answers to all of its items
(reverse-scored) with a fixed effect per item, so that it uses the items' ordinal answers rather
than their mean.

Reported per item and scale: the answers and participants, the log odds ratio of each condition
against the first (Silent) and of the hypotheses' contrasts (H1: CommPlan - Silent, H2:
CommPlan - Hand-crafted), each with its cluster-robust SE, Wald z, p, Holm over the contrasts,
odds ratio and 95% interval. A positive log odds ratio: answers higher under ``a`` than ``b``.
A model with no more participants than parameters (a pilot) or that did not converge
(separation) gets its estimates and a ``note`` instead of tests. Only the categories that were
used are the model's categories (polr, too, needs every level it
is given to occur); a model that cannot be fitted (one category used, separation) says why.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from analysis import mixed, stats

#: statsmodels' OrderedModel distribution for polr's "logistic"
LINK = "logit"
MAXITER = 2000
#: Newton converges in a few steps from BFGS's point; one that has not by then is separated
#: (an estimate running off to infinity) and is reported as not converged
NEWTON_STEPS = 20


@dataclass
class PolrFit:
    names: list[str]
    params: np.ndarray  # the effects (eta's coefficients)
    se: np.ndarray  # model-based (polr's Hessian)
    cov: np.ndarray  # of the effects: cluster-robust when clusters were given
    thresholds: np.ndarray  # polr's zeta
    llf: float
    converged: bool
    n_obs: int
    n_clusters: int
    categories: list


def fit_polr(answers, exog, names: list[str], clusters=None) -> PolrFit:
    """The cumulative logit of ordered ``answers`` (numbers, their order the categories' order)
    on ``exog`` (no intercept: the thresholds are its intercepts)."""
    from statsmodels.miscmodels.ordinal_model import OrderedModel

    y = np.asarray(answers, dtype=float)
    categories = sorted(np.unique(y).tolist())
    if len(categories) < 2:
        raise ValueError(f"every answer is {categories[0]:g}: one category, nothing to model")
    codes = pd.Categorical(y, categories=categories, ordered=True)
    x = np.asarray(exog, dtype=float)
    n_params = x.shape[1] + len(categories) - 1
    if len(y) <= n_params:
        raise ValueError(f"{len(y)} answers for {n_params} parameters: too few to fit")
    model = OrderedModel(pd.Series(codes), x, distr=LINK)
    kwargs = {}
    if clusters is not None:
        kwargs = {
            "cov_type": "cluster",
            "cov_kwds": {"groups": pd.factorize(np.asarray(clusters))[0]},
        }
    with warnings.catch_warnings():
        # convergence is reported in `converged`; statsmodels also warns on it
        warnings.simplefilter("ignore")
        # BFGS to the neighbourhood, Newton to the optimum (BFGS alone stops in the 5th digit)
        start = model.fit(method="bfgs", maxiter=MAXITER, disp=False).params
        plain = model.fit(method="newton", start_params=start, maxiter=NEWTON_STEPS, disp=False)
        # the same optimum, its covariance clustered (no further step)
        fit = (
            plain
            if clusters is None
            else model.fit(
                method="newton", start_params=plain.params, maxiter=0, disp=False, **kwargs
            )
        )
    k = x.shape[1]
    cov = np.asarray(fit.cov_params())[:k, :k]
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        raise ValueError("the information matrix is singular (separation or too few answers)")
    thresholds = model.transform_threshold_params(np.asarray(fit.params))[1:-1]
    converged = bool(plain.mle_retvals.get("converged", False))
    return PolrFit(
        names=list(names),
        params=np.asarray(fit.params)[:k],
        se=np.asarray(plain.bse)[:k],
        cov=cov,
        thresholds=np.asarray(thresholds),
        llf=float(fit.llf),
        converged=converged,
        n_obs=len(y),
        n_clusters=int(pd.unique(np.asarray(clusters)).size) if clusters is not None else len(y),
        categories=categories,
    )


@dataclass
class OrdinalResult:
    rows: pd.DataFrame  # one per (target, estimate): see ROW_COLUMNS
    failed: list[dict] = field(default_factory=list)  # target, kind, reason

    def to_json(self) -> dict:
        return {
            "model": "cumulative logit (MASS::polr), participant-clustered SE",
            "estimates": self.rows.to_dict("records"),
            "not_fitted": self.failed,
        }


ROW_COLUMNS = [
    "target",
    "kind",
    "contrast",
    "a",
    "b",
    "n_answers",
    "n_participants",
    "log_or",
    "se",
    "z",
    "p",
    "p_holm",
    "odds_ratio",
    "ci_low",
    "ci_high",
    "converged",
    "note",
]


def _row(base: dict, contrast: str, a: str, b: str, log_or: float, se: float) -> dict:
    """A log odds ratio's Wald test; the interval on the odds-ratio scale. A fit whose
    ``note`` says why its covariance cannot be trusted gets the estimate and no test."""
    w = mixed.wald(log_or, se if not base["note"] else float("nan"))
    return {
        **base,
        "contrast": contrast,
        "a": a,
        "b": b,
        "log_or": w["estimate"],
        "se": w["se"],
        "z": w["z"],
        "p": w["p"],
        "p_holm": float("nan"),
        "odds_ratio": float(np.exp(log_or)),
        "ci_low": float(np.exp(w["ci_low"])),
        "ci_high": float(np.exp(w["ci_high"])),
    }


def _model_rows(
    target: str, kind: str, long: pd.DataFrame, conditions: list[str], hypotheses=None
) -> list[dict]:
    """Fit one item's (or a stacked scale's) answers; the rows of its estimates: the
    hypotheses' contrasts (Holm over them), then each condition against the first."""
    long = long.dropna(subset=["value"])
    missing = [c for c in conditions if not (long["condition"] == c).any()]
    if missing:
        raise ValueError(f"no answers for {', '.join(missing)}")
    names = [f"condition[{c}]" for c in conditions[1:]]
    cols = [(long["condition"] == c).to_numpy(float) for c in conditions[1:]]
    for item in list(pd.unique(long["item"]))[1:]:  # a scale: each item its own location
        names.append(f"item[{item}]")
        cols.append((long["item"] == item).to_numpy(float))
    fit = fit_polr(long["value"], np.column_stack(cols), names, clusters=long["participant"])
    n_params = len(fit.params) + len(fit.thresholds)
    note = ""
    if fit.n_clusters <= n_params:
        # the participant sandwich sums n_clusters outer products: its rank is at most that,
        # too few for the covariance of n_params parameters (a pilot's answers)
        note = (
            f"no test: {fit.n_clusters} participants for {n_params} parameters, too few "
            "for a participant-clustered covariance"
        )
    elif not fit.converged:
        note = "no test: the fit did not converge (separation: an odds ratio running off)"
    base = {
        "target": target,
        "kind": kind,
        "n_answers": fit.n_obs,
        "n_participants": fit.n_clusters,
        "converged": fit.converged,
        "note": note,
    }
    return contrast_rows(base, names, conditions, fit.params, fit.cov, hypotheses)


def contrast_rows(
    base: dict, names, conditions: list[str], params, cov, hypotheses=None
) -> list[dict]:
    """The hypotheses' contrasts of a cumulative logit's condition effects (Holm over them), then
    each condition against the first: the rows of polr's and of clmm's fits alike.
    ``hypotheses``: a protocol's ({name: (A, B)}; None: `mixed.contrasts_to_test`'s)."""
    out = []
    for name, (a, b) in mixed.contrasts_to_test(conditions, hypotheses).items():
        w = np.zeros(len(names))
        for level, sign in ((a, 1.0), (b, -1.0)):
            if level != conditions[0]:
                w[names.index(f"condition[{level}]")] += sign
        out.append(_row(base, name, a, b, float(w @ params), float(np.sqrt(w @ cov @ w))))
    for r, p in zip(out, stats.holm([r["p"] for r in out])):
        r["p_holm"] = float(p)
    for c in conditions[1:]:
        i = names.index(f"condition[{c}]")
        out.append(
            _row(
                base,
                f"{c} - {conditions[0]}",
                c,
                conditions[0],
                float(params[i]),
                float(np.sqrt(cov[i, i])),
            )
        )
    return out


def analyze(
    items: pd.DataFrame, scales: dict[str, list[str]], conditions: list[str], hypotheses=None
) -> OrdinalResult:
    """Every item of every scale, then every scale (its items stacked). ``items``: participant,
    condition, one column per item (reverse-scored); ``hypotheses``: a protocol's contrasts."""
    known = items[items["condition"].isin(conditions)]
    rows, failed = [], []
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
            rows += _model_rows(target, kind, long, conditions, hypotheses)
        except (ValueError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
            # e.g. a pilot's few answers: the model is not estimable; say so, no traceback
            failed.append({"target": target, "kind": kind, "reason": str(exc)})
    return OrdinalResult(rows=pd.DataFrame(rows, columns=ROW_COLUMNS), failed=failed)


__all__ = ["fit_polr", "analyze", "OrdinalResult", "PolrFit", "LINK"]
