"""Fitting the interim AMM to demonstrations, and scoring it on held-out trials.

`learn` turns a directory of no-communication logs into the interim model of `planner.amm`,
scores it on held-out trials against baselines, and reports what data (log paths and sha256) and
settings made it.
"""

from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np

from commplan_study import __version__
from commplan_study.domains.kitchen import models
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.learning.demonstrations import (
    DEFAULT_DEMOS,
    Demonstration,
    demonstrators,
    load_demonstrations,
    record_demonstrations,
    sequence_of_records,
    split_heldout,
)
from commplan_study.domains.kitchen.learning.model_file import (
    DEFAULT_MODEL_PATH,
    load_model,
    save_model,
)
from planner import amm as A
from planner.kitchen.human_model import (
    DEFAULT_FEATURE_MAP,
    N_ACTIONS,
    N_SUBGOALS,
    SIZES,
    UNTRAINED_PRIORS,
    KitchenFeatures,
)
from planner.kitchen.model_file import learning_prior

DEFAULT_PRIOR = A.DirichletPrior(alpha=0.5, stickiness=1.0)
DEFAULT_HELDOUT = 1


def _data_sha256(seqs: list[A.Sequence]) -> str:
    """A hash of the learning data itself (the log bytes also hold wall-clock planner times)."""
    h = hashlib.sha256()
    for q in seqs:
        for arr in (q.features, q.actions, q.labels):
            h.update(np.ascontiguousarray(arr, dtype="<i8").tobytes())
        h.update(b"|")
    return h.hexdigest()


def fit(
    seqs: list[A.Sequence], features: KitchenFeatures, prior: A.DirichletPrior, method: str = "auto"
) -> tuple[A.AMM, dict]:
    """The interim model from sequences: conjugate posterior mean, or MAP-EM (module doc of
    planner.amm). Returns (model with the finished feature specified, facts about the fit)."""
    all_labelled = all(np.all(q.labels >= 0) for q in seqs)
    if method == "auto":
        method = "labelled" if all_labelled else "em"
    t0 = time.perf_counter()
    info = {"method": method}
    if method == "labelled":
        amm = A.fit_labelled(seqs, features.n_features, prior, **SIZES)
    else:
        any_label = any(np.any(q.labels >= 0) for q in seqs)
        init = None if any_label else features.landmark_guided_model()
        res = A.fit_em(seqs, features.n_features, prior, init=init, **SIZES)
        amm = res.model
        info.update(
            em_iterations=res.iterations,
            em_converged=res.converged,
            em_init="labelled steps" if any_label else "landmark-guided",
        )
    info["fit_time_s"] = time.perf_counter() - t0
    return features.specify_finished(amm), info


def _figures(amm: A.AMM, test: list[A.Sequence]) -> tuple[float, float]:
    """(action log-likelihood per step, next-subgoal accuracy) of a model on held-out sequences."""
    total, n = A.action_log_likelihood(amm, test)
    return total / n, A.argmax_accuracy(*A.next_subgoal_predictions(amm, test))


def _number(v):  # no labelled held-out step: no accuracy (null in JSON, not NaN)
    return None if v is None or not math.isfinite(v) else float(v)


def evaluate(
    amm: A.AMM,
    features: KitchenFeatures,
    prior: A.DirichletPrior,
    train: list[A.Sequence],
    test: list[A.Sequence],
) -> dict:
    """Held-out figures of the model beside baselines.

    log_likelihood_per_step: mean over held-out steps of log P(a_t | f_0..t, a_0..t-1), x_H
    filtered (labels unused). next_subgoal_accuracy: at every step t whose successor is labelled,
    the filtering belief at t pushed through T_X (P(x_{t+1} | f_0..t, a_0..t), the robot's belief
    when it decides at t+1) predicts x_{t+1} by its argmax (ties split evenly). "model" is the
    model as learned (its untrained rows uniform), "model_landmark" the same with the untrained
    prior "landmark" (planner.kitchen.human_model). Baselines: uniform (every action 1/5, a
    uniformly random subgoal), prior (the Dirichlet prior mean, no data; under a symmetric prior
    its action predictions are uniform too) and marginal (the training frequencies of actions and
    the most frequent training subgoal, context ignored).
    """
    prior_model = features.specify_finished(
        A.posterior_mean(A.Counts.zeros(features.n_features, N_SUBGOALS, N_ACTIONS), prior)
    )
    ll, acc = {}, {}
    for name, m in (
        ("model", amm),
        ("model_landmark", features.with_untrained_prior(amm, prior, "landmark")),
        ("prior", prior_model),
    ):
        ll[name], acc[name] = _figures(m, test)
    ll["uniform"] = math.log(1.0 / N_ACTIONS)
    _, truth = A.next_subgoal_predictions(amm, test)
    acc["uniform"] = 1.0 / N_SUBGOALS if len(truth) else None
    a_train = np.concatenate([q.actions for q in train])
    p_a = np.bincount(a_train, minlength=N_ACTIONS) + prior.alpha
    p_a = p_a / p_a.sum()
    a_test = np.concatenate([q.actions for q in test])
    ll["marginal"] = float(np.log(p_a[a_test]).mean())
    x_train = np.concatenate([q.labels for q in train])
    x_train = x_train[x_train >= 0]
    acc["marginal"] = (
        float(np.mean(truth == np.bincount(x_train, minlength=N_SUBGOALS).argmax()))
        if len(x_train) and len(truth)
        else float("nan")
    )
    return {
        "log_likelihood_per_step": {k: _number(ll[k]) for k in FIGURE_COLUMNS},
        "next_subgoal_accuracy": {k: _number(acc[k]) for k in FIGURE_COLUMNS},
        "steps": int(sum(len(q) for q in test)),
        "predicted_subgoals": int(len(truth)),
    }


