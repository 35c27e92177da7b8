"""The online-personalised human model (planner.kitchen.typed_model): a person type theta in the
latent state.

- one type is the complete model itself: the same arrays, belief updates and decisions;
- the posterior over theta of the exact belief update is Bayes' rule over whole subgoal paths
  (every path of x_H enumerated, each type's own complete model), on a window of a trial;
- the side preference re-weights the pantry rows and keeps her pace;
- a typed robot's trial logs its theta posterior every step, and reads back as written.
(The bounds over the larger state: tests/test_bounds.py.)
"""

import dataclasses

import numpy as np
import pytest

from commplan_study.benchmarks.counted import _Steps
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.domains.kitchen.simulated import DEFAULT_POPULATION, SimulatedHuman
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.trial.loop import run_trial, trial_metadata
from planner.kitchen import comm
from planner.kitchen.human_model import HumanModelParams
from planner.kitchen.model_file import load_human_model, read_interim
from planner.kitchen.task import L1, L2, L3, L4, L5
from planner.kitchen.typed_model import (
    PersonType,
    histogram_summary,
    load_online_model,
    type_grid,
    with_side_preference,
)

BASE = HumanModelParams()


@pytest.fixture(scope="module")
def base(task, comm_model):
    return load_human_model(task, comm_model, BASE)


@pytest.fixture(scope="module")
def single(task, comm_model):
    """The typed model of one type: the base model's p_c1 and its learned station choice."""
    return load_online_model(task, comm_model, BASE, thetas=(PersonType(BASE.p_c1),))


@pytest.fixture(scope="module")
def typed(task, comm_model):
    return load_online_model(task, comm_model, BASE)


def random_steps(task, comm_model, rng, n):
    """n observation steps (s, s_RC after the message, a_H, utterance, message), drawn anyhow:
    Bayes' rule does not need them to be consistent, only the two models to agree on them."""
    s = rng.integers(0, task.n_states, n)
    rc = rng.integers(0, comm_model.n_states, n)
    msg = rng.integers(-1, len(comm.ROBOT_MESSAGES), n)
    heard = comm_model.apply_message(rc, msg)
    a_h = rng.integers(0, 5, n)
    u = np.where(rng.random(n) < 0.7, -1, rng.integers(0, 5, n))
    return s, heard, a_h, u, msg


def test_a_single_type_is_the_complete_model(base, single, task, comm_model):
    for name in ("pi_H", "T_X", "T_px", "_response", "b_x0"):
        assert np.array_equal(getattr(base, name), getattr(single, name)), name
    assert single.n_latent == base.n_latent == 5
    rng = np.random.default_rng(31)
    s, heard, a_h, u, msg = random_steps(task, comm_model, rng, 400)
    assert np.array_equal(base.features(s, heard), single.features(s, heard))
    b = rng.dirichlet(np.ones(5), size=400)
    assert np.array_equal(
        base.belief_update(b, s, heard, a_h, u, msg),
        single.belief_update(b, s, heard, a_h, u, msg),
    )
    np.testing.assert_allclose(single.theta_posterior(b), 1.0)
    assert np.array_equal(single.subgoal_marginal(b), b)


def _decisions(policy, task, comm_model, steps):
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(7117, 2), comm_model)
    w = _Steps()
    run_trial(task, comm_model, policy, human, 5, writer=w, max_steps=steps)
    timing = {"time_s", "search_s"}
    return [
        {**r, "planner": {k: v for k, v in r["planner"].items() if k not in timing}}
        for r in w.records
    ]


@pytest.mark.parametrize("condition", ["CommPlan", "Hand-crafted"])
def test_a_single_type_plans_as_the_complete_model(single, task, comm_model, condition):
    """The same decisions, messages and beliefs, step for step (effort budget: the same seed
    gives the same search)."""
    settings = {"budget": {"trials": 15}}
    a = make_policy(condition, task, comm_model, settings)
    b = make_policy(condition, task, comm_model, settings, human_model=single)
    ra, rb = (_decisions(p, task, comm_model, 60) for p in (a, b))
    assert all(r.pop("theta_belief")["p"] == pytest.approx([1.0]) for r in rb)  # one type
    assert "theta_belief" not in ra[0]  # an untyped robot's records are what they were
    assert ra == rb


class Recording:
    """A policy that records what its belief update is given, and the belief before each."""

    def __init__(self, policy, comm_model):
        self.policy, self.comm_model, self.name = policy, comm_model, policy.name
        self.steps = []

    def reset(self, obs, rng):
        self.policy.reset(obs, rng)

    def act(self, obs):
        self._before = (obs.state, obs.comm_state, self.policy.belief.copy())
        return self.policy.act(obs)

    def skip(self, obs):
        self.policy.skip(obs)

    def update(self, obs):
        s, rc, b = self._before
        heard = int(self.comm_model.apply_message(np.array([rc]), np.array([obs.message]))[0])
        self.steps.append((s, heard, obs.human_action, obs.utterance, obs.message, b, obs))
        self.policy.update(obs)


