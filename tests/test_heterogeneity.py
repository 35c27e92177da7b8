"""Issue 31's heterogeneity table (benchmarks.heterogeneity): read from each point's personalise
result, its spread computed from her drawn parameters, its differences the result's own."""

from __future__ import annotations

import json

import numpy as np
import pytest

from commplan_study.benchmarks import heterogeneity as H
from commplan_study.domains.kitchen import personalise as BP


def _result(p_c1, pref, gain):
    """A personalise result as `run_personalise` shapes it: the comparison made by its own
    `_compare` from per-person trials; CommPlan gains `gain` over Silent, the online robot 1 less."""

    def trial(reward, commands=0):
        return {
            "summary": {
                "shared_reward": reward,
                "completed": True,
                "task_time_s": 90.0,
                "n_robot_comm": commands,
            },
            "by_type": {"command": commands, "inform": 0, "ask": 0},
            "wall_s": 1.0,
        }

    ks = range(1, len(p_c1) + 1)
    rows = {
        "Silent": {k: trial(-300.0 + k) for k in ks},
        "CommPlan": {k: trial(-300.0 + k + gain + (k % 2), 3) for k in ks},
        "CommPlan-online": {k: trial(-300.0 + k + gain - 1 + (k % 2), 2) for k in ks},
    }
    cmp = BP._compare(rows)
    cmp.update(people=len(p_c1), own_tables_people=0)
    people = [{"k": k, "true": {"p_c1": c, "pref_l1": w}} for k, c, w in zip(ks, p_c1, pref)]
    # one more recovery person, not paired: not in the spread
    people.append({"k": 99, "true": {"p_c1": 0.0, "pref_l1": 1.0}})
    return {"protocol": "x", "people": people, "comparison": cmp, "online_recovery": {}}


def test_a_point_is_its_results_numbers(tmp_path):
    doc = _result([0.2, 0.5, 0.9, 0.6], [0.5, 0.5, 0.1, 0.7], gain=10.0)
    p = H.point(doc, "mid")
    assert p["sd"]["p_c1"] == pytest.approx(np.std([0.2, 0.5, 0.9, 0.6], ddof=1))
    assert p["sd"]["pref_l1"] == pytest.approx(np.std([0.5, 0.5, 0.1, 0.7], ddof=1))
    assert p["commplan_silent"]["mean"] == pytest.approx(10.0 + np.mean([1, 0, 1, 0]))
    assert p["against_commplan"]["CommPlan-online"]["mean"] == pytest.approx(-1.0)
    assert set(p["against_commplan"]) == {"CommPlan-online"}  # only the robots it ran
    assert p["silent"] == pytest.approx(np.mean([-299, -298, -297, -296]))
    text = H.render([p, H.point(_result([0.6] * 3, [0.5] * 3, 0.0), "none")], "cmd")
    assert "| mid | 4 | 0.29 | 0.25 | -297.5 | +10.5 [" in text
    assert "| none | 3 | 0.00 | 0.00 |" in text
    assert "| CommPlan | 3.0/0.0/0.0 | 3.0/0.0/0.0 |" in text


def test_update_readme_writes_the_block_and_bad_input_is_one_line(tmp_path, capsys):
    a = tmp_path / "a.json"
    a.write_text(json.dumps(_result([0.2, 0.5, 0.9], [0.5, 0.4, 0.1], 5.0)))
    page = tmp_path / "README.md"
    page.write_text(f"# x\n\n{H.BEGIN}\nold\n{H.END}\n\nafter\n")
    assert H.main([f"a={a}", "--update-readme", str(page)]) == 0
    text = page.read_text()
    assert "old" not in text and "| a | 3 |" in text and text.endswith("after\n")
    before = page.read_text()
    (tmp_path / "bad.json").write_text('{"protocol": "x"}')
    for args in ([str(a)], [f"b={tmp_path / 'missing.json'}"], [f"b={tmp_path / 'bad.json'}"]):
        capsys.readouterr()
        assert H.main([*args, "--update-readme", str(page)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "heterogeneity:" in err
    assert page.read_text() == before  # nothing half-written
