"""An unlogged trial counted, for any domain: what every benchmark's paired trials share.

`counted_trial` runs one trial with its step records kept in memory (`_Steps`) and returns its
summary, wall seconds, the robot's messages by kind (the domain's `Domain.message_kinds`) and
its conflicts (`conflict_counts`); `_Timed` times each decision of a policy as the robot pays
for it, `_percentiles` summarises such times.
"""

from __future__ import annotations

import time

import numpy as np

from commplan_study import registry
from commplan_study.trial.loop import run_trial


def _percentiles(xs) -> dict:
    a = np.asarray(xs, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "mean": float(a.mean()),
        "n": int(a.size),
    }


class _Timed:
    """Wraps a policy to time each decision as the robot pays for it: act + the belief update
    that follows it (the update for step t happens before the decision of step t + 1)."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self.decision_s, self.effort = [], []
        self._pending = 0.0

    def reset(self, obs, rng):
        self.policy.reset(obs, rng)

    def act(self, obs):
        t0 = time.perf_counter()
        d = self.policy.act(obs)
        self._pending = time.perf_counter() - t0
        self.effort.append(d.stats.get("effort", 0))
        return d

    def update(self, obs):
        t0 = time.perf_counter()
        self.policy.update(obs)
        self.decision_s.append(self._pending + time.perf_counter() - t0)


class _Steps:
    """The trial loop's log writer, kept in memory: the step records, nothing written."""

    def __init__(self):
        self.records = []

    def write_step(self, rec, flush=False):
        self.records.append(rec)

    def write_utterance(self, *args):
        pass

    def finish(self, *args):
        pass

    def abort(self):
        pass


def counted_trial(
    task,
    cm,
    policy,
    human,
    trial_seed: int,
    max_steps: int | None = None,
    *,
    make_env=None,
    kind_of: dict | None = None,
):
    """One unlogged trial: (summary, wall seconds, robot messages by type, conflicts).
    `max_steps`, `make_env`, `kind_of`: the step limit, the trial environment and the messages'
    kinds (default the task's domain's: `Domain.max_steps`, `Domain.env`,
    `Domain.message_kinds`)."""
    steps = _Steps()
    t0 = time.perf_counter()
    s = run_trial(
        task, cm, policy, human, trial_seed, writer=steps, max_steps=max_steps, make_env=make_env
    )
    wall = time.perf_counter() - t0
    said = [r["robot"]["message"] for r in steps.records if r["robot"]["message"] is not None]
    kind_of = kind_of or registry.get(registry.of_task(task)).message_kinds()
    by_type = {
        kind: sum(kind_of[m] == kind for m in said) for kind in dict.fromkeys(kind_of.values())
    }
    return s, wall, by_type, conflict_counts(steps.records)


CONFLICTS = ("collisions", "safety_stops", "occlusion_stops", "commitment_penalties")


def conflict_counts(records) -> dict:
    """A trial's conflicts, counted over its step records: collisions, safety-stop steps,
    occlusion-stop steps (the arm held because the sensing lost her hand) and broken commitments
    (an informed intent the robot did not keep: Eq. 1's commitment penalty)."""
    return {
        "collisions": sum(bool(r["collision"]) for r in records),
        "safety_stops": sum(bool(r["safety_stop"]) for r in records),
        "occlusion_stops": sum(bool(r.get("occlusion_stop", False)) for r in records),
        "commitment_penalties": sum(r["reward"].get("commitment", 0.0) < 0 for r in records),
    }