FIGURE_COLUMNS = ("model", "model_landmark", "uniform", "prior", "marginal")


def score_model(path: Path | None, test: list[Demonstration]) -> dict:
    """The held-out figures of the model file at `path` (None: the embedded default) on `test`,
    read with each untrained prior: {"model": path or "embedded", "untrained_prior": {prior:
    {"log_likelihood_per_step", "next_subgoal_accuracy"}}}. Its features are its own map's."""
    amm, meta = load_model(DEFAULT_MODEL_PATH if path is None else path)
    features = KitchenFeatures(models.default_task(), meta["settings"]["feature_map"])
    prior = learning_prior(meta)
    seqs = [_resequence(d, features) for d in test]
    out = {}
    for kind in UNTRAINED_PRIORS:
        ll, acc = _figures(features.with_untrained_prior(amm, prior, kind), seqs)
        out[kind] = {"log_likelihood_per_step": _number(ll), "next_subgoal_accuracy": _number(acc)}
    return {
        "model": "embedded" if path is None else str(path),
        "feature_map": features.kind,
        "untrained_prior": out,
    }


def _resequence(demo: Demonstration, features: KitchenFeatures) -> A.Sequence:
    """The demonstration's steps under another feature map (its log read again)."""
    from commplan_study.log import read_trial

    return sequence_of_records(demo.path, read_trial(demo.path).records, features)


def learn(
    directory: Path,
    *,
    feature_map: str = DEFAULT_FEATURE_MAP,
    prior: A.DirichletPrior = DEFAULT_PRIOR,
    method: str = "auto",
    heldout: int = DEFAULT_HELDOUT,
    compare: list[Path | None] = (),
) -> tuple[A.AMM, dict]:
    """Learn the interim model from the logs under `directory`; returns (model, report).
    `compare`: model files (None: the embedded default) scored on the same held-out trials
    (report["compared"])."""
    features = KitchenFeatures(models.default_task(), feature_map)  # builds the MMDP once
    t0 = time.perf_counter()
    demos = load_demonstrations(directory, features)
    train, test = split_heldout(demos, heldout)
    if not train:
        raise BadInput(
            f"leaves no training trials ({len(demos)} logs in {directory})",
            field="heldout",
            value=heldout,
        )
    if method == "labelled":
        for d in train:
            missing = np.flatnonzero(d.sequence.labels < 0)
            if missing.size:
                raise BadInput(
                    f"{d.path}: step {int(missing[0])}: field human.subgoal: is null; the "
                    f"labelled fit needs every step labelled (use --method em or auto)"
                )
    t_load = time.perf_counter() - t0
    seqs = [d.sequence for d in train]
    amm, info = fit(seqs, features, prior, method)
    labels = np.concatenate([q.labels for q in seqs])
    report = {
        "heldout": (
            evaluate(amm, features, prior, seqs, [d.sequence for d in test]) if test else None
        ),
        "training": {
            "sequences": len(train),
            "steps": int(labels.size),
            "labelled_fraction": float(np.mean(labels >= 0)),
            **info,
        },
        "settings": {
            "feature_map": feature_map,
            "prior_alpha": prior.alpha,
            "prior_stickiness": prior.stickiness,
            "method": method,
            "heldout": heldout,
            "n_features": features.n_features,
        },
        "data": {
            "directory": str(directory),
            "train": [
                {"path": str(d.path.relative_to(directory)), "sha256": d.sha256} for d in train
            ],
            "test": [
                {"path": str(d.path.relative_to(directory)), "sha256": d.sha256} for d in test
            ],
            "train_data_sha256": _data_sha256(seqs),
        },
        "demonstrators": demonstrators(demos),
        "timing_s": {"load": t_load, "fit": info["fit_time_s"], "total": time.perf_counter() - t0},
    }
    if compare:
        if not test:
            raise BadInput(
                "no held-out trials to score the compared models on", field="heldout", value=heldout
            )
        report["compared"] = [score_model(path, test) for path in compare]
    return amm, report


# --- the embedded default ---------------------------------------------------------------------------


def build_default_model(workdir: Path, out: Path = DEFAULT_MODEL_PATH) -> dict:
    """Regenerate the embedded default: record DEFAULT_DEMOS into workdir, learn, write `out`."""
    record_demonstrations(workdir, **DEFAULT_DEMOS)
    amm, report = learn(workdir)
    # the embedded file is shipped: record the directory by name, not by this machine's path
    report["data"] = {**report["data"], "directory": Path(workdir).name}
    save_model(out, amm, provenance(report, demos=DEFAULT_DEMOS))
    return report


def provenance(report: dict, demos: dict | None = None) -> dict:
    prov = {k: report[k] for k in ("settings", "data", "training", "heldout", "demonstrators")}
    prov["training"] = {k: v for k, v in prov["training"].items() if k != "fit_time_s"}
    prov["package_version"] = __version__
    if demos is not None:
        prov["demonstrations"] = demos
    return prov
