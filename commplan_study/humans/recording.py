"""What every domain's recorded human replays (`Recording`): her per-step track read from a trial
log of this package, her cell, action, subgoal and utterance at each step, with the domain's
names of them. A domain's reader (the kitchen's `domains.kitchen.recorded`, Movers'
`domains.movers.recorded`) replays it against its own task.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from commplan_study import registry
from commplan_study.errors import BadInput
from commplan_study.log import read_trial
from planner.communication import NO_UTTERANCE


@dataclass(frozen=True)
class Recording:
    """Her per-step track: her cell (x, y) when each step began, her action, subgoal (or None)
    and utterance (a subgoal's index, or NO_UTTERANCE)."""

    source: str
    cells: np.ndarray  # (n, 2) int
    actions: np.ndarray  # (n,) int
    subgoals: tuple  # (n,) int | None
    utterances: np.ndarray  # (n,) int

    def __len__(self) -> int:
        return len(self.actions)


def index_of(table: dict, value, where: str, what: str, optional: bool = False):
    """table[value]; None for a missing optional value; else BadInput naming where and what."""
    if value is None or (optional and value == ""):
        if optional:
            return None
        value = None
    try:
        return table[value]
    except KeyError:
        raise BadInput(
            f"{where}: unknown {what} {value!r}; expected one of {', '.join(table)}"
        ) from None


def from_log(
    path: str | Path, domain: str, *, actions: dict, subgoals: dict, utterances: dict
) -> Recording:
    """Her track in a trial log of `domain`, her action, subgoal and utterance read by the
    domain's names (`actions`, `subgoals`, `utterances`: name -> index); BadInput naming the file
    and the field where it is not one."""
    path = Path(path)
    log = read_trial(path)
    logged = registry.of_metadata(log.metadata)
    if logged != domain:
        raise BadInput(f"{path}: field task.domain is {logged!r}: not a {domain} trial log")
    if not log.records:
        raise BadInput(f"{path}: the trial log has no steps to replay")
    cells, acts, subs, utters = [], [], [], []
    for rec in log.records:
        where = f"{path}: step {rec.get('step')}"
        human = rec["human"]
        cells.append(rec["state"]["human_cell"])
        acts.append(index_of(actions, human["action"], where, "human.action"))
        subs.append(index_of(subgoals, human.get("subgoal"), where, "human.subgoal", True))
        u = index_of(utterances, human.get("utterance"), where, "human.utterance", True)
        utters.append(NO_UTTERANCE if u is None else u)
    return Recording(
        str(path),
        np.array(cells, dtype=np.int64).reshape(-1, 2),
        np.array(acts, dtype=np.int64),
        tuple(subs),
        np.array(utters, dtype=np.int64),
    )
