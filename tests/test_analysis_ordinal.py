"""The ordinal models of the questionnaires (analysis/ordinal.py).

Reference: R's MASS::polr on the UCLA ologit data (tests/data/polr/README.md says where from).
polr stops its BFGS at optim's reltol 1e-8, which leaves its coefficients off the optimum in
the 5th digit; we go on to the optimum (Newton), so the coefficients agree with polr to 3
decimals and the likelihood at ours is at least that at polr's (the optimum is ours), and the
standard errors and t values agree to every digit polr printed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import ordinal

DATA = Path(__file__).parent / "data" / "polr"
POLR = json.loads((DATA / "polr.json").read_text())
LEVELS = {"unlikely": 1, "somewhat likely": 2, "very likely": 3}


def ucla():
    d = pd.read_csv(DATA / "ologit_ucla.csv")
    return d["apply"].map(LEVELS), d[["pared", "public", "gpa"]]


def test_cumulative_logit_equals_polr():
    y, x = ucla()
    fit = ordinal.fit_polr(y, x, list(x.columns))
    assert fit.converged and fit.categories == [1, 2, 3]
    np.testing.assert_allclose(fit.params, POLR["coefficients"], atol=5e-4)
    np.testing.assert_allclose(fit.thresholds, POLR["zeta"], atol=1e-3)
    np.testing.assert_array_equal(np.round(fit.se, 4), POLR["se"])
    # polr's t values are at its own stopping point; ours agree to 1e-3
    np.testing.assert_allclose(fit.params / fit.se, POLR["t"], atol=1e-3)


def test_our_optimum_is_at_least_polrs():
    from statsmodels.miscmodels.ordinal_model import OrderedModel

    y, x = ucla()
    fit = ordinal.fit_polr(y, x, list(x.columns))
    model = OrderedModel(
        pd.Series(pd.Categorical(y, ordered=True)), x.to_numpy(float), distr="logit"
    )
    z1, z2 = POLR["zeta"]
    at_polr = model.loglike(np.r_[POLR["coefficients"], z1, np.log(z2 - z1)])
    assert fit.llf >= at_polr
    assert fit.llf - at_polr < 1e-5  # the same optimum, to polr's tolerance


def test_cluster_robust_se_is_the_sandwich_over_participants():
    """Second route: bread = the inverse observed information, meat = the sum over clusters of
    the outer product of the cluster's summed scores, with statsmodels' small-sample factor
    G/(G-1) (N-1)/(N-K)."""
    from statsmodels.miscmodels.ordinal_model import OrderedModel

    y, x = ucla()
    clusters = np.arange(len(y)) // 4  # 100 "participants" of 4 answers
    fit = ordinal.fit_polr(y, x, list(x.columns), clusters=clusters)
    model = OrderedModel(
        pd.Series(pd.Categorical(y, ordered=True)), x.to_numpy(float), distr="logit"
    )
    full = model.fit(
        method="newton",
        disp=False,
        start_params=np.r_[
            fit.params, fit.thresholds[0], np.log(fit.thresholds[1] - fit.thresholds[0])
        ],
    )
    bread = np.linalg.inv(-model.hessian(full.params))
    scores = model.score_obs(full.params)
    sums = pd.DataFrame(scores).groupby(clusters).sum().to_numpy()
    n, k, g = len(y), len(full.params), sums.shape[0]
    cov = g / (g - 1) * (n - 1) / (n - k) * bread @ (sums.T @ sums) @ bread
    # statsmodels differentiates numerically: agreement to 1e-4, not to the last digit
    np.testing.assert_allclose(fit.cov, cov[:3, :3], rtol=1e-4)
    assert not np.allclose(fit.cov, np.diag(fit.se**2))


CONDITIONS = ["Silent", "Hand-crafted", "CommPlan"]


def simulated_items(n=12, seed=5):
    """Answers on 1..7 of two scales: CommPlan rated highest; participants differ in level."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n):
        person = rng.normal(0, 0.8)
        for c in CONDITIONS:
            level = 3.5 + 0.9 * CONDITIONS.index(c) + person
            rows.append(
                {
                    "participant": f"P{p + 1:02d}",
                    "condition": c,
                    **{
                        f"a{i}": int(np.clip(round(level + rng.normal(0, 0.8)), 1, 7))
                        for i in range(3)
                    },
                    "b0": int(np.clip(round(4 + rng.normal(0, 1)), 1, 7)),
                    "b1": 4,
                }
            )
    return pd.DataFrame(rows)


