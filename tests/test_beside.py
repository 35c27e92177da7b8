"""Two studies of the same people side by side (pipeline.beside, issue 32's replication with the
tuned cost): a robot that does not read [planner.cost] gives the same trials in both, and the
paired difference is the studies' own per-participant difference."""

from __future__ import annotations

import re

import numpy as np
import pytest

from commplan_study.errors import BadInput
from commplan_study.pipeline import beside as B
from commplan_study.runner.study import run_study
from commplan_study.runner.tables import load
from test_protocol import tiny_text


def _protocol(tmp, name, cost="", participants=3):
    text = tiny_text(
        participants=participants, repetitions=1, training=False, conditions=["greedy", "CommPlan"]
    )
    for key, value in (("scenarios", 4), ("depth", 5), ("trials", 3)):
        text, n = re.subn(rf"(?m)^{key} = \d+", f"{key} = {value}", text, count=1)
        assert n == 1
    path = tmp / f"{name}.toml"
    path.write_text(text + cost)
    return path


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("beside")
    a, b = tmp / "A", tmp / "B"
    run_study(_protocol(tmp, "a"), a, workers=1, progress=False)
    # a planner that thinks a command costs 20 times more: CommPlan's trials may change, greedy's
    # cannot
    cost = "\n[planner.cost.command]\nrho_a = 20.0\n"
    run_study(_protocol(tmp, "b", cost), b, workers=1, progress=False)
    return tmp, a, b


def test_beside_pairs_the_same_people_and_checks_the_untouched_robot(studies):
    tmp, a, b = studies
    doc = B.beside(a, b, "paper", "tuned")
    greedy, cp = doc["conditions"]["greedy"], doc["conditions"]["CommPlan"]
    assert greedy["identical"] and greedy["difference"]["mean"] == 0
    assert greedy["wilcoxon_p"] is None
    ta, tb = load(a).table, load(b).table
    pa = ta[ta.condition == "CommPlan"].set_index("participant")["shared_reward"]
    pb = tb[tb.condition == "CommPlan"].set_index("participant")["shared_reward"]
    assert cp["difference"]["mean"] == pytest.approx(float((pb - pa.loc[pb.index]).mean()))
    assert cp["participants"] == 3
    text = B.render(doc)
    assert "| greedy |" in text and "| CommPlan |" in text and "tuned - paper" in text
    np.testing.assert_allclose(cp["shared_reward_a"], [pa.mean(), pa.std(ddof=1) / np.sqrt(3)])


def test_beside_refuses_studies_of_other_people(studies, tmp_path):
    tmp, a, _ = studies
    c = tmp_path / "C"
    run_study(_protocol(tmp_path, "c", participants=2), c, workers=1, progress=False)
    with pytest.raises(BadInput, match="expected the same completed trials"):
        B.beside(a, c, "a", "c")


def test_beside_writes_its_block_and_bad_input_is_one_line(studies, tmp_path, capsys):
    tmp, a, b = studies
    page = tmp_path / "page.md"
    page.write_text(f"# x\n\n{B.BEGIN}\nSTALE-TABLE\n{B.END}\n")
    assert (
        B.main(
            [
                str(a),
                str(b),
                "--label-a",
                "paper",
                "--label-b",
                "tuned",
                "--update-readme",
                str(page),
            ]
        )
        == 0
    )
    text = page.read_text()
    assert "STALE-TABLE" not in text and "| CommPlan |" in text
    assert str(page) not in text  # the command it records leaves out where it was written
    page.write_text("# no block\n")
    assert B.main([str(a), str(b), "--update-readme", str(page)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "beside" in err[0]
