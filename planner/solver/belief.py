"""The belief-updater interface, as POMDPs.jl's `Updater`: a belief is a value, and

    belief = updater.update(belief, action, observation)

gives the belief after taking `action` and seeing `observation`. The solver (`planner.solver.despot`)
never updates a belief; the callers do, with one of these: the kitchen's exact belief over x_H
(`planner.planned.SubgoalUpdater`), and the benchmark problems' exact and particle beliefs
(`planner.problems.belief`).
"""

from __future__ import annotations

from typing import Any, Protocol


class BeliefUpdater(Protocol):
    def update(self, belief: Any, action: Any, observation: Any) -> Any: ...
