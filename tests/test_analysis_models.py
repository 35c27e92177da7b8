"""The equivalence test, the Poisson GLMM and the cumulative link mixed model of analysis/
without R: closed forms, known truths, a second reader (polr for a clmm without variance) and
`analyze --model lmm glmm clmm` of a study whose people answered. Against R itself:
tests/test_against_r.py."""

from __future__ import annotations

import json
import shutil
import sqlite3

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from analysis import clmm, equivalence, glmm, mixed, ordinal
from commplan_study.cli import main
from commplan_study.design.protocol import builtin_path
from commplan_study.runner.tables import load
from test_analysis_questionnaire import simulated_answers
from test_analysis_trials import study_rows, write_study

CONDITIONS = ["Silent", "Hand-crafted", "CommPlan"]


# ---------------------------------------------------------------- TOST


def test_tost_is_equivalent_exactly_when_the_90_interval_is_inside_the_margin():
    rng = np.random.default_rng(1)
    for _ in range(400):
        est, se, df = rng.normal(0, 10), rng.uniform(0.5, 8), rng.uniform(3, 100)
        r = equivalence.tost(est, se, df, 10.0)
        inside = -10 < r["ci90_low"] and r["ci90_high"] < 10
        assert r["equivalent"] == inside
        assert r["p_lower"] == pytest.approx(sps.t.sf((est + 10) / se, df))
        assert r["p_upper"] == pytest.approx(sps.t.cdf((est - 10) / se, df))
        assert r["p_tost"] == max(r["p_lower"], r["p_upper"])
        assert r["verdict"] == (
            "equivalent within ±10" if inside else "not shown equivalent within ±10"
        )


def test_tost_needs_both_one_sided_tests():
    """An estimate of 0 with a wide interval rejects neither; one near the margin with a tight
    interval rejects only one side: neither is "equivalent"."""
    wide = equivalence.tost(0.0, 20.0, 30, 10.0)
    assert wide["p_lower"] > 0.05 and wide["p_upper"] > 0.05 and not wide["equivalent"]
    edge = equivalence.tost(9.5, 1.0, 30, 10.0)
    assert edge["p_lower"] < 0.05 < edge["p_upper"] and not edge["equivalent"]
    tight = equivalence.tost(1.0, 1.0, 30, 10.0)
    assert tight["equivalent"] and tight["verdict"] == "equivalent within ±10"
    with pytest.raises(ValueError, match="margin"):
        equivalence.tost(1.0, 1.0, 30, 0.0)


# ---------------------------------------------------------------- Poisson GLMM


def _count_table(rng, n=40, sd=0.5, rates=(0.0, 1.2, 2.0)):
    rows = []
    for i in range(n):
        u = rng.normal(0, sd)
        for position, (c, rate) in enumerate(zip(CONDITIONS, rates), start=2):
            for rep in (1, 2):
                mu = rate * np.exp(u)
                rows.append(
                    {
                        "participant": f"P{i:02d}",
                        "condition": c,
                        "repetition": rep,
                        "position": position * 2 + rep - 2,
                        "n_robot_comm": int(rng.poisson(mu)),
                    }
                )
    return pd.DataFrame(rows)


def test_poisson_glmm_recovers_its_truth_and_leaves_out_a_silent_robot():
    """Silent sends nothing (every count 0): no rate, left out and said; CommPlan's rate ratio
    over Hand-crafted (2.0 / 1.2) and the participants' SD (0.5) recovered within their
    intervals; the quadrature has converged (10 nodes as 30)."""
    t = _count_table(np.random.default_rng(5)).drop(columns="position")
    res = glmm.counts(t, "n_robot_comm", CONDITIONS)
    assert res.conditions == ["Hand-crafted", "CommPlan"]
    assert res.dropped[0].startswith("condition Silent (every count 0")
    h = res.contrasts.iloc[0]
    assert (h["a"], h["b"]) == ("CommPlan", "Hand-crafted")
    assert h["ci_low"] < np.log(2.0 / 1.2) < h["ci_high"]
    assert 0.3 < res.fit.sigma < 0.7 and res.fit.converged
    many = glmm.counts(t, "n_robot_comm", CONDITIONS, nagq=30)
    np.testing.assert_allclose(res.fit.params, many.fit.params, atol=1e-5)
    assert 0.7 < res.dispersion < 1.3  # Poisson data: no overdispersion
    doc = res.to_json()
    assert doc["approximation"] == "adaptive Gauss-Hermite, 10 nodes"
    assert doc["n_trials"] == len(t) * 2 // 3  # the talking robots' trials


