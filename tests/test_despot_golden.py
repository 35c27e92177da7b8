"""The compiled search against the Python DESPOT it replaced, on fixed beliefs at equal effort.

`data/despot_python_decisions.json` holds what the previous (numpy/Python object tree) search
decided on 54 fixed particle sets: Tiger (closed-form lower bound and default-policy rollout),
Tag (lambda 0.01, beliefs along a fixed path), RockSample(7,8) (beliefs after checks and moves)
and the kitchen's CommPlan POMDP (beliefs along one simulated trial, K 100 / D 30 and K 500 /
D 90). It was recorded with that search before it was replaced and is never regenerated from the
new one (the kitchen cases were recorded again with it when the kitchen's bounds changed). The
compiled search keeps the reference's semantics and sums in the same order (numpy's pairwise
sum for a node's step reward), so every decision, node count and root bound is equal exactly.

Exact equality is sound because every number under the search is our own IEEE arithmetic in a
fixed order: the discount powers are exactly rounded (`discount_powers`), the benchmark MDPs'
expectations are summed in a fixed order (not by `np.einsum`, whose kernel depends on the CPU),
and the scenarios' random numbers are `Generator.random`, whose stream NumPy keeps. Node counts
are sensitive to the last bit of the discount powers; case 31 was once recorded on a machine
whose `gamma ** np.arange(91)` differed there (see the data file's note).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.solver.despot import Despot

# the recorded cases name K and D as the Python search did
_PAPER = {"n_scenarios": "K", "depth": "D"}
CASES = json.loads((Path(__file__).parent / "data" / "despot_python_decisions.json").read_text())[
    "cases"
]


@pytest.fixture(scope="module")
def models():
    from commplan_study.domains.kitchen import models as m
    from commplan_study.domains.kitchen.conditions import make_policy
    from planner.problems.rocksample import RockSample
    from planner.problems.tag import Tag
    from planner.problems.tiger import Tiger

    built = {}

    def get(name):
        if name not in built:
            built[name] = {
                "tiger": Tiger,
                "tiger-rollout": lambda: Tiger(analytic_lower_bound=False),
                # recorded with the majority-action rollout, the only one that search had
                "tag": lambda: Tag(default_policy="majority"),
                "rocksample": RockSample,
                "kitchen-commplan": lambda: (
                    make_policy("CommPlan", m.default_task(), m.default_comm()).pomdp
                ),
            }[name]()
        return built[name]

    return get


def _check(case, model):
    solver = Despot(model, **{_PAPER.get(k, k): v for k, v in case["solver"].items()})
    action, st = solver.plan(
        np.array(case["particles"]), np.random.default_rng(case["seed"]), trials=case["trials"]
    )
    assert (action, st.trials, st.nodes_expanded, st.depth_reached) == (
        case["action"],
        case["trials"],
        case["nodes_expanded"],
        case["depth_reached"],
    )
    assert (st.root_lower, st.root_upper) == (case["root_lower"], case["root_upper"])


def _fast(case):
    # the big searches (Tag at 40 trials, the kitchen at K 500) run in the slow suite
    return not (
        (case["problem"] == "tag" and case["trials"] > 5)
        or (case["problem"] == "kitchen-commplan" and case["solver"]["n_scenarios"] > 100)
    )


@pytest.mark.parametrize("i", [i for i, c in enumerate(CASES) if _fast(c)])
def test_same_decisions_as_the_python_search(i, models):
    _check(CASES[i], models(CASES[i]["problem"]))


@pytest.mark.slow
@pytest.mark.parametrize("i", [i for i, c in enumerate(CASES) if not _fast(c)])
def test_same_decisions_as_the_python_search_big_trees(i, models):
    _check(CASES[i], models(CASES[i]["problem"]))


def _matches(case, model) -> bool:
    try:
        _check(case, model)
    except AssertionError:
        return False
    return True


# slow: it compiles a second copy of the whole search (about 45 s of the fast suite's time)
@pytest.mark.slow
def test_a_changed_tie_rule_fails_the_comparison(tmp_path, monkeypatch, models):
    """The comparison is not blind to the search's semantics: the same cases searched with one
    tie rule changed (the descent's action choice, "first max" as the reference, made "last
    max") must no longer all match. The changed template is bound into a cache of its own."""
    from planner.solver import despot, despot_search

    source = Path(despot_search.__file__).read_text()
    first_max = "if qf[q, UP] > qf[qstar, UP]:"
    assert source.count(first_max) == 1
    changed = tmp_path / "despot_search.py"
    changed.write_text(source.replace(first_max, "if qf[q, UP] >= qf[qstar, UP]:"))
    monkeypatch.setattr(despot_search, "__file__", str(changed))
    monkeypatch.setattr(despot, "_bound", {})
    monkeypatch.setenv("COMMPLAN_CACHE", str(tmp_path / "cache"))
    cases = [c for c in CASES if c["problem"] == "rocksample"]
    failed = [c for c in cases if not _matches(c, models("rocksample"))]
    # measured: 11 of the 12 RockSample cases change (node counts by -215 to +73)
    assert len(failed) >= len(cases) // 2, f"a changed tie rule changed only {len(failed)} cases"


def test_discount_powers_are_exactly_rounded():
    """Against an independent computation: 60-digit decimal powers rounded to the nearest double."""
    from decimal import Decimal, getcontext

    from planner.solver.despot import discount_powers

    getcontext().prec = 60
    for gamma in (0.95, 0.99, 1.0, 0.5):
        got = discount_powers(gamma, 120)
        want = [float(Decimal(gamma) ** k) for k in range(121)]
        assert got.tolist() == want
