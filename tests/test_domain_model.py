"""The robot's model of her is its domain's: a study of Movers records Movers' model identity
(not the kitchen's embedded file's hash), and the demonstrators of a domain's embedded model
are refused as a study's people; the kitchen's are what they were."""

from __future__ import annotations

import pytest

from commplan_study.design.protocol import load_protocol
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.learning.model_file import model_sha256 as kitchen_model_sha256
from commplan_study.pipeline.prediction import model_sha256


def test_each_domain_hashes_its_own_model():
    kitchen, movers = load_protocol("hri2020"), load_protocol("movers")
    assert model_sha256(kitchen) == kitchen_model_sha256(None)  # the embedded kitchen file
    assert model_sha256(movers) != kitchen_model_sha256(None)
    assert model_sha256(movers) == model_sha256(load_protocol("movers"))  # stable


def test_a_model_file_is_hashed_as_a_file(tmp_path):
    f = tmp_path / "m.npz"
    f.write_bytes(b"not a model, but a file")
    d = load_protocol("movers").domain
    assert d.model_sha256(f) == d.model_sha256(str(f)) != d.model_sha256(None)


def test_the_embedded_models_demonstrators_are_refused_as_a_studys_people():
    d = load_protocol("movers").domain
    seed, people = d.demonstrations["seed"], d.demonstrations["people"]
    with pytest.raises(BadInput, match="demonstrators the movers domain's embedded model"):
        d.check_not_demonstrators(None, seed, [people], "movers.toml")
    d.check_not_demonstrators(None, seed, [people + 1], "movers.toml")  # not one of them
    d.check_not_demonstrators(None, seed + 1, [1], "movers.toml")  # other people


def test_each_domain_lists_its_ranged_assumptions():
    """`departures` and the robustness map read the domain's list: the kitchen's departures
    from the robot's model as before, Movers' ranged parameters by the generic default."""
    from commplan_study.benchmarks.robustness import assumptions

    kitchen, movers = load_protocol("hri2020"), load_protocol("movers")
    from commplan_study.domains.kitchen.simulated import departures_table

    assert kitchen.domain.departures(kitchen) == departures_table(kitchen.population())
    rows = movers.domain.departures(movers)
    section = movers.settings.population
    assert [r["name"] for r in rows] == [
        n for n in type(section).model_fields if getattr(getattr(section, n), "range", None)
    ]
    assert rows and all(r["range"][0] <= r["range"][1] and r["source"] for r in rows)
    assert {a["name"] for a in assumptions(movers)} <= {r["name"] for r in rows}
    touches = {r["name"]: r["touches"] for r in rows}
    assert touches["p_c1"] == touches["resumption_lag_s"] == "talking" and touches["speed"] == "all"
