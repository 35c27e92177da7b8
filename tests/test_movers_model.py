"""The robot's model of the mover, learned from demonstrations, and the derived POMDP."""

import numpy as np
import pytest

from commplan_study.domains.movers.demonstrations import (
    DEMONSTRATOR_SEED,
    demonstrations,
    interim_model,
    learned_model,
)
from planner.amm import action_log_likelihood, argmax_accuracy, next_subgoal_predictions
from planner.movers import comm
from planner.movers.human_model import (
    N_CONTEXTS,
    CompleteHumanModel,
    HumanModelParams,
    MoversFeatures,
)
from planner.movers.pomdp import MoversPOMDP, observed_task_state
from planner.movers.task import HOLD, N_ACTIONS, TRUCK, UP, MoversTask


@pytest.fixture(scope="module")
def task():
    return MoversTask.build()


@pytest.fixture(scope="module")
def cm():
    return comm.CommModel()


@pytest.fixture(scope="module")
def hm(task, cm):
    return learned_model(task, cm)


def test_demonstrations_are_of_their_own_seed_and_finish(task, cm):
    assert DEMONSTRATOR_SEED not in (2020, 1616)
    demos = demonstrations(task, cm, n=4)
    for states, actions, labels in demos:
        assert len(states) == len(actions) == len(labels) >= task.steps_to_go[task.start]
        assert (labels >= 0).all() and (labels[task.carrying[states]] == TRUCK).all()
    assert [len(d[0]) for d in demos] == [len(d[0]) for d in demonstrations(task, cm, n=4)]


def test_the_learned_model_predicts_held_out_movers(task, cm):
    features = MoversFeatures(task)
    amm = interim_model(task, cm)
    held_out = [features.sequence(*d) for d in demonstrations(task, cm, n=6, seed=99)]
    ll, n = action_log_likelihood(amm, held_out)
    assert ll / n > np.log(1.0 / N_ACTIONS) + 0.5  # far better than a uniform guess
    guided = features.goal_guided_model()
    ll_guided, _ = action_log_likelihood(guided, held_out)
    assert ll > ll_guided  # the data taught it something the hand-made model did not know
    pred, truth = next_subgoal_predictions(amm, held_out)
    assert argmax_accuracy(pred, truth) > 0.8


def test_compliance_and_the_silent_context(task, cm, hm):
    F0 = hm.interim.n_features
    pi = hm.pi_H.reshape(F0, N_CONTEXTS, 4, N_ACTIONS)
    T = hm.T_px.reshape(F0, N_CONTEXTS, 4, 4)
    assert np.array_equal(pi[:, 0], hm.interim.pi_H)  # context 0: no message, the interim model
    # "Let's take box 3." heard now while she goes for box 1 at the start
    s = task.start
    rc = cm.apply_message(np.array([cm.initial]), np.array([comm.COMMANDS[2]]))
    f = hm.features(np.array([s]), rc)[0]
    f0 = hm.features(np.array([s]), np.array([cm.initial]))[0]
    assert hm.T_px[f, 0, 2] >= 0.9 * 1.0 - 1e-9  # p_c1 = 0.9 of the model
    assert hm.T_px[f0, 0, 2] < 0.2
    inform = cm.apply_message(np.array([cm.initial]), np.array([comm.INFORMS[1]]))
    f = hm.features(np.array([s]), inform)[0]
    assert hm.T_px[f, 0, 1] >= 0.8 - 1e-9
    # an ask changes no behaviour
    ask = cm.apply_message(np.array([cm.initial]), np.array([comm.ASK]))
    assert hm.features(np.array([s]), ask)[0] == f0
    assert np.allclose(T.sum(-1), 1.0)


def test_the_belief_follows_her_answer(task, cm, hm):
    b = hm.b_x0[None, :]
    s = np.array([task.start])
    heard = cm.apply_message(np.array([cm.initial]), np.array([comm.ASK]))
    post = hm.belief_update(b, s, heard, np.array([UP]), np.array([2]), np.array([comm.ASK]))
    assert post[0].argmax() == 2 and post[0, 2] > 0.6
    # an action the model gives no chance never makes a NaN
    odd = CompleteHumanModel(hm.interim, MoversFeatures(task), cm, HumanModelParams(p_t=1.0))
    post = odd.belief_update(b, s, heard, np.array([HOLD]), np.array([3]), np.array([comm.ASK]))
    assert np.isfinite(post).all() and np.isclose(post.sum(), 1.0)


def test_the_pomdp_step_is_the_models(task, cm, hm):
    pomdp = MoversPOMDP(task, cm, hm)
    rng = np.random.default_rng(3)
    K = 400
    S = pomdp.particles(task.start, cm.initial, hm.b_x0, K, rng)
    for action in (UP, pomdp.n_actions - 1):  # a move; the ask
        u = rng.random((K, pomdp.n_random))
        out = pomdp.step(S, action, u)
        a_r, msg = pomdp.split_action(action, task.start)
        s2 = observed_task_state(out.observations)
        assert np.array_equal(s2, out.states[:, 0])
        possible = {
            int(task.next_state[task.start, a, a_r, o]) for a in range(N_ACTIONS) for o in (0, 1)
        }
        assert set(s2.tolist()) <= possible
        expected = -1.0 + float(cm.cost(cm.initial, msg))
        assert np.allclose(out.rewards, expected)
        rc2, _ = cm.step(cm.initial, msg, -1)
        assert (out.states[:, 1] == rc2).all()


def test_bounds_hold_their_order(task, cm, hm):
    pomdp = MoversPOMDP(task, cm, hm)
    upper, lower = pomdp.bounds.upper, pomdp.bounds.lower[:, 0, :]  # (n, X): no context class
    assert upper[task.start] == pytest.approx(-43 + 3 * cm.params.commitment_bonus)
    assert (lower <= upper + 1e-9).all()
    assert (lower[task.done] == 0).all()
    # the default robot with her silent model finishes from the start: well above the floor
    assert -150 < lower[task.start].max() < -43