def brute_force(typed, b0, steps):
    """P(theta, x_T | o_1..T) by enumerating every subgoal path x_0..x_T of every type, with
    each type's own complete model: b0(theta, x_0) prod_t pi(a_t | f_t, x_t) T_X(x_t+1 | x_t,
    f_t, a_t) P(u_t | x_t+1, m_t), summed over x_0..x_T-1."""
    X = 5
    out = np.zeros((typed.n_types, X))
    for k, m in enumerate(typed.type_models):
        J = np.asarray(b0, float).reshape(typed.n_types, X)[k].copy()
        for s, heard, a_h, u, msg in steps:
            f = m.features(np.array([s]), np.array([heard]))[0]
            lik_u = m.response(np.array([msg]))[0][:, comm.utterance_slot(u)]
            fac = m.pi_H[f, :, a_h][:, None] * m.T_X[f, :, a_h, :] * lik_u[None, :]
            J = J[..., None] * fac.reshape((1,) * (J.ndim - 1) + (X, X))
        out[k] = J.reshape(-1, X).sum(0)
    return out / out.sum()


def test_the_theta_posterior_is_bayes_over_every_subgoal_path(typed, task, comm_model):
    """A Hand-crafted typed robot (it commands, informs and asks) with a pilot person; from the
    belief 4 steps before she first leaves the pantry for a station, through 1 step after (5^7
    paths a type), the recursion's posterior equals the enumeration's."""
    policy = make_policy(
        "Hand-crafted", task, comm_model, {"budget": {"trials": 5}}, human_model=typed
    )
    rec = Recording(policy, comm_model)
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(7117, 4), comm_model)
    run_trial(task, comm_model, rec, human, 11, max_steps=200)
    truth = [obs.true_subgoal for *_, obs in rec.steps]
    leave = next(t for t, x in enumerate(truth) if x in (L1, L2) and truth[t - 1] == L5)
    window = rec.steps[leave - 4 : leave + 2]
    b0 = window[0][5]
    b = b0[None, :]
    for s, heard, a_h, u, msg, _, _ in window:
        b = typed.belief_update(
            b, np.array([s]), np.array([heard]), np.array([a_h]), np.array([u]), np.array([msg])
        )
    want = brute_force(typed, b0, [w[:5] for w in window])
    np.testing.assert_allclose(b[0].reshape(typed.n_types, 5), want, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(typed.theta_posterior(b[0]), want.sum(1), rtol=1e-9)
    # and the window told the robot something of who she is
    assert np.abs(typed.theta_posterior(b[0]) - typed.theta_posterior(b0)).max() > 1e-3


def test_the_side_preference_reweights_the_station_choice_and_keeps_her_pace(task, base):
    amm, _ = read_interim(task, BASE)
    w = with_side_preference(amm, 0.8)
    M0 = np.einsum("fa,fay->fy", amm.pi_H[:, L5], amm.T_X[:, L5])
    M1 = np.einsum("fa,fay->fy", w.pi_H[:, L5], w.T_X[:, L5])
    mass = M0[:, L1] + M0[:, L2]
    rows = mass > 1e-9
    assert rows.sum() > 10
    np.testing.assert_allclose(M1[rows, L1] / (M1[rows, L1] + M1[rows, L2]), 0.8)
    np.testing.assert_allclose(M1[:, [L3, L4, L5]], M0[:, [L3, L4, L5]], atol=1e-12)  # her pace
    np.testing.assert_array_equal(w.T_X[:, [L1, L2, L3, L4]], amm.T_X[:, [L1, L2, L3, L4]])


def test_the_grid_and_its_histogram_reading():
    grid = type_grid()
    assert len(grid) == 9 and grid[0] == PersonType(1 / 6, 1 / 6)
    g = (1 / 6, 1 / 2, 5 / 6)
    uniform = histogram_summary(g, [1 / 3] * 3, 0.9)
    assert uniform == pytest.approx({"mean": 0.5, "lo": 0.05, "hi": 0.95})
    assert histogram_summary(g, [0, 0, 1], 0.9) == pytest.approx(
        {"mean": 5 / 6, "lo": 2 / 3 + 0.05 / 3, "hi": 1 - 0.05 / 3}
    )


def test_a_typed_trial_logs_its_theta_posterior_and_reads_it_back(
    typed, task, comm_model, tmp_path
):
    policy = make_policy("CommPlan", task, comm_model, {"budget": {"trials": 5}}, human_model=typed)
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(7117, 3), comm_model)
    meta = trial_metadata(
        condition="CommPlan", seed=2, task=task, comm_model=comm_model, human=human
    )
    path = tmp_path / "typed.mcap"
    rec = Recording(policy, comm_model)
    run_trial(task, comm_model, rec, human, 2, writer=TrialLogWriter(path, meta), max_steps=40)
    log = read_trial(path)
    assert len(log.records) == 40
    for r in log.records:
        tb = r["theta_belief"]
        assert len(tb["p"]) == 9 and sum(tb["p"]) == pytest.approx(1.0)
        assert tb["types"]["p_c1"] == [t.p_c1 for t in typed.types]
        assert tb["types"]["pref_l1"] == [t.pref_l1 for t in typed.types]
        assert set(r["belief"]) == set(comm.SUBGOALS)  # still the marginal over x_H
    # each step's record: the joint belief its decision was made with, as theta and x_H marginals
    for r, (*_, b, _) in zip(log.records, rec.steps):
        assert r["theta_belief"]["p"] == typed.theta_posterior(b).tolist()
        assert [r["belief"][g] for g in comm.SUBGOALS] == typed.subgoal_marginal(b).tolist()


def test_types_change_only_what_they_set(typed):
    """p_c2, p_r, p_t, p_a and listen_slowdown are the protocol's in every type."""
    for t, m in zip(typed.types, typed.type_models):
        assert m.params == dataclasses.replace(BASE, p_c1=t.p_c1)
    assert typed.params == BASE
