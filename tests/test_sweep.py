"""`sweep`: the grid, the paired statistics, argument errors, and (slow) a run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
from statsmodels.stats.weightstats import DescrStatsW

from commplan_study.benchmarks.sweep import grid, mean_ci
from commplan_study.cli import main


def test_grid_is_every_combination_first_setting_slowest():
    g = grid([("population.a", [0, 1]), ("planner.b", [True, False, True])])
    assert len(g) == 6 and g[0] == {"population.a": 0, "planner.b": True}
    assert [p["population.a"] for p in g] == [0, 0, 0, 1, 1, 1]


def test_mean_ci_is_the_t_interval():
    x = np.random.default_rng(3).normal(-4, 10, 31)
    c = mean_ci(x)
    lo, hi = DescrStatsW(x).tconfint_mean(alpha=0.05)
    assert c["ci95"] == pytest.approx([lo, hi]) and c["mean"] == pytest.approx(x.mean())
    assert c["se"] == pytest.approx(x.std(ddof=1) / np.sqrt(31))


@pytest.mark.parametrize("argv, needle", [
    (["--set", "population.listen_slowdown=0,2"], "population.listen_slowdown"),
    (["--set", "population.nope=1"], "unknown population parameter"),
    (["--set", "study.seed=1,2"], "SECTION one of population, planner"),
    (["--set", "population.annoyance"], "expected SECTION.FIELD=a,b,c"),
    (["--set", "population.annoyance=0", "--set", "population.annoyance=1"], "set twice"),
])
def test_bad_settings_get_one_line_and_status_2(argv, needle, capsys, tmp_path):
    fig = tmp_path / "f.png"
    assert main_exit(["sweep", "quick", *argv, "--figure", str(fig)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not fig.exists()


def main_exit(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


@pytest.mark.slow
def test_sweep_runs_paired_trials_and_draws_the_figure(tmp_path, capsys):
    fig = tmp_path / "s.png"
    assert main(["sweep", "quick", "--set", "population.preset=mirror,none", "--trials", "2",
                 "--figure", str(fig), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [p["set"] for p in out["points"]] == [{"population.preset": "mirror"},
                                                 {"population.preset": "none"}]
    for p in out["points"]:
        d = p["contrasts"]["CommPlan - Silent"]
        c = p["conditions"]
        assert d["mean"] == pytest.approx(c["CommPlan"]["mean"] - c["Silent"]["mean"])
        assert c["Silent"]["messages_per_trial"] == 0
    assert fig.stat().st_size > 1000