def test_every_item_and_scale_with_hypotheses():
    items = simulated_items()
    res = ordinal.analyze(items, {"A": ["a0", "a1", "a2"], "B": ["b0", "b1"]}, CONDITIONS)
    rows = res.rows
    assert set(rows["target"]) == {"a0", "a1", "a2", "b0", "A", "B"}
    # b1: every answer 4, nothing to model; said so
    assert res.failed == [
        {
            "target": "b1",
            "kind": "item",
            "reason": "every answer is 4: one category, nothing to model",
        }
    ]
    assert (rows["note"] == "").all()  # 12 participants: every model tested
    a = rows[(rows["target"] == "A")].set_index("contrast")
    assert list(a.index) == ["H1", "H2", "Hand-crafted - Silent", "CommPlan - Silent"]
    assert a.at["H1", "n_answers"] == 12 * 3 * 3 and a.at["H1", "n_participants"] == 12
    assert a.at["H1", "log_or"] > 0 and a.at["H1", "p"] < 0.001
    assert a.at["H1", "log_or"] == pytest.approx(a.at["CommPlan - Silent", "log_or"])
    assert a.at["H1", "odds_ratio"] == pytest.approx(np.exp(a.at["H1", "log_or"]))
    assert a.at["H1", "ci_low"] < a.at["H1", "odds_ratio"] < a.at["H1", "ci_high"]
    p1, p2 = a.at["H1", "p"], a.at["H2", "p"]  # Holm over the two hypotheses
    assert a.at["H1", "p_holm"] == pytest.approx(
        min(1, 2 * p1) if p1 <= p2 else max(min(1, 2 * p2), p1)
    )
    # the scale's condition effect from stacked items equals refitting by hand
    long = items.melt(
        id_vars=["participant", "condition"],
        value_vars=["a0", "a1", "a2"],
        var_name="item",
        value_name="value",
    )
    x = np.column_stack(
        [(long["condition"] == c).to_numpy(float) for c in CONDITIONS[1:]]
        + [(long["item"] == i).to_numpy(float) for i in ("a1", "a2")]
    )
    fit = ordinal.fit_polr(long["value"], x, ["h", "c", "i1", "i2"], long["participant"])
    assert a.at["CommPlan - Silent", "log_or"] == pytest.approx(fit.params[1], rel=1e-9)
    assert a.at["CommPlan - Silent", "se"] == pytest.approx(np.sqrt(fit.cov[1, 1]), rel=1e-9)


def test_a_two_person_pilot_gets_estimates_and_no_tests():
    """Two participants: every model has more parameters than participants; no p-value and
    no traceback, whether the answers separate or not."""
    items = simulated_items(n=2)
    res = ordinal.analyze(items, {"A": ["a0", "a1", "a2"]}, CONDITIONS)
    assert len(res.rows) + len(res.failed) > 0
    assert res.rows["p"].isna().all() and res.rows["note"].str.startswith("no test: 2 ").all()


def test_analyze_writes_the_ordinal_models_beside_the_scale_means(tmp_path, capsys):
    """A study with simulated answers (the questionnaire test's helper): stats.json's
    questionnaire has `ordinal` with every item and scale; the CSV and Markdown are written."""
    import shutil

    from commplan_study.cli import main
    from commplan_study.design.protocol import builtin_path
    from test_analysis_questionnaire import simulated_answers
    from test_analysis_trials import study_rows, write_study

    study = write_study(tmp_path / "S", study_rows(6))
    shutil.copy(builtin_path("quick"), study / "protocol.toml")
    simulated_answers(study, 6)
    assert main(["analyze", str(study)]) == 0
    capsys.readouterr()
    doc = json.loads((study / "results" / "stats.json").read_text())["questionnaire"]
    est = pd.DataFrame(doc["ordinal"]["estimates"])
    scales = set(doc["scales"])
    items = {i for s in doc["scales"].values() for i in s["items"]}
    fitted = set(est["target"]) | {f["target"] for f in doc["ordinal"]["not_fitted"]}
    assert fitted == scales | items
    fluency = est[(est["target"] == "fluency") & (est["contrast"] == "H1")].iloc[0]
    assert fluency["n_participants"] == 6 and fluency["log_or"] > 0
    # 6 participants, 2 condition + 3 item effects and up to 6 thresholds: no test, said why
    assert fluency["p"] is None and fluency["note"].startswith("no test: 6 participants for")
    table = pd.read_csv(study / "results" / "questionnaire_ordinal.csv")
    assert len(table) == len(est)
    assert (
        "| fluency | scale | H1 |" in (study / "results" / "questionnaire_ordinal.md").read_text()
    )
