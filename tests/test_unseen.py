"""The study's people stay unseen: no built-in command but a run of the study protocol itself
(`run`, `replicate`, `session`, or `trial` asked for the study's participant) draws the people of
the study's seed. The demo, the power pool, the smoke protocol, the sweeps, the calibration and
every benchmark have people of their own."""

from __future__ import annotations

import pytest

from commplan_study.design.protocol import BUILTIN, load_protocol
from commplan_study.domains.kitchen import simulated

STUDY_SEED = load_protocol("hri2020").study.seed
# the protocols that are the study, or the same people under another robot (paired by person)
STUDY_PROTOCOLS = {"hri2020", "hri2020-tuned", "hri2020-personal", "hri2020-live"}


@pytest.mark.parametrize("name", sorted(set(BUILTIN) - STUDY_PROTOCOLS))
def test_a_builtin_protocol_that_is_not_the_study_has_people_of_its_own(name):
    proto = load_protocol(name)
    assert proto.study.seed != STUDY_SEED, f"{name} draws the study's people (seed {STUDY_SEED})"
    assert proto.settings.pilot.seed != STUDY_SEED
    sealed = load_protocol("hri2020").settings.confirmation.seed
    assert sealed not in (proto.study.seed, proto.settings.pilot.seed)


def test_a_sweep_and_its_headroom_draw_only_pilot_people(monkeypatch):
    """The sweep's worker draws each person it runs; record every population seed it uses."""
    from commplan_study.benchmarks.sweep import run_sweep

    seen = []
    draw = simulated.Population.participant

    def spy(self, seed, k):
        seen.append(int(seed))
        return draw(self, seed, k)

    monkeypatch.setattr(simulated.Population, "participant", spy)
    proto = load_protocol("hri2020")
    run_sweep(
        proto,
        [("planner.scenarios", [10]), ("planner.depth", [10]), ("planner.budget.trials", [1])],
        trials=2,
        workers=1,
        conditions=("Silent", "CommPlan"),
    )
    assert seen and set(seen) == {proto.settings.pilot.seed}


def test_the_results_pages_headroom_interval_is_over_people_not_trials():
    """Two trials of one person are not independent: the interval is the t interval of the
    people's means (n = people), wider than one that took 30 trials of 15 people as 30."""
    import numpy as np
    from scipy import stats

    from commplan_study.pipeline.results import clustered_ci

    rng = np.random.default_rng(5)
    person = rng.normal(0, 10, 15)
    values = [(k, person[k] + rng.normal(0, 1)) for k in range(15) for _ in range(2)]
    ci = clustered_ci(values)
    means = [np.mean([v for j, v in values if j == k]) for k in range(15)]
    half = stats.t.ppf(0.975, 14) * np.std(means, ddof=1) / np.sqrt(15)
    assert ci["n"] == 15
    assert ci["ci95"] == pytest.approx([np.mean(means) - half, np.mean(means) + half])
    naive = stats.t.ppf(0.975, 29) * np.std([v for _, v in values], ddof=1) / np.sqrt(30)
    assert half > naive
    assert clustered_ci([(1, 3.0), (1, 4.0)]) is None  # one person: no interval
