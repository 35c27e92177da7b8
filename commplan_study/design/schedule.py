"""Counterbalancing: every participant's planned trials, in order, with their seeds.

A session is the training trial (if the protocol has one) followed by each condition's
repetitions, consecutively, as in the paper (Appendix D). The order of the conditions is

- `williams`: a balanced Latin square (Williams 1949). For n conditions the rows are the cyclic
  shifts of 0, 1, n-1, 2, n-2, ...; for even n these n rows already balance first-order carry-over
  (every ordered pair of neighbours once); for odd n the n mirrored rows are added (2n rows), which
  makes every ordered pair appear twice. Either way every condition is equally often in every
  position. For 3 conditions the 6 rows are all 3! orders.
- `random`: a uniformly random order per participant, drawn from (study seed, participant) alone;
- `fixed`: the protocol's order for everybody.

Participant k (1-based, P01, P02, ...) gets Williams row (k - 1) mod rows, and everything about
participant k -- order, trial seeds, simulated parameters -- is a function of (study seed, k)
alone: adding participants never changes the ones already run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from commplan_study import vocabulary
from commplan_study.seeds import trial_seed


@dataclass(frozen=True)
class PlannedTrial:
    participant: str
    participant_index: int  # k, 1-based: the population draw and the counterbalancing row
    position: int  # 1-based position in the session
    condition: str
    repetition: int  # 1-based within the condition; the training trial is 1
    training: bool
    seed: int

    @property
    def log_name(self) -> str:
        if self.training:
            return f"{self.position:02d}-training.mcap"
        return f"{self.position:02d}-{self.condition}-r{self.repetition}.mcap"

    @property
    def log_path(self) -> str:
        """Relative to the study directory."""
        return f"logs/{self.participant}/{self.log_name}"

    def contract(self) -> dict:
        """The trial as `schedule --json` prints it."""
        return {
            "position": self.position,
            "condition": self.condition,
            "repetition": self.repetition,
            "training": self.training,
            "seed": self.seed,
        }


def participant_id(k: int) -> str:
    if k < 1:
        raise ValueError(f"participant index is 1-based, got {k}")
    return f"P{k:02d}"


def participant_index(pid: str) -> int | None:
    """k of 'P03' (or '3'); None when `pid` is not a participant id."""
    text = pid[1:] if pid[:1] in ("P", "p") else pid
    return int(text) if text.isdigit() and int(text) >= 1 else None


def williams_rows(n: int) -> list[tuple[int, ...]]:
    """The rows of a Williams design for n conditions: n rows for even n, 2n for odd n."""
    if n < 1:
        raise ValueError("need at least one condition")
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [tuple((c + i) % n for c in first) for i in range(n)]
    if n % 2:
        rows += [tuple(reversed(r)) for r in rows]
    return rows


def condition_order(
    conditions: list[str], counterbalancing: str, study_seed: int, k: int
) -> list[str]:
    if counterbalancing == "fixed":
        return list(conditions)
    if counterbalancing == "williams":
        rows = williams_rows(len(conditions))
        return [conditions[i] for i in rows[(k - 1) % len(rows)]]
    if counterbalancing == "random":
        rng = np.random.default_rng([int(study_seed), int(k), vocabulary.ORDER])
        return [conditions[i] for i in rng.permutation(len(conditions))]
    raise ValueError(f"unknown counterbalancing {counterbalancing!r}")


def participant_trials(study, k: int) -> list[PlannedTrial]:
    """Participant k's session under a protocol's `study` section (protocol.StudySection)."""
    pid = participant_id(k)
    plan: list[tuple[str, int, bool]] = []
    if study.training:
        plan.append((study.training_condition, 1, True))
    for condition in condition_order(study.conditions, study.counterbalancing, study.seed, k):
        plan += [(condition, r, False) for r in range(1, study.repetitions + 1)]
    return [
        PlannedTrial(pid, k, pos, cond, rep, training, trial_seed(study.seed, k, pos))
        for pos, (cond, rep, training) in enumerate(plan, start=1)
    ]


def balance_warning(study, n: int) -> str | None:
    """Why `n` participants leave a Williams design unbalanced (some orders have one participant
    more than others, so order and carry-over are not balanced), or None."""
    if study.counterbalancing != "williams":
        return None
    rows = len(williams_rows(len(study.conditions)))
    if n % rows == 0:
        return None
    more, fewer = n % rows, rows - n % rows

    def people(k: int) -> str:
        return f"{k} participant" + ("" if k == 1 else "s")

    def orders(k: int) -> str:
        return f"{k} order" + ("" if k == 1 else "s")

    return (
        f"{people(n)} do not fill whole Williams blocks of {rows} orders: {orders(more)} "
        f"{'has' if more == 1 else 'have'} {people(n // rows + 1)} and {orders(fewer)} "
        f"{'has' if fewer == 1 else 'have'} {people(n // rows)}; a multiple of {rows} "
        "balances order and carry-over"
    )


def make_schedule(study, n_participants: int | None = None) -> list[list[PlannedTrial]]:
    """Every participant's session; `n_participants` overrides the protocol's count."""
    n = study.participants if n_participants is None else n_participants
    return [participant_trials(study, k) for k in range(1, n + 1)]


def schedule_contract(sessions: list[list[PlannedTrial]]) -> dict:
    """`schedule --json` (ARCHITECTURE.md)."""
    return {
        "participants": [
            {"participant": s[0].participant if s else "", "trials": [t.contract() for t in s]}
            for s in sessions
        ]
    }
