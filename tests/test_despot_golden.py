"""The compiled search against the Python DESPOT it replaced, on fixed beliefs at equal effort.

`data/despot_python_decisions.json` holds what the previous (numpy/Python object tree) search
decided on 54 fixed particle sets: Tiger (closed-form lower bound and default-policy rollout),
Tag (lambda 0.01, beliefs along a fixed path), RockSample(7,8) (beliefs after checks and moves)
and the kitchen's CommPlan POMDP (beliefs along one simulated trial, K 100 / D 30 and K 500 /
D 90). It was recorded with that search before it was replaced and is never regenerated from the
new one (the kitchen cases were recorded again with it when the kitchen's bounds changed). The
compiled search keeps the reference's semantics and sums in the same order (numpy's pairwise
sum for a node's step reward), so every decision, node count and root bound is equal exactly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from planner.solver.despot import Despot

# the recorded cases name K and D as the Python search did
_PAPER = {"n_scenarios": "K", "depth": "D"}
CASES = json.loads((Path(__file__).parent / "data" / "despot_python_decisions.json")
                   .read_text())["cases"]


@pytest.fixture(scope="module")
def models():
    from commplan_study import models as m
    from commplan_study.conditions import make_policy
    from planner.problems.rocksample import RockSample
    from planner.problems.tag import Tag
    from planner.problems.tiger import Tiger

    built = {}

    def get(name):
        if name not in built:
            built[name] = {
                "tiger": Tiger, "tiger-rollout": lambda: Tiger(analytic_lower_bound=False),
                # recorded with the majority-action rollout, the only one that search had
                "tag": lambda: Tag(default_policy="majority"), "rocksample": RockSample,
                "kitchen-commplan": lambda: make_policy("CommPlan", m.default_task(),
                                                        m.default_comm()).pomdp}[name]()
        return built[name]

    return get


def _check(case, model):
    solver = Despot(model, **{_PAPER.get(k, k): v for k, v in case["solver"].items()})
    action, st = solver.plan(np.array(case["particles"]), np.random.default_rng(case["seed"]),
                             trials=case["trials"])
    assert (action, st.trials, st.nodes_expanded, st.depth_reached) == (
        case["action"], case["trials"], case["nodes_expanded"], case["depth_reached"])
    assert (st.root_lower, st.root_upper) == (case["root_lower"], case["root_upper"])


def _fast(case):
    # the big searches (Tag at 40 trials, the kitchen at K 500) run in the slow suite
    return not ((case["problem"] == "tag" and case["trials"] > 5)
                or (case["problem"] == "kitchen-commplan" and case["solver"]["n_scenarios"] > 100))


@pytest.mark.parametrize("i", [i for i, c in enumerate(CASES) if _fast(c)])
def test_same_decisions_as_the_python_search(i, models):
    _check(CASES[i], models(CASES[i]["problem"]))


@pytest.mark.slow
@pytest.mark.parametrize("i", [i for i, c in enumerate(CASES) if not _fast(c)])
def test_same_decisions_as_the_python_search_big_trees(i, models):
    _check(CASES[i], models(CASES[i]["problem"]))
