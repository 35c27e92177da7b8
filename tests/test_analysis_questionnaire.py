"""`analyze` of a study whose participants answered the questionnaire: scale scores, Cronbach's
alpha, Friedman and pairwise Wilcoxon per scale, in Table 1's files and the JSON."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pytest

from analysis.stats import cronbach_alpha
from commplan_study.cli import main
from commplan_study.design.protocol import builtin_path
from commplan_study.design.questionnaire import QuestionnaireSection
from commplan_study.runner.manifest import AnswerStore
from test_analysis_trials import CONDITIONS, study_rows, write_study


def test_alpha_of_parallel_items_is_spearman_brown():
    """k parallel items (one true score plus independent noise, reliability r each): alpha
    estimates k r / (1 + (k - 1) r), the Spearman-Brown reliability of their sum."""
    rng = np.random.default_rng(7)
    n, k, r = 40_000, 4, 0.5
    true = rng.normal(0, np.sqrt(r), n)
    items = true[:, None] + rng.normal(0, np.sqrt(1 - r), (n, k))
    assert cronbach_alpha(items) == pytest.approx(k * r / (1 + (k - 1) * r), abs=0.01)
    assert cronbach_alpha(np.repeat(true[:50, None], 3, axis=1)) == pytest.approx(1.0)
    independent = rng.normal(size=(n, k))
    assert abs(cronbach_alpha(independent)) < 0.02
    assert np.isnan(cronbach_alpha(items[:, :1]))  # one item: no alpha
    with_gap = items[:100].copy()
    with_gap[0, 0] = np.nan  # incomplete responses are left out
    assert cronbach_alpha(with_gap) == pytest.approx(cronbach_alpha(items[1:100]))


def simulated_answers(study, n_participants, seed=0) -> dict:
    """Each participant rates each condition around her own level for it (CommPlan best); the
    items of a scale share that level, reverse items are answered reversed."""
    rng = np.random.default_rng(seed)
    q = QuestionnaireSection()
    store = AnswerStore(study / "study.sqlite")
    given = {}
    for p in range(1, n_participants + 1):
        person = rng.normal(0, 0.7)
        for c in CONDITIONS:
            level = 3.2 + 1.1 * CONDITIONS.index(c) + person
            answers = {}
            for item in q.items:
                v = int(np.clip(round(level + rng.normal(0, 0.6)), 1, q.points))
                answers[item.id] = q.points + 1 - v if item.reverse else v
            store.store(f"P{p:02d}", "questionnaire", c, answers)
            given[(f"P{p:02d}", c)] = answers
    store.close()
    return given


def test_analyze_prints_the_scales_alpha_and_tests(tmp_path, capsys):
    n = 8
    study = write_study(tmp_path / "S", study_rows(n))
    shutil.copy(builtin_path("quick"), study / "protocol.toml")  # the default forms
    given = simulated_answers(study, n)

    assert main(["analyze", str(study)]) == 0
    out = capsys.readouterr().out
    for scale in ("fluency", "contribution", "trust", "teammate"):
        assert re.search(rf"{scale} \(α = 0\.\d\d\)", out), out
    assert "Table 1b: Questionnaire scales" in out
    assert sum("Friedman" in line and "χ²(2)" in line for line in out.splitlines()) == 2 + 4

    doc = json.loads((study / "results" / "stats.json").read_text())
    q = doc["questionnaire"]
    assert q["n_responses"] == n * 3 and q["n_participants"] == n
    fluency = q["scales"]["fluency"]
    assert fluency["items"] == ["fluency_1", "fluency_2", "fluency_3", "fluency_4"]
    assert 0.6 < fluency["alpha"] <= 1
    assert fluency["friedman"]["df"] == 2 and fluency["friedman"]["p"] < 0.01
    assert [(r["a"], r["b"]) for r in fluency["pairwise"]] == [
        ("CommPlan", "Silent"),
        ("CommPlan", "Hand-crafted"),
        ("Hand-crafted", "Silent"),
    ]
    assert fluency["summary"]["CommPlan"]["mean"] > fluency["summary"]["Silent"]["mean"]
    # a participant's score: the mean of her items, "felt awkward" reversed
    a = given[("P03", "CommPlan")]
    row = next(r for r in q["scores"] if r["participant"] == "P03" and r["condition"] == "CommPlan")
    assert row["fluency"] == pytest.approx(
        (a["fluency_1"] + a["fluency_2"] + a["fluency_3"] + 8 - a["fluency_4"]) / 4
    )
    assert "Table 1b" in (study / "results" / "table1.md").read_text()
    assert r"\label{tab:questionnaire}" in (study / "results" / "table1.tex").read_text()
    header = (study / "results" / "table1.csv").read_text().splitlines()[0]
    assert "fluency_mean" in header and "shared_reward_mean" in header
    scores = (study / "results" / "questionnaire_scores.csv").read_text().splitlines()
    assert scores[0] == "participant,condition,fluency,contribution,trust,teammate"
    assert len(scores) == 1 + n * 3


def test_one_participant_so_far_gives_scores_not_tests(tmp_path, capsys):
    study = write_study(tmp_path / "S", study_rows(3))
    given = simulated_answers(study, 1)  # no protocol copy: the default forms
    assert main(["analyze", str(study), "--json"]) == 0
    q = json.loads(capsys.readouterr().out)["questionnaire"]
    assert len(q["scores"]) == 3 and q["n_participants"] == 1
    for scale in ("fluency", "contribution", "trust", "teammate"):  # each scale described
        s = q["scales"][scale]
        assert (
            s["friedman"] is None and s["pairwise"] == [] and "need at least 2" in s["not_tested"]
        )
        assert set(s["summary"]) == set(CONDITIONS) and s["summary"]["Silent"]["n"] == 1
    trust = [given[("P01", "CommPlan")][f"trust_{i}"] for i in (1, 2)]
    assert q["scales"]["trust"]["summary"]["CommPlan"]["mean"] == pytest.approx(np.mean(trust))
    assert main(["analyze", str(study)]) == 0
    assert "Table 1b" in capsys.readouterr().out


def test_a_study_without_answers_has_no_questionnaire(tmp_path, capsys):
    study = write_study(tmp_path / "S", study_rows(3))
    assert main(["analyze", str(study), "--json"]) == 0
    assert "questionnaire" not in json.loads(capsys.readouterr().out)
