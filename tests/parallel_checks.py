"""What the ParallelEnv tests of every domain check with (`tests/test_parallel_env.py`,
`tests/test_movers_parallel.py`): PettingZoo's own API test with its warnings as failures, and
the robot's `Observation` rebuilt from the ParallelEnv's dict alone."""

from __future__ import annotations

import warnings

from pettingzoo.test import parallel_api_test

from planner.communication import NO_MESSAGE, NO_UTTERANCE
from planner.robot import Observation


def strict_api_test(env, num_cycles=1000):
    """parallel_api_test, with its warnings (a live agent given no reward, ...) as failures."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=num_cycles)


def observation(env, seen: dict) -> Observation:
    """The robot's `Observation` rebuilt from the ParallelEnv's dict alone (so the dict holds
    all that the paper's robots read); each field's last value is none."""
    sizes = env._base.observation_sizes()

    def value(key, none):
        return none if seen[key] == sizes[key] - 1 else int(seen[key])

    return Observation(
        step=int(seen["step"]),
        state=int(seen["state"]),
        comm_state=int(seen["comm_state"]),
        human_action=value("human_action", None),
        utterance=value("utterance", NO_UTTERANCE),
        robot_action=value("robot_action", None),
        message=value("message", NO_MESSAGE),
    )
