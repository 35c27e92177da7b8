"""pomdp_py's POMCP on CommPlan's derived POMDP (issue 4): the wrapping and the side-by-side."""

import math

import numpy as np
import pytest

pomdp_py = pytest.importorskip("pomdp_py")

from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman  # noqa: E402
from commplan_study.domains.kitchen.pomdp_py import (  # noqa: E402
    GreedyRollout,
    KitchenAction,
    KitchenBlackbox,
    KitchenObservation,
    KitchenState,
    POMCPPolicy,
    compare,
    observation_code,
)
from commplan_study.domains.kitchen.conditions import make_policy  # noqa: E402
from commplan_study.trial.loop import run_trial  # noqa: E402


@pytest.fixture(scope="module")
def pomdp(task, comm_model):
    # the very object CommPlan plans with
    return make_policy("CommPlan", task, comm_model, settings={"budget": {"time_s": 0.05}}).pomdp


def _random_states(task, comm_model, rng, n):
    s = rng.choice(np.flatnonzero(~task.done), n)
    return np.stack([s, rng.integers(0, comm_model.n_states, n), rng.integers(0, 5, n)], axis=1)


def test_blackbox_is_the_pomdps_step_on_one_particle(task, comm_model, pomdp):
    """Same uniforms, same (s', o, r) as the batched step ours plans with."""
    rng = np.random.default_rng(3)
    states = _random_states(task, comm_model, rng, 60)
    actions = rng.integers(0, pomdp.n_actions, 60)
    box = KitchenBlackbox(pomdp, np.random.default_rng(11))
    u = np.random.default_rng(11).random((8192, pomdp.n_random))  # the blackbox's first block
    for k, (row, a) in enumerate(zip(states, actions)):
        ns, obs, r, _ = pomdp.step(row[None, :], int(a), u[k : k + 1])
        s2, o2, r2, n_steps = box.sample(KitchenState(*row), KitchenAction(int(a)))
        assert s2 == KitchenState(*ns[0]) and o2 == KitchenObservation(obs[0])
        assert r2 == pytest.approx(r[0]) and n_steps == 1
    assert box.n_steps == 60


def test_blackbox_absorbs_a_finished_task_at_no_cost(task, comm_model, pomdp):
    done = KitchenState(int(np.flatnonzero(task.done)[0]), comm_model.initial, 0)
    box = KitchenBlackbox(pomdp, np.random.default_rng(0))
    for a in range(pomdp.n_actions):
        s2, _, r, n_steps = box.sample(done, KitchenAction(a))
        assert s2 == done and r == 0.0 and n_steps == 1  # n_steps 0 would hang POUCT's rollout
    assert box.n_steps == 0


def test_observation_code_is_what_step_emits(task, comm_model, pomdp):
    """The trial loop's (s', a_H, utterance) maps to the code the tree was built with, and the
    tree's legal actions are those of s' read off that code."""
    rng = np.random.default_rng(5)
    states = _random_states(task, comm_model, rng, 200)
    model = GreedyRollout(pomdp)
    for a in (0, 3, 7, 12):
        ns, obs, _, _ = pomdp.step(states, a, rng.random((len(states), pomdp.n_random)))
        for s2, code in zip(ns[:, 0], obs):
            a_h, utter = (code // 6) % 5, code % 6
            assert code // 30 == s2
            assert observation_code(s2, a_h, -1 if utter == 5 else utter) == code
            legal = model.get_all_actions(history=((KitchenAction(a), KitchenObservation(code)),))
            assert [x.id for x in legal] == list(
                np.flatnonzero(pomdp.legal_actions(np.array([[s2, 0, 0]]))[0])
            )


def test_states_actions_observations_are_hashable_values():
    assert len({KitchenState(1, 2, 3), KitchenState(1, 2, 3), KitchenState(1, 2, 4)}) == 2
    assert KitchenAction(4) == KitchenAction(4, "other name")
    assert KitchenAction(4) != KitchenAction(5)
    assert hash(KitchenObservation(7)) == hash(KitchenObservation(7))
    import copy

    s = KitchenState(1, 2, 3)
    assert copy.deepcopy(s) is s and copy.copy(s) == s


class _Recorder:
    """Checks every POMCP decision against the legal actions of the state it was made in."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self.checked = 0

    def reset(self, obs, rng):
        self.policy.reset(obs, rng)

    def act(self, obs):
        d = self.policy.act(obs)
        legal = self.policy.pomdp.legal_actions(np.array([[obs.state, obs.comm_state, 0]]))[0]
        assert legal[self.policy._action.id]
        self.checked += 1
        return d

    def update(self, obs):
        self.policy.update(obs)


@pytest.mark.parametrize("reuse_tree", [False, True])
def test_pomcp_policy_runs_a_short_trial_with_legal_actions(task, comm_model, pomdp, reuse_tree):
    pol = POMCPPolicy(pomdp, time_s=0.05, reuse_tree=reuse_tree)
    rec = _Recorder(pol)
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(0, 1), comm_model)
    summary = run_trial(task, comm_model, rec, human, 1, max_steps=15)
    assert summary["steps"] == rec.checked == 15
    assert math.isfinite(summary["shared_reward"])
    speed = pol.speed()
    assert speed["illegal_actions"] == 0 and speed["decisions"] == 15
    assert speed["steps_per_s"] > 0 and speed["episodes_per_s"] > 0
    # the exact belief over x_H is kept (and stays a distribution)
    assert pol.belief.sum() == pytest.approx(1.0)
    assert pol.exploration_const > 1.0


def test_compare_returns_finite_paired_figures(task, comm_model):
    r = compare(task, comm_model, time_budget=0.05, trials=1, seed=0, log=None, max_steps=15)
    for key in (
        "mean_shared_reward",
        "se",
        "sims_per_s",
        "ours_mean_shared_reward",
        "ours_se",
        "ours_sims_per_s",
        "reward_ratio",
        "speed_ratio",
        "pomcp_episodes_per_s",
    ):
        assert math.isfinite(r[key]), key
    assert r["n"] == 1 and len(r["rewards"]) == len(r["ours_rewards"]) == 1
    assert r["steps"] == r["ours_steps"] == [15] and r["max_steps"] == 15
    assert r["sims_per_s"] > 0 and r["ours_sims_per_s"] > 0
    assert r["pomcp_illegal_actions"] == 0
    ratio = r["ours_mean_shared_reward"] / r["mean_shared_reward"]  # both negative: cost ratio
    assert r["reward_ratio"] == pytest.approx(ratio)


@pytest.mark.slow
def test_compare_longer_trials(task, comm_model):
    r = compare(task, comm_model, time_budget=0.1, trials=2, seed=1, log=None, max_steps=120)
    assert r["n"] == 2 and all(math.isfinite(x) for x in r["rewards"] + r["ours_rewards"])
    assert r["speed_ratio"] > 0