def test_poisson_glmm_refuses_what_is_not_a_count():
    t = _count_table(np.random.default_rng(2), n=6)
    t["n_robot_comm"] = t["n_robot_comm"].astype(float)
    t.loc[0, "n_robot_comm"] = 1.5
    with pytest.raises(ValueError, match="not a count"):
        glmm.counts(t, "n_robot_comm", CONDITIONS)
    t["n_robot_comm"] = 0
    with pytest.raises(ValueError, match="0 condition"):
        glmm.counts(t, "n_robot_comm", CONDITIONS)


def test_poisson_glmm_without_participant_variance_is_the_glm():
    """At sigma = 0 the GLMM is Poisson regression: statsmodels' GLM is the second reader."""
    import statsmodels.api as sm

    t = _count_table(np.random.default_rng(3), n=30, sd=0.0, rates=(0.8, 1.2, 2.0))
    # every participant the same total: no between-participant variance to find
    t["n_robot_comm"] = np.tile(t["n_robot_comm"].to_numpy()[:6], 30)
    res = glmm.counts(t, "n_robot_comm", CONDITIONS)
    assert res.fit.boundary
    d, x, names, _, _ = mixed.design(t, "n_robot_comm", CONDITIONS)
    assert names == res.fit.names
    ref = sm.GLM(d["n_robot_comm"].to_numpy(float), x, family=sm.families.Poisson()).fit()
    np.testing.assert_allclose(res.fit.params, ref.params, atol=1e-5)
    np.testing.assert_allclose(res.fit.se, ref.bse, rtol=1e-3)


# ---------------------------------------------------------------- CLMM


def test_clmm_without_participant_variance_is_polr():
    """Everyone gives the same answers (in another order of the items): the participants'
    variance is 0 and the cumulative link mixed model is MASS::polr's (analysis.ordinal, itself
    checked against polr): thresholds, effects and model-based SEs."""
    base = {  # each condition's answers overlap the others' (no separation)
        "Silent": [2, 3, 3, 4, 5, 4],
        "Hand-crafted": [3, 4, 4, 5, 2, 6],
        "CommPlan": [4, 5, 6, 6, 3, 5],
    }
    rows = [
        {"participant": f"P{p}", "condition": c, "item": i, "value": base[c][(i + p) % 6]}
        for p in range(10)
        for c in CONDITIONS
        for i in range(6)
    ]
    d = pd.DataFrame(rows)
    x = np.column_stack([(d["condition"] == c).to_numpy(float) for c in CONDITIONS[1:]])
    fit = clmm.fit_clmm(d["value"], x, d["participant"], ["HC", "CP"])
    ref = ordinal.fit_polr(d["value"], x, ["HC", "CP"])
    assert fit.sigma < 1e-4
    np.testing.assert_allclose(fit.params, ref.params, atol=1e-5)
    np.testing.assert_allclose(fit.thresholds, ref.thresholds, atol=1e-5)
    np.testing.assert_allclose(fit.se, ref.se, rtol=1e-3)


def test_clmm_says_why_a_model_is_not_fitted():
    items = pd.DataFrame(
        {
            "participant": ["P1", "P1", "P1", "P2", "P2", "P2"],
            "condition": CONDITIONS * 2,
            "x": [4] * 6,
        }
    )
    res = clmm.analyze(items, {"s": ["x"]}, CONDITIONS)
    assert res.rows.empty and "one category" in res.failed[0]["reason"]


# ---------------------------------------------------------------- analyze


