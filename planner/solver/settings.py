"""DESPOT's settings, one dataclass named as the paper (Somani et al. 2013) and ARDESPOT.jl name
them: K scenarios, depth D, the regularisation lambda, the target gap fraction xi, and the budget
of one decision, as an effort (`trials`: the same decisions on any machine) or a wall clock
(`T_max` seconds, live sessions). The protocol's `[planner]` section, the conditions and the live
planner process all read these.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DespotSettings:
    K: int = 500  # scenarios sampled from the belief
    D: int = 90  # the search's depth
    lam: float = 0.0  # lambda: the regularisation charged per policy node (0: the reference's)
    xi: float = 0.95  # xi: the target gap fraction of the weighted excess uncertainty
    trials: int | None = 300  # effort budget per decision (exactly one of trials, T_max)
    T_max: float | None = None  # wall-clock budget per decision, seconds

    def __post_init__(self):
        if self.K < 1 or self.D < 1:
            raise ValueError(f"K and D must be >= 1, got K={self.K}, D={self.D}")
        if (self.trials is None) == (self.T_max is None):
            raise ValueError("give exactly one budget: trials (effort) or T_max (seconds)")

    @property
    def budget(self) -> dict:
        """The budget as `Despot.plan`'s keyword: {"trials": N} or {"time_s": T_max}."""
        return {"trials": self.trials} if self.T_max is None else {"time_s": self.T_max}
