"""The online posterior's calibration check (domains.kitchen.online recovery --types-from-prior):
P(v | D) - [true = v] has mean 0 when the people are the model's prior and the model is theirs."""

from __future__ import annotations

import numpy as np
import pytest

from commplan_study.domains.kitchen import online as O

GRID = np.array([1 / 6, 1 / 2, 5 / 6])


def _people(posteriors, trues):
    return [{"p_c1": {"p": list(p), "true": float(t)}} for p, t in zip(posteriors, trues)]


def test_calibration_is_zero_for_a_calibrated_posterior_and_not_for_a_biased_one():
    trues = np.repeat(GRID, 4)  # balanced, as --types-from-prior makes them
    # the prior itself, and the truth itself: both calibrated, whatever they tell
    for post in (np.full((12, 3), 1 / 3), np.eye(3)[np.repeat([0, 1, 2], 4)]):
        for c in O.calibration(_people(post, trues), "p_c1", GRID):
            assert c["share_true"] == pytest.approx(1 / 3)
            assert c["difference"]["mean"] == pytest.approx(0.0, abs=1e-12)
    # a posterior that reads everyone as less compliant than she is
    rng = np.random.default_rng(3)
    biased = np.clip(np.array([0.5, 0.3, 0.2]) + 0.02 * rng.standard_normal((12, 3)), 0, 1)
    cal = O.calibration(_people(biased / biased.sum(1, keepdims=True), trues), "p_c1", GRID)
    low, high = cal[0]["difference"], cal[2]["difference"]
    assert low["ci95"][0] > 0 and high["ci95"][1] < 0


@pytest.mark.slow
def test_types_from_prior_gives_person_k_the_models_type_k(tmp_path):
    result = O.recovery("quick", n=2, trials=3, scenarios=4, types_from_prior=True)
    types = result["types"]
    for k, person in enumerate(result["people"]):
        for name in ("p_c1", "pref_l1"):
            assert person[name]["true"] == types[k][name]
    cal = result["parameters"]["p_c1"]["calibration"]
    assert [c["value"] for c in cal] == pytest.approx(sorted({t["p_c1"] for t in types}))
    assert sum(c["mean_posterior"] for c in cal) == pytest.approx(1.0)


def test_types_from_prior_refuses_an_n_that_is_not_a_multiple_of_the_types(capsys):
    assert O.main(["recovery", "--people", "10", "--types-from-prior"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--people: expected a multiple of the 9 types" in err
