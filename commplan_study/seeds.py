"""Trial seeds: a trial's seed is a function of the numbers that name it, and of nothing else.

The study schedule names a trial by (study seed, participant k, position), the demonstrations by
(seed, participant k, trial j, DEMONSTRATIONS) and the benchmarks by (seed, participant k,
BENCHMARKS): adding participants or trials never changes the seeds of the others, and the
streams of the three never meet.
"""

from __future__ import annotations

import hashlib

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.vocabulary import BENCHMARKS


def check_seed(seed: int) -> None:
    """BadInput unless `seed` can seed a trial: an integer >= 0."""
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise BadInput(f"expected an integer >= 0, got {seed}", field="seed")


def trial_streams(
    seed: int,
) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The task's, the human's and the policy's generators of trial `seed` (every domain's
    environment draws from these three, so a policy that draws more or fewer numbers cannot
    change what the task or the person does)."""
    check_seed(seed)
    task_rng, human_rng, policy_rng = np.random.default_rng(seed).spawn(3)
    return task_rng, human_rng, policy_rng


def trial_seed(*key: int) -> int:
    """A 32-bit seed drawn from numpy's SeedSequence of `key`."""
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])


def name_key(name: str) -> int:
    """A name (a person's parameter) as a 32-bit integer of a seed sequence, stable across
    processes and Python versions, unlike hash(): each parameter of a simulated person is drawn
    from a stream of its own, seeded by (population seed, k, PARTICIPANT, its name's key)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "big")


def benchmark_seed(seed: int, k: int) -> int:
    """The seed of participant k's paired benchmark trials (the same for every robot)."""
    return trial_seed(seed, k, BENCHMARKS)
