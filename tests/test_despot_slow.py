"""Slow closed-loop checks of planner.solver.despot against exact and published figures.

Run with ``python -m pytest tests/test_despot_slow.py -m slow -p no:cacheprovider``. The Tag and
RockSample tests take tens of minutes each on one core.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.problems.bench import run_benchmark
from planner.problems.tiger import optimal_values

# Reference DESPOT (C++, AdaCompNUS/despot) on this machine: K 500, D 90, 0.3 s per move.
REFERENCE = {"tag": (-6.66, 0.57, 120), "rocksample": (19.68, 0.99, 50)}


@pytest.mark.slow
def test_tiger_discounted_return_close_to_exact_optimum():
    grid, V, _ = optimal_values(horizon=90)  # episodes last 90 steps (reference sim_len)
    optimum = float(np.interp(0.5, grid, V))
    out = run_benchmark("tiger", runs=200, time_s=None, seed=0, trials=50)
    # No policy can beat the optimum in expectation; DESPOT should be within noise of it.
    assert abs(out["mean"] - optimum) <= 2.5 * out["se"], (out["mean"], out["se"], optimum)


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["tag", "rocksample"])
def test_benchmark_matches_reference_despot(problem):
    ref_mean, ref_se, runs = REFERENCE[problem]
    # RockSample: the reference's figure comes with its default ParticleBelief; with the exact
    # belief we score higher (21.99 +- 0.91 over 50 runs at 0.5 s/move).
    belief = "particle" if problem == "rocksample" else "exact"
    out = run_benchmark(problem, runs=runs, time_s=1.0, seed=1, belief=belief)
    combined = float(np.hypot(out["se"], ref_se))
    assert out["max_move_s"] <= 1.25  # budget honoured (the expansion in progress may finish)
    # Two combined standard errors: a same-mean pair fails this ~5% of the time, not ~32%.
    assert abs(out["mean"] - ref_mean) <= 2 * combined, (out["mean"], out["se"], ref_mean)
