"""Independent demonstrators: the model file says who it learned from, and a study whose
participants include them is refused before anything is written."""

from __future__ import annotations

import re

import pytest

from commplan_study import vocabulary
from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.learning.model_file import (
    check_not_demonstrators,
    model_demonstrators,
    model_sha256,
)
from commplan_study.runner.directory import open_study
from test_protocol import tiny_text


@pytest.fixture(scope="module")
def own_model(tmp_path_factory):
    """A model learned from people 1-2 of population seed 5."""
    root = tmp_path_factory.mktemp("own")
    assert (
        main(
            [
                "demos",
                "--out",
                str(root / "demos"),
                "--people",
                "2",
                "--trials",
                "2",
                "--seed",
                "5",
            ]
        )
        == 0
    )
    assert main(["learn", str(root / "demos"), "--out", str(root / "model.npz")]) == 0
    return root / "model.npz"


def test_the_embedded_model_names_its_demonstrators():
    assert model_demonstrators() == {
        "population_seed": vocabulary.DEMONSTRATOR_SEED,
        "participants": [1, 2, 3],
    }


def test_a_learned_model_records_its_demonstrators(own_model):
    assert model_demonstrators(own_model) == {"population_seed": 5, "participants": [1, 2]}


@pytest.mark.parametrize("name", ["hri2020", "quick"])
def test_the_default_protocols_do_not_use_the_demonstrators(name, tmp_path):
    proto = load_protocol(name)
    check_not_demonstrators(proto.model_path(), proto.study.seed, range(1, 10000), name)
    assert vocabulary.DEMONSTRATOR_SEED not in (proto.study.seed, proto.settings.pilot.seed)
    with open_study(proto, tmp_path / "s") as study:
        assert study.manifest.meta["model_sha256"] == model_sha256(None)


def _protocol_with(tmp_path, model, seed: int):
    text = tiny_text(seed=seed)
    assert "\np_a = 0.01\n" in text
    text = text.replace("\np_a = 0.01\n", f'\nmodel = "{model.name}"\np_a = 0.01\n', 1)
    path = tmp_path / "p.toml"
    path.write_text(text)
    # the model file is named relative to the protocol's folder
    (tmp_path / model.name).write_bytes(model.read_bytes())
    return path


def test_run_refuses_a_study_of_the_models_demonstrators(own_model, tmp_path, capsys):
    path = _protocol_with(tmp_path, own_model, seed=5)
    assert main(["run", str(path), "--out", str(tmp_path / "study"), "--workers", "1"]) == 2
    # the refusal, on one line (a design warning, wrapped at 80 columns, may precede it)
    lines = [x for x in capsys.readouterr().err.strip().splitlines() if "error:" in x]
    assert len(lines) == 1
    err = lines[0]
    assert re.search(r"study\.seed.*P01, P02.*demonstrators", err), err
    assert not (tmp_path / "study").exists()  # nothing half-written
    assert (
        main(
            [
                "session",
                str(path),
                "--study",
                str(tmp_path / "study"),
                "--participant",
                "1",
                "--no-wait",
            ]
        )
        == 2
    )
    assert "demonstrators" in capsys.readouterr().err


def test_a_study_of_other_people_runs_with_the_named_model(own_model, tmp_path):
    path = _protocol_with(tmp_path, own_model, seed=6)
    proto = load_protocol(path)
    assert proto.model_path() == tmp_path / own_model.name
    with open_study(proto, tmp_path / "study") as study:
        assert study.manifest.meta["model_sha256"] == model_sha256(own_model)
        assert study.manifest.meta["model_sha256"] != model_sha256(None)


def test_a_protocol_may_not_draw_from_the_demonstrator_seed():
    text = tiny_text(seed=vocabulary.DEMONSTRATOR_SEED)
    with pytest.raises(BadInput, match="demonstrators"):
        parse_protocol(text.encode())
    with pytest.raises(BadInput, match="pilot.seed equals study.seed"):
        parse_protocol(tiny_text(seed=7117).encode())


def test_trial_refuses_the_demonstrators_and_takes_a_model(own_model, tmp_path, capsys):
    out = tmp_path / "t.mcap"
    assert (
        main(
            [
                "trial",
                "--condition",
                "greedy",
                "--out",
                str(out),
                "--model",
                str(own_model),
                "--study-seed",
                "5",
                "--participant",
                "2",
                "--max-steps",
                "5",
            ]
        )
        == 2
    )
    assert "demonstrators" in capsys.readouterr().err and not out.exists()
    assert (
        main(
            [
                "trial",
                "--condition",
                "greedy",
                "--out",
                str(out),
                "--model",
                str(own_model),
                "--study-seed",
                "6",
                "--participant",
                "2",
                "--max-steps",
                "5",
            ]
        )
        == 0
    )
