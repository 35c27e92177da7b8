"""The hypotheses in the protocol (`[hypotheses]`, `commplan_study.design.hypotheses`): one
definition that prereg states and every model of the analysis tests, the TOST reads and
`prereg --predict` predicts. The defect (issue 44): with a fourth condition the mixed model
silently switched to "last - other" contrasts while prereg still stated H1 and H2."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import glmm, mixed, ordinal
from analysis.report import analyze
from analysis.trials import Trials
from commplan_study.cli import main
from commplan_study.design import hypotheses as H
from commplan_study.design import prereg
from commplan_study.design.protocol import load_protocol
from commplan_study.errors import BadInput
from commplan_study.pipeline import prediction
from commplan_study.pipeline.results import hypothesis
from commplan_study.runner.directory import PROTOCOL_COPY
from commplan_study.runner.tables import study_hypotheses

REPO = Path(__file__).resolve().parents[1]
FOUR = ["Silent", "Hand-crafted", "CommPlan", "Oracle"]

STATED = """
[hypotheses.H1]
contrast = "CommPlan - Silent"
measures = { shared_reward = "higher" }
[hypotheses.H3]
contrast = "Oracle - CommPlan"
measures = { shared_reward = "higher", task_time_s = "lower" }
equivalence = true
"""


def _protocol(tmp_path, extra="", conditions=FOUR, name="four"):
    path = tmp_path / f"{name}.toml"
    listed = ", ".join(f'"{c}"' for c in conditions)
    path.write_text(f'extends = "hri2020"\n[study]\nconditions = [{listed}]\n{extra}')
    return path


def _trials(conditions, n=12, seed=5) -> pd.DataFrame:
    """A within-subject study of `conditions` (each twice in a row, a rotated order): shared
    reward and task time with condition effects, messages (none for Silent) and collisions."""
    rng = np.random.default_rng(seed)
    effect = {"Silent": -290.0, "Hand-crafted": -300.0, "CommPlan": -240.0, "Oracle": -220.0}
    rate = {"Silent": 0.0, "Hand-crafted": 4.0, "CommPlan": 5.0, "Oracle": 5.0}
    rows = []
    for i in range(n):
        u, position = rng.normal(0, 15), 2
        order = conditions[i % len(conditions) :] + conditions[: i % len(conditions)]
        for c in order:
            for rep in (1, 2):
                y = effect[c] + 6 * (rep - 1) + u + rng.normal(0, 20)
                rows.append(
                    {
                        "participant": f"P{i + 1:02d}",
                        "condition": c,
                        "repetition": rep,
                        "position": position,
                        "shared_reward": y,
                        "task_time_s": -y * 0.3 + rng.normal(0, 3),
                        "n_robot_comm": float(rng.poisson(rate[c])),
                        "collisions": float(rng.poisson(1.0)),
                    }
                )
                position += 1
    return pd.DataFrame(rows)


def _stated_in_prereg(text: str) -> dict[str, tuple[str, str]]:
    """The hypotheses a preregistration states: {name: (A, B)} from its Hypotheses section."""
    section = text.split("### Hypotheses", 1)[1].split("\n## ", 1)[0]
    found = re.findall(r"- \*\*(.+?)\*\*: .*?\((.+?)\) results in .* than .*\((.+?)\)\.", section)
    return {h: (a, b) for h, a, b in found}


def test_the_default_is_the_papers_and_hri2020_states_none():
    """hri2020 states no [hypotheses] (its settings and outputs unchanged): the paper's H1 and
    H2 on shared reward, H2 the one read as equivalence; in prereg as the paper words them."""
    assert "[hypotheses" not in (REPO / "protocols" / "hri2020.toml").read_text()
    p = load_protocol("hri2020")
    assert p.settings.hypotheses is None
    hyps = H.of_settings(p.settings)
    assert hyps == H.PAPER and H.contrasts(hyps) == mixed.HYPOTHESES
    assert [n for n, h in hyps.items() if h.equivalence] == ["H2"]
    text = prereg.render(p)
    assert _stated_in_prereg(text) == mixed.HYPOTHESES
    assert (
        "- **H2**: a robot that reasons about its multiple communications (CommPlan) results in "
        "a shared team reward higher than a robot that uses a developer-specified communication "
        "policy (Hand-crafted)." in text
    )
    assert "t tests of the H1 and H2 contrasts on Satterthwaite's" in text
    assert (
        "H1 and H2 are supported when the Holm-adjusted Wilcoxon test of CommPlan against that "
        "condition has p < alpha with CommPlan's shared reward higher." in text
    )
    assert 'H2\'s contrast is "equivalent within ±Δ" only when both one-sided tests reject' in text


def test_without_a_margin_prereg_says_h2_gets_no_equivalence_test():
    from types import SimpleNamespace

    from analysis.text import label

    none = SimpleNamespace(equivalence_margin={}, margin_rationale="")
    assert prereg._equivalence_lines(none, label, H.PAPER)[0] == (
        "No equivalence margin is stated: H2's contrast gets no equivalence test."
    )
    plain = {"H1": H.PAPER["H1"]}
    assert "no contrast gets" in prereg._equivalence_lines(none, label, plain)[0]


def test_without_hand_crafted_the_default_is_h1_alone(tmp_path):
    p = load_protocol(_protocol(tmp_path, conditions=["Silent", "CommPlan"], name="two"))
    assert H.contrasts(H.of_settings(p.settings)) == {"H1": ("CommPlan", "Silent")}
    assert "H1 is supported when" in prereg.render(p)


@pytest.mark.parametrize("stated", [False, True])
def test_with_a_fourth_condition_prereg_and_every_model_test_the_same_contrasts(tmp_path, stated):
    """Four conditions: the contrasts prereg states are those the mixed model, the TOST, the
    Poisson model and the ordinal models test, by the study's protocol copy (as `analyze STUDY`
    reads it); before, the models tested "Oracle - Silent", "Oracle - Hand-crafted" and
    "Oracle - CommPlan" under a prereg of H1 and H2."""
    path = _protocol(tmp_path, STATED if stated else "")
    study = tmp_path / "study"
    study.mkdir()
    (study / PROTOCOL_COPY).write_bytes(path.read_bytes())
    p = load_protocol(path)
    stated_in_prereg = _stated_in_prereg(prereg.render(p))
    declared = study_hypotheses(study)
    expected = (
        {"H1": ("CommPlan", "Silent"), "H3": ("Oracle", "CommPlan")}
        if stated
        else {"H1": ("CommPlan", "Silent"), "H2": ("CommPlan", "Hand-crafted")}
    )
    assert stated_in_prereg == declared == expected
    # the silent switch the protocol's hypotheses replace (a table read alone still has it)
    assert set(mixed.contrasts_to_test(FOUR)) == {f"Oracle - {c}" for c in FOUR[:3]}

    t = _trials(FOUR)
    result = analyze(
        Trials(table=t, source="study"),
        ["shared_reward", "task_time_s"],
        order_check=False,
        model=["lmm", "glmm"],
        margins={"shared_reward": 20.0},
        hypotheses=declared,
    )
    for m in ("shared_reward", "task_time_s"):
        lmm = result.measures[m].lmm
        got = {r["hypothesis"]: (r["a"], r["b"]) for r in lmm.contrasts.to_dict("records")}
        assert got == expected
    tost = result.measures["shared_reward"].lmm.equivalence
    assert list(tost["hypothesis"]) == list(expected)
    # the counts: Silent never talks, so the messages' model cannot test H1 and says so
    messages = result.counts["n_robot_comm"]
    assert set(messages.contrasts["hypothesis"]) == set(expected) - {"H1"}
    assert "H1 (Silent not in the model)" in messages.dropped
    assert set(result.counts["collisions"].contrasts["hypothesis"]) == set(expected)
    # the questionnaire's ordinal models: the same contrasts first, Holm over them
    rng = np.random.default_rng(2)
    items = t.groupby(["participant", "condition"], as_index=False).first()[
        ["participant", "condition"]
    ]
    for k in ("q1", "q2"):
        items[k] = rng.integers(1, 8, len(items)).astype(float)
    rows = ordinal.analyze(items, {"scale": ["q1", "q2"]}, FOUR, declared).rows
    named = rows[rows["p_holm"].notna()]
    assert set(named["contrast"]) == set(expected)


def test_a_stated_table_is_what_prereg_tost_and_prediction_read(tmp_path):
    p = load_protocol(_protocol(tmp_path, STATED))
    text = prereg.render(p)
    assert "t tests of the H1 and H3 contrasts" in text
    assert 'H3\'s contrast is "equivalent within ±Δ" only when both one-sided tests reject' in text
    assert (
        "- **H3**: the Oracle robot (Oracle) results in a shared team reward higher and a task "
        "time (s) lower than a robot that reasons about its multiple communications (CommPlan)."
        in text
    )
    # two first conditions: each hypothesis's own criterion
    assert "H3 when that of Oracle against CommPlan has p < alpha with Oracle's shared " in text
    # predicted: the hypotheses judged on the pilot's measure, and what the rules buy
    assert prediction.predicted_contrasts(p) == {
        "H1": ("CommPlan", "Silent"),
        "H3": ("Oracle", "CommPlan"),
        "Hand-crafted - Silent": ("Hand-crafted", "Silent"),
    }
    assert list(prediction.predicted_contrasts(load_protocol("hri2020"))) == [
        "H1",
        "H2",
        "Hand-crafted - Silent",
    ]


def test_a_lower_direction_is_supported_by_a_difference_below():
    measure = {
        "summary": {"A": {"mean": 80.0}, "B": {"mean": 95.0}},
        "pairwise": [{"a": "A", "b": "B", "p_holm": 0.001, "n": 15}],
        "friedman": {"p": 0.001},
    }
    assert hypothesis(measure, "A", "B", "lower")["verdict"] == "supported"
    assert hypothesis(measure, "A", "B")["verdict"] == "contradicted"


@pytest.mark.parametrize(
    "extra, expected",
    [
        (
            '[hypotheses.H3]\ncontrast = "CommPlan - Oracle-params"\n'
            'measures = { shared_reward = "higher" }\n',
            "field hypotheses: H3.contrast 'CommPlan - Oracle-params' names Oracle-params, which "
            "the study does not run; expected conditions of study.conditions (Silent, "
            "Hand-crafted, CommPlan, Oracle)",
        ),
        (
            '[hypotheses.H3]\ncontrast = "CommPlan vs Silent"\nmeasures = { shared_reward = "higher" }\n',
            "field hypotheses.H3.contrast: expected \"A - B\" (two conditions), got 'CommPlan vs Silent'",
        ),
        (
            '[hypotheses.H3]\ncontrast = "CommPlan - Robot"\nmeasures = { shared_reward = "higher" }\n',
            "field hypotheses.H3.contrast: unknown condition 'Robot'; expected one of",
        ),
        (
            '[hypotheses.H3]\ncontrast = "CommPlan - Silent"\nmeasures = { shared_reward = "up" }\n',
            "field hypotheses.H3.measures.shared_reward: got 'up'; expected 'higher' or 'lower'",
        ),
        (
            '[hypotheses.H3]\ncontrast = "CommPlan - Silent"\nmeasures = { reward = "higher" }\n',
            "field hypotheses.H3.measures: reward: not a measure; expected one of shared_reward",
        ),
        (
            '[hypotheses.H3]\ncontrast = "CommPlan - Silent"\nmeasures = {}\n',
            "field hypotheses.H3.measures: must not be empty",
        ),
        (
            '[hypotheses."H 3"]\ncontrast = "CommPlan - Silent"\nmeasures = { shared_reward = "higher" }\n',
            "field hypotheses: 'H 3' is not a plain name",
        ),
    ],
)
def test_a_bad_hypothesis_is_refused_in_one_line(tmp_path, capsys, extra, expected):
    path = _protocol(tmp_path, extra)
    with pytest.raises(BadInput) as err:
        load_protocol(path)
    assert str(err.value).startswith(f"{path}: {expected}")
    assert "\n" not in str(err.value)
    out = tmp_path / "prereg.md"
    assert main(["prereg", str(path), "--out", str(out)]) == 2
    said = capsys.readouterr().err.strip()
    assert expected in said and len(said.splitlines()) == 1 and not out.exists()


def test_a_hypothesis_of_a_condition_the_study_no_longer_runs_is_refused(tmp_path):
    """A protocol that drops a condition a stated hypothesis names (an `extends` that narrows
    the conditions) is refused, not tested on what is left."""
    path = _protocol(tmp_path, STATED)
    narrower = tmp_path / "narrower.toml"
    narrower.write_text(
        f'extends = "{path}"\n[study]\nconditions = ["Silent", "Hand-crafted", "CommPlan"]\n'
    )
    with pytest.raises(BadInput, match="names Oracle, which the study does not run"):
        load_protocol(narrower)


def test_a_csv_or_a_directory_without_its_protocol_has_no_declared_hypotheses(tmp_path):
    assert study_hypotheses(tmp_path / "t.csv") is None
    assert study_hypotheses(tmp_path) is None
    # and then the models' contrasts are what they were for a table read alone
    t = _trials(["Silent", "Hand-crafted", "CommPlan"])
    res = mixed.lmm(t, "shared_reward", ["Silent", "Hand-crafted", "CommPlan"])
    assert list(res.contrasts["hypothesis"]) == ["H1", "H2"]
    assert set(
        glmm.counts(t, "collisions", ["Silent", "Hand-crafted", "CommPlan"]).contrasts["hypothesis"]
    ) == {"H1", "H2"}


def _four_condition_study(root: Path, protocol: Path, n: int = 8) -> Path:
    """A study directory of four conditions (its manifest, placeholder logs and protocol copy),
    as `analyze STUDY` reads one."""
    from test_analysis_trials import summary, write_study

    rng = np.random.default_rng(4)
    effect = {"Silent": -290.0, "Hand-crafted": -300.0, "CommPlan": -240.0, "Oracle": -220.0}
    talk = {"Silent": 0, "Hand-crafted": 4, "CommPlan": 5, "Oracle": 5}
    rows = []
    for p in range(1, n + 1):
        pid = f"P{p:02d}"
        order = [FOUR[(p + i) % 4] for i in range(4)]
        plan = [("Silent", 0, True)] + [(c, r, False) for c in order for r in (1, 2)]
        for position, (c, rep, training) in enumerate(plan, start=1):
            reward = effect[c] + float(rng.normal(0, 20))
            rows.append(
                {
                    "participant": pid,
                    "position": position,
                    "condition": c,
                    "repetition": rep,
                    "training": int(training),
                    "log_path": f"logs/{pid}/{position:02d}-{c}-r{rep}.mcap",
                    "status": "completed",
                    "sha256": f"{pid}-{position}",
                    "summary_json": json.dumps(
                        summary(reward, round(-reward * 0.3, 1), comm=int(rng.poisson(talk[c])))
                    ),
                }
            )
    study = write_study(root, rows)
    (study / PROTOCOL_COPY).write_bytes(protocol.read_bytes())
    return study


@pytest.mark.parametrize("stated", [False, True])
def test_analyze_study_and_prereg_of_four_conditions_state_the_same_contrasts(
    tmp_path, capsys, stated
):
    """End to end: `prereg PROTOCOL` and `analyze STUDY --model lmm glmm` of its four-condition
    study name the same hypotheses; on the old code the models tested "Oracle - Silent",
    "Oracle - Hand-crafted" and "Oracle - CommPlan"."""
    path = _protocol(tmp_path, STATED if stated else "")
    study = _four_condition_study(tmp_path / "study", path)
    assert main(["prereg", str(path), "--out", str(tmp_path / "prereg.md")]) == 0
    stated_in_prereg = _stated_in_prereg((tmp_path / "prereg.md").read_text())
    out = tmp_path / "out"
    argv = ["analyze", str(study), "--model", "lmm", "glmm", "--out", str(out), "--json"]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    for m in ("shared_reward", "task_time_s"):
        lmm = doc["measures"][m]["lmm"]
        assert {c["hypothesis"]: (c["a"], c["b"]) for c in lmm["contrasts"]} == stated_in_prereg
        assert [e["hypothesis"] for e in lmm["equivalence"]] == list(stated_in_prereg)
    assert set(stated_in_prereg) == ({"H1", "H3"} if stated else {"H1", "H2"})
    messages = doc["counts"]["n_robot_comm"]  # Silent never talks: H1 is not in that model
    assert {c["hypothesis"] for c in messages["contrasts"]} == set(stated_in_prereg) - {"H1"}
