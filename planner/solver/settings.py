"""DESPOT's settings, one dataclass named as the paper (Somani et al. 2013) and ARDESPOT.jl name
them: K scenarios, depth D, the regularisation lambda, the target gap fraction xi, and the budget
of one decision, `Budget`, in the words of a protocol's `[planner.budget]` table from the TOML to
the search: an effort (`trials`: the same decisions on any machine) or a wall clock (`time_s`
seconds, live sessions).
"""

from __future__ import annotations

from dataclasses import dataclass, field

# of a wall-clock budget, the share the search may take: the rest of the step is for drawing the
# K particles and the exact belief update that follows the decision
SEARCH_SHARE = 0.9


@dataclass(frozen=True)
class Budget:
    """A decision's budget: exactly one of `trials` (effort) and `time_s` (wall clock)."""

    trials: int | None = None
    time_s: float | None = None

    def __post_init__(self):
        if (self.trials is None) == (self.time_s is None):
            raise ValueError("give exactly one of 'trials' (effort) or 'time_s' (wall clock)")

    @property
    def search_s(self) -> float | None:
        """The seconds a decision's search may take (None: an effort budget)."""
        return None if self.time_s is None else max(0.005, self.time_s * SEARCH_SHARE)

    @property
    def search(self) -> dict:
        """`Despot.plan`'s budget keyword: {"trials": N} or {"time_s": the search's share}."""
        return {"trials": self.trials} if self.time_s is None else {"time_s": self.search_s}

    def record(self) -> dict:
        """As the protocol and the log's `planner_settings` write it: {"trials": N} or
        {"time_s": S}."""
        return {"trials": self.trials} if self.time_s is None else {"time_s": self.time_s}


@dataclass(frozen=True)
class DespotSettings:
    K: int = 500  # scenarios sampled from the belief
    D: int = 90  # the search's depth
    lam: float = 0.0  # lambda: the regularisation charged per policy node (0: the reference's)
    xi: float = 0.95  # xi: the target gap fraction of the weighted excess uncertainty
    budget: Budget = field(default_factory=lambda: Budget(trials=300))  # per decision

    def __post_init__(self):
        if self.K < 1 or self.D < 1:
            raise ValueError(f"K and D must be >= 1, got K={self.K}, D={self.D}")