def test_analyze_with_every_model(tmp_path, capsys):
    """`analyze STUDY --model lmm glmm clmm`: H1/H2 with Satterthwaite df, H2's TOST at the
    protocol's margin, the counts' GLMM and the scales' CLMM, in the report, the JSON and
    their files; --ddf Kenward-Roger names its method."""
    n = 8
    study = write_study(tmp_path / "S", study_rows(n))
    shutil.copy(builtin_path("quick"), study / "protocol.toml")  # hri2020's margins
    simulated_answers(study, n)
    out = tmp_path / "out"
    assert main(["analyze", str(study), "--model", "lmm", "glmm", "clmm", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "H2: CommPlan - Hand-crafted" in text and "t(" in text and "Satterthwaite df" in text
    assert "H2 TOST at ±20:" in text
    assert "Poisson GLMM" in text and "left out: condition Silent" in text
    assert "cumulative link mixed model" in text and "trust (" in text
    doc = json.loads((out / "stats.json").read_text())
    lmm = doc["measures"]["shared_reward"]["lmm"]
    assert lmm["ddf"] == "Satterthwaite" and lmm["equivalence"][1]["hypothesis"] == "H2"
    assert lmm["equivalence"][1]["margin"] == 20.0
    assert "n_robot_comm" in doc["counts"]
    q = doc["questionnaire"]["clmm"]
    scales = {m["target"] for m in q["models"] if m["kind"] == "scale"}
    assert scales == {"fluency", "contribution", "trust", "teammate"}
    for name in (
        "counts_glmm.md",
        "counts_glmm.csv",
        "questionnaire_clmm.md",
        "questionnaire_clmm.csv",
    ):
        assert (out / name).stat().st_size > 0
    assert (
        main(
            [
                "analyze",
                str(study),
                "--model",
                "lmm",
                "--ddf",
                "Kenward-Roger",
                "--json",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert doc["measures"]["shared_reward"]["lmm"]["ddf"] == "Kenward-Roger"


def test_glmm_of_a_study_models_its_stop_steps_and_says_when_an_older_one_has_none(
    tmp_path, capsys
):
    """The manifest's `stop_steps` (the runner's count from each log) is a count the GLMM models;
    a study made before the column (or with a trial that lacks it) says in one line that its
    stop steps are not modelled, and the other counts still are."""
    study = write_study(tmp_path / "S", study_rows(8))
    out = tmp_path / "out"
    assert main(["analyze", str(study), "--model", "glmm", "--out", str(out)]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "stop steps" in line]
    assert said == [
        f"warning: glmm: stop steps are not modelled: {study} has no count of them for every "
        "analysed trial (trials completed before the runner recorded stop_steps)"
    ]
    counts = json.loads((out / "stats.json").read_text())["counts"]
    assert "stop_steps" not in counts and "n_robot_comm" in counts
    rng = np.random.default_rng(3)
    with sqlite3.connect(study / "study.sqlite") as conn:
        conn.execute("ALTER TABLE trials ADD COLUMN stop_steps INTEGER")
        keys = conn.execute("SELECT participant, position FROM trials").fetchall()
        written = {(p, pos): int(rng.poisson(3.0)) for p, pos in keys}
        for (p, pos), n in written.items():
            conn.execute(
                "UPDATE trials SET stop_steps = ? WHERE participant = ? AND position = ?",
                (n, p, pos),
            )
    assert main(["analyze", str(study), "--model", "glmm", "--out", str(out)]) == 0
    assert "stop steps" not in capsys.readouterr().err
    stops = json.loads((out / "stats.json").read_text())["counts"]["stop_steps"]
    table = load(study).table
    assert list(table["stop_steps"]) == [
        written[(p, pos)] for p, pos in zip(table["participant"], table["position"])
    ]
    direct = glmm.counts(table, "stop_steps", CONDITIONS)  # the same model, on the same counts
    assert stops["n_trials"] == len(table) == 48
    assert stops["fixed"] == direct.to_json()["fixed"]


def test_clmm_of_a_study_without_answers_says_so_in_one_line(tmp_path, capsys):
    """Simulated people answer no questionnaire: `--model clmm` says it has nothing to fit (no
    answers invented, no table written) and the rest of the analysis runs; a CSV the same."""
    study = write_study(tmp_path / "S", study_rows(4))
    out = tmp_path / "out"
    assert main(["analyze", str(study), "--model", "clmm", "--out", str(out)]) == 0
    err = capsys.readouterr().err.splitlines()
    said = [line for line in err if "clmm:" in line]
    assert said == [
        f"warning: clmm: no questionnaire answers in {study} (simulated people answer "
        "none); the ordinal models need a study with people"
    ]
    assert not (out / "questionnaire_clmm.md").exists() and (out / "table1.md").exists()
    assert json.loads((out / "stats.json").read_text()).get("questionnaire") is None
    # the answers of one who returned, whom the protocol's [exclusions] leave out: the same
    shutil.copy(builtin_path("quick"), study / "protocol.toml")  # exclusions.returned = true
    simulated_answers(study, 1)
    with sqlite3.connect(study / "study.sqlite") as conn:
        conn.execute(
            "INSERT INTO returns (participant, how, returned_utc) "
            "VALUES ('P01', 'page', '2026-01-01T00:00:00Z')"
        )
    assert main(["analyze", str(study), "--model", "clmm", "--out", str(out)]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "clmm:" in line]
    assert said == [
        f"warning: clmm: every questionnaire answer in {study} is of a participant the "
        "protocol's [exclusions] leave out; no ordinal model fitted"
    ]
    csv = tmp_path / "t.csv"
    csv.write_text("participant,condition,shared_reward\nP1,Silent,1\nP1,CommPlan,2\n")
    assert main(["analyze", str(csv), "--model", "clmm"]) == 0
    said = [line for line in capsys.readouterr().err.splitlines() if "clmm:" in line]
    assert said == [
        f"warning: clmm: a CSV holds no questionnaire answers ({csv}); the ordinal models "
        "need a study with people"
    ]


# ---------------------------------------------------------------- the margin, stated before


def test_the_margin_is_the_protocols_and_prereg_states_it(tmp_path):
    from commplan_study.design import prereg
    from commplan_study.design.protocol import load_protocol
    from commplan_study.errors import BadInput

    proto = load_protocol(builtin_path("hri2020"))
    assert proto.settings.analysis.equivalence_margin == {"shared_reward": 20.0, "task_time_s": 6.0}
    text = prereg.render(proto)
    assert "±20 for Shared Reward (`shared_reward`), ±6 for Task Time (s)" in text
    assert "only when both one-sided tests reject" in text
    assert "Why this margin: 20 reward = 20 timesteps" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'extends = "hri2020"\n\n[analysis]\nequivalence_margin = { shared_reward = -5.0 }\n'
    )
    with pytest.raises(BadInput, match="equivalence_margin"):
        load_protocol(bad)
    bad.write_text(
        'extends = "hri2020"\n\n[analysis]\nequivalence_margin = { shared_rewrd = 5.0 }\n'
    )
    with pytest.raises(BadInput, match="shared_rewrd: not a measure"):  # a typo: no silent no-TOST
        load_protocol(bad)


def test_an_overdispersed_count_gets_a_random_effect_per_trial():
    """Gamma-Poisson counts (a trial's own rate): the Poisson GLMM's dispersion says so, and
    the model with an observation-level effect is fitted beside it, its trial SD near the
    gamma's (shape 1.5: log-scale SD about 0.9) and its SEs wider than the Poisson's."""
    rng = np.random.default_rng(12)
    t = _count_table(rng, n=30, sd=0.3, rates=(5.0, 5.0, 8.0))
    t["stop_steps"] = rng.poisson(rng.gamma(1.5, t["n_robot_comm"].clip(lower=1) / 1.5))
    res = glmm.counts(t, "stop_steps", CONDITIONS)
    assert res.dispersion > glmm.OVERDISPERSED and "overdispersed" in res.summary()
    wide = res.per_trial
    assert wide is not None and wide.fit.tau > 0.5 and wide.formula.endswith("(1 | trial), poisson")
    assert (wide.fit.se[1:] > res.fit.se[1:]).all()
    assert wide.to_json()["trial_sd"] == wide.fit.tau
    assert res.to_json()["overdispersed"]["formula"] == wide.formula
    calm = glmm.counts(_count_table(np.random.default_rng(5)), "n_robot_comm", CONDITIONS)
    assert calm.per_trial is None  # Poisson counts: no second model
