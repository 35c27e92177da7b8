"""planner.human: AMM learning (recovery, EM, forward-backward against brute force) and the complete
model (normalisation in every context, silence = interim, context-specific compliance, Bayes)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner.kitchen import comm
import amm_synthetic
from planner import amm as A
from planner.kitchen import human_model as H
from planner.kitchen.task import KitchenTask

PRIOR = A.DirichletPrior(alpha=0.5, stickiness=0.0)


# --- learning -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synthetic():
    """A known AMM with 8 features and random feature dynamics T_F[f, a, f'], and weights: how
    often each row is visited (rows nobody visits cannot be learned, so TV is weighted by use)."""
    F = 8
    truth = amm_synthetic.random_amm(np.random.default_rng(1), F, **H.SIZES)
    T_F = np.random.default_rng(2).dirichlet(np.ones(F), size=(F, H.N_ACTIONS))
    big, _ = amm_synthetic.sample_sequences(truth, T_F, 400, 50, np.random.default_rng(3))
    c = A.labelled_counts(big, F, **H.SIZES)
    return truth, T_F, c.pi.sum(-1), c.T.sum(-1)


def _tv(model, truth, w_pi, w_T):
    return (
        amm_synthetic.total_variation(model.pi_H, truth.pi_H, w_pi),
        amm_synthetic.total_variation(model.T_X, truth.T_X, w_T),
    )


def _drop_labels(seqs, fraction, seed):
    rng = np.random.default_rng(seed)
    return [
        A.Sequence(q.features, q.actions, np.where(rng.random(len(q)) < fraction, -1, q.labels))
        for q in seqs
    ]


def test_parameter_recovery_tv_falls_with_data(synthetic):
    truth, T_F, w_pi, w_T = synthetic
    tv = []
    for n in (10, 40, 160):
        seqs, _ = amm_synthetic.sample_sequences(truth, T_F, n, 50, np.random.default_rng(100 + n))
        tv.append(_tv(A.fit_labelled(seqs, 8, PRIOR, **H.SIZES), truth, w_pi, w_T))
    tv = np.array(tv)
    print("TV(pi_H), TV(T_X) for 10, 40, 160 sequences of 50 steps:", tv.round(4).tolist())
    assert np.all(np.diff(tv, axis=0) < 0), tv
    # about 1/sqrt(n): four times the data roughly halves the error
    assert np.all(tv[2] < 0.6 * tv[1]) and np.all(tv[1] < 0.7 * tv[0])
    assert tv[2, 0] < 0.06 and tv[2, 1] < 0.08


def test_em_with_40_percent_of_labels_removed_is_close_to_the_labelled_fit(synthetic):
    truth, T_F, w_pi, w_T = synthetic
    seqs, _ = amm_synthetic.sample_sequences(truth, T_F, 80, 50, np.random.default_rng(7))
    full = A.fit_labelled(seqs, 8, PRIOR, **H.SIZES)
    part = _drop_labels(seqs, 0.4, seed=8)
    res = A.fit_em(part, 8, PRIOR, **H.SIZES)
    assert res.converged
    labelled_part_only = A.posterior_mean(A.labelled_counts(part, 8, **H.SIZES), PRIOR)
    gap = _tv(res.model, full, w_pi, w_T)
    print(
        "EM vs labelled fit: TV(pi_H) {:.4f}, TV(T_X) {:.4f}; to truth: EM {}, labelled {}, "
        "labelled steps only {}".format(
            *gap,
            np.round(_tv(res.model, truth, w_pi, w_T), 4),
            np.round(_tv(full, truth, w_pi, w_T), 4),
            np.round(_tv(labelled_part_only, truth, w_pi, w_T), 4),
        )
    )
    assert gap[0] < 0.03 and gap[1] < 0.06
    # EM uses the unlabelled steps: closer to the truth than the labelled steps alone
    assert np.all(
        np.array(_tv(res.model, truth, w_pi, w_T))
        < np.array(_tv(labelled_part_only, truth, w_pi, w_T))
    )


def test_em_objective_never_decreases(synthetic):
    truth, T_F, _, _ = synthetic
    seqs, _ = amm_synthetic.sample_sequences(truth, T_F, 20, 40, np.random.default_rng(11))
    res = A.fit_em(_drop_labels(seqs, 0.7, seed=12), 8, PRIOR, tol=0.0, max_iter=25, **H.SIZES)
    assert np.all(np.diff(res.objective) >= -1e-8 * abs(res.objective[-1]))


def test_em_on_fully_labelled_data_is_the_conjugate_posterior(synthetic):
    truth, T_F, _, _ = synthetic
    seqs, _ = amm_synthetic.sample_sequences(truth, T_F, 15, 30, np.random.default_rng(5))
    prior = A.DirichletPrior(alpha=0.7, stickiness=2.0)
    full = A.fit_labelled(seqs, 8, prior, **H.SIZES)
    em = A.fit_em(seqs, 8, prior, **H.SIZES).model
    for name in ("b_x", "pi_H", "T_X"):
        np.testing.assert_allclose(getattr(em, name), getattr(full, name), rtol=0, atol=1e-12)


def test_labelled_fit_refuses_missing_labels(synthetic):
    truth, T_F, _, _ = synthetic
    seqs, _ = amm_synthetic.sample_sequences(truth, T_F, 2, 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="every step labelled"):
        A.fit_labelled(_drop_labels(seqs, 0.5, seed=0), 8, **H.SIZES)
    with pytest.raises(ValueError, match="initial model"):
        A.fit_em(_drop_labels(seqs, 1.0, seed=0), 8, **H.SIZES)


def test_prior_hyperparameters_are_checked():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            A.DirichletPrior(alpha=bad)
    with pytest.raises(ValueError):
        A.DirichletPrior(stickiness=-0.1)


def _tiny():
    """A 3-feature, 3-subgoal, 2-action AMM and sequences of unequal length, for brute force."""
    rng = np.random.default_rng(21)
    amm = amm_synthetic.random_amm(
        rng, 3, n_subgoals=3, n_actions=2, concentration=1.0, stickiness=1.0
    )
    seqs = [
        A.Sequence(np.array([0, 2, 1, 1]), np.array([1, 0, 0, 1]), np.array([-1, 2, -1, -1])),
        A.Sequence(np.array([1, 0, 2]), np.array([0, 0, 1]), np.array([-1, -1, -1])),
    ]
    return amm, seqs


def _paths(amm, q, clamp):
    """Every subgoal path of q with its joint probability P(x_0..T, a_0..T | f)."""
    X = amm.n_subgoals
    for xs in itertools.product(range(X), repeat=len(q)):
        if clamp and any(lab >= 0 and lab != x for lab, x in zip(q.labels, xs)):
            continue
        p = amm.b_x[xs[0]]
        for t, x in enumerate(xs):
            p *= amm.pi_H[q.features[t], x, q.actions[t]]
            if t + 1 < len(q):
                p *= amm.T_X[q.features[t], x, q.actions[t], xs[t + 1]]
        yield xs, p


def test_forward_backward_matches_brute_force_enumeration():
    amm, seqs = _tiny()
    # the predictive log-likelihood is log P(a_0..T | f) summed over sequences
    total, n = A.action_log_likelihood(amm, seqs)
    brute = sum(np.log(sum(p for _, p in _paths(amm, q, clamp=False))) for q in seqs)
    assert n == 7 and total == pytest.approx(brute, rel=1e-12)
    # the E-step's expected counts, labels clamped
    bt = A._Batch.of(seqs, 3, 3, 2)
    counts, _ = A._e_step(amm, bt)
    want = A.Counts.zeros(3, 3, 2)
    for q in seqs:
        paths = list(_paths(amm, q, clamp=True))
        z = sum(p for _, p in paths)
        for xs, p in paths:
            want.b[xs[0]] += p / z
            for t, x in enumerate(xs):
                want.pi[q.features[t], x, q.actions[t]] += p / z
                if t + 1 < len(q):
                    want.T[q.features[t], x, q.actions[t], xs[t + 1]] += p / z
    for name in ("b", "pi", "T"):
        np.testing.assert_allclose(getattr(counts, name), getattr(want, name), atol=1e-12)


def test_next_subgoal_prediction_is_the_filter_pushed_through_T_X():
    amm, seqs = _tiny()
    q = A.Sequence(seqs[0].features, seqs[0].actions, np.array([0, 2, 1, -1]))
    pred, truth = A.next_subgoal_predictions(amm, [q])
    np.testing.assert_array_equal(truth, [2, 1])  # labels at t+1 = 1, 2 (t+1 = 3 is unknown)
    for row, t in zip(pred, (0, 1)):
        prefix = A.Sequence(q.features[: t + 1], q.actions[: t + 1], np.full(t + 1, -1))
        joint = np.zeros(3)
        for xs, p in _paths(amm, prefix, clamp=False):
            joint += p * amm.T_X[q.features[t], xs[-1], q.actions[t]]
        np.testing.assert_allclose(row, joint / joint.sum(), atol=1e-12)
    assert A.argmax_accuracy(np.array([[0.5, 0.5, 0.0], [0.1, 0.8, 0.1]]), np.array([0, 1])) == 0.75


# --- the complete model ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kitchen():
    task = KitchenTask.build()
    cm = comm.CommModel()
    out = {}
    for kind in H.FEATURE_MAPS:
        feats = H.KitchenFeatures(task, kind)
        # a random interim model, so that nothing here depends on a learned one
        amm = feats.specify_finished(
            amm_synthetic.random_amm(np.random.default_rng(4), feats.n_features, **H.SIZES)
        )
        out[kind] = (feats, amm, H.CompleteHumanModel(amm, feats, cm, H.HumanModelParams()))
    return task, cm, out


def _by_context(model, feats):
    F0 = feats.n_features
    return (
        model.pi_H.reshape(F0, H.N_CONTEXTS, 5, 5),
        model.T_X.reshape(F0, H.N_CONTEXTS, 5, 5, 5),
    )


@pytest.mark.parametrize("kind", H.FEATURE_MAPS)
def test_every_conditional_distribution_sums_to_one(kitchen, kind):
    _, _, models = kitchen
    _, _, m = models[kind]
    assert m.pi_H.shape == (m.n_features, 5, 5) and m.T_X.shape == (m.n_features, 5, 5, 5)
    for name, arr in (("pi_H", m.pi_H), ("T_X", m.T_X), ("T_px", m.T_px), ("b_x0", m.b_x0)):
        assert np.all(arr >= 0), name
        np.testing.assert_allclose(arr.sum(-1), 1.0, atol=1e-12, err_msg=name)
    R = m.response(np.arange(-1, len(comm.ROBOT_MESSAGES)))
    assert R.shape == (7, 5, 6)
    np.testing.assert_allclose(R.sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(m.T_px, A.t_px(m.pi_H, m.T_X))


@pytest.mark.parametrize("kind", H.FEATURE_MAPS)
def test_silent_robot_gives_the_interim_model(kitchen, kind):
    task, cm, models = kitchen
    feats, amm, m = models[kind]
    s = np.arange(task.n_states)
    f = m.features(s, np.full(s.size, cm.initial))
    np.testing.assert_array_equal(m.pi_H[f], amm.pi_H[feats.of_task_state])
    np.testing.assert_array_equal(m.T_X[f], amm.T_X[feats.of_task_state])
    # silence long after a message that has been acted on (no pending command, no intent) too
    s_rc = cm.encode(comm.ASK, cm.t_cap, 0, 0)
    np.testing.assert_array_equal(m.features(s, np.full(s.size, s_rc)), f)


@pytest.mark.parametrize("kind", H.FEATURE_MAPS)
def test_a_command_away_from_the_pantry_changes_nothing(kitchen, kind):
    _, _, models = kitchen
    feats, amm, m = models[kind]
    pi, T = _by_context(m, feats)
    away = ~feats.at_pantry()
    for pending in (1, 2):  # command L1 / L2 pending, nothing announced
        c = pending * 3
        np.testing.assert_array_equal(pi[away, c], amm.pi_H[away])
        np.testing.assert_array_equal(T[away, c], amm.T_X[away])
    # at the pantry it does act: choosing a station from L5 she takes the commanded one
    at = feats.at_pantry()
    Tpx = m.T_px.reshape(feats.n_features, H.N_CONTEXTS, 5, 5)[at]
    choice = Tpx[:, :, H.L5, :2]  # (pantry features, context, L1/L2)
    share_l1 = choice[..., 0] / choice.sum(-1)
    p = m.params
    own = share_l1[:, 0]
    np.testing.assert_allclose(share_l1[:, 3], p.p_c1 + (1 - p.p_c1) * own, atol=1e-12)
    np.testing.assert_allclose(share_l1[:, 6], (1 - p.p_c1) * own, atol=1e-12)
    # her dwell (staying at L5) is not changed by a command
    np.testing.assert_allclose(Tpx[:, 3, H.L5, H.L5], Tpx[:, 0, H.L5, H.L5], atol=1e-12)


def test_inform_makes_her_avoid_the_robots_subgoal(kitchen):
    _, _, models = kitchen
    feats, amm, m = models["position-stage"]
    p = m.params
    F0 = feats.n_features
    Tpx = m.T_px.reshape(F0, H.N_CONTEXTS, 5, 5)[: feats.n_working]
    # inform L3 (slot 1): from L1 she heads for L3 with (1 - p_c2) of the interim probability
    np.testing.assert_allclose(
        Tpx[:, 1, H.L1, H.L3], (1 - p.p_c2) * Tpx[:, 0, H.L1, H.L3], atol=1e-12
    )
    np.testing.assert_allclose(
        Tpx[:, 2, H.L2, H.L4], (1 - p.p_c2) * Tpx[:, 0, H.L2, H.L4], atol=1e-12
    )
    # ... and choosing a station she drops L1 (whose wrapping station is L3) with p_c2
    share_l1 = Tpx[:, :, H.L5, 0] / Tpx[:, :, H.L5, :2].sum(-1)
    np.testing.assert_allclose(share_l1[:, 1], (1 - p.p_c2) * share_l1[:, 0], atol=1e-12)
    # inform L6 is not about her subgoals: the interim model
    cm = comm.CommModel()
    s = np.arange(feats.task.n_states)
    f6 = m.features(s, np.full(s.size, cm.encode(comm.INFORM_L6, 0, 3, 0)))
    np.testing.assert_array_equal(m.pi_H[f6], amm.pi_H[feats.of_task_state])


def test_an_obeyed_command_also_moves_her_hand(kitchen):
    """q_c replaces the subgoal marginal and keeps P(a | x, x'): the joint stays consistent."""
    _, _, models = kitchen
    feats, amm, m = models["position"]
    f0 = int(np.flatnonzero(feats.at_pantry())[0])
    J0 = amm.pi_H[f0][..., None] * amm.T_X[f0]
    f = f0 * H.N_CONTEXTS + 3  # command L1 pending
    J = m.pi_H[f][..., None] * m.T_X[f]
    a_given_x0 = J0 / J0.sum(1, keepdims=True)
    a_given_x = J / J.sum(1, keepdims=True)
    np.testing.assert_allclose(a_given_x, a_given_x0, atol=1e-12)


def test_ask_changes_only_the_response(kitchen):
    task, cm, models = kitchen
    _, _, m = models["position"]
    s = np.arange(0, task.n_states, 97)
    quiet = np.full(s.size, cm.encode(comm.NO_MESSAGE, cm.t_cap, 0, 0))
    asked = np.full(s.size, cm.encode(comm.ASK, 0, 0, 0))
    np.testing.assert_array_equal(m.features(s, asked), m.features(s, quiet))
    p = m.params
    R = m.response(np.array([comm.ASK, comm.NO_MESSAGE, comm.COMMAND_L1]))
    np.testing.assert_allclose(np.diag(R[0, :, :5]), p.p_r * p.p_t)
    np.testing.assert_allclose(R[0, :, 5], 1 - p.p_r)
    np.testing.assert_allclose(np.diag(R[1, :, :5]), p.p_a)
    np.testing.assert_array_equal(R[1], R[2])


def test_belief_update_is_exact_bayes_over_a_batch(kitchen):
    task, cm, models = kitchen
    _, _, m = models["position-stage"]
    rng = np.random.default_rng(9)
    K = 500
    b = rng.dirichlet(np.ones(5), K)
    working = np.flatnonzero(task.stage(np.arange(task.n_states)) >= 0)
    s = rng.choice(working, K)  # where she has finished, a move has probability 0: next test
    s_rc = rng.integers(0, cm.n_states, K)
    a_h = rng.integers(0, 5, K)
    u = rng.integers(-1, 6, K)
    msg = rng.integers(-1, 6, K)
    out = m.belief_update(b, s, s_rc, a_h, u, msg)
    f = m.features(s, s_rc)
    for k in range(0, K, 50):
        uk = 5 if u[k] < 0 else u[k]
        want = np.array(
            [
                sum(b[k, x] * m.pi_H[f[k], x, a_h[k]] * m.T_X[f[k], x, a_h[k], y] for x in range(5))
                * m.response(msg[k : k + 1])[0, y, uk]
                for y in range(5)
            ]
        )
        np.testing.assert_allclose(out[k], want / want.sum(), atol=1e-12)


def test_belief_update_falls_back_on_impossible_observations(kitchen):
    task, cm, models = kitchen
    feats, amm, _ = models["position"]
    m = H.CompleteHumanModel(amm, feats, cm, H.HumanModelParams(p_r=1.0, p_t=1.0, p_a=0.0))
    s = np.full(3, task.start)
    s_rc = np.full(3, cm.initial)
    b = np.array([[0, 0, 0, 0, 1.0], [0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0.0]])
    # asked, she stays silent though she always answers; unasked she speaks though she never
    # volunteers; and a belief that is all zero
    out = m.belief_update(
        b,
        s,
        s_rc,
        np.zeros(3, int),
        np.array([-1, 0, -1]),
        np.array([comm.ASK, comm.NO_MESSAGE, comm.NO_MESSAGE]),
    )
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out.sum(-1), 1.0)
    f = m.features(s[:1], s_rc[:1])[0]
    expected = b[0] @ (m.pi_H[f, :, 0][:, None] * m.T_X[f, :, 0])  # the utterance dropped
    np.testing.assert_allclose(out[0], expected / expected.sum(), atol=1e-12)
    np.testing.assert_allclose(out[1], expected / expected.sum(), atol=1e-12)
    np.testing.assert_allclose(out[2], m.b_x0)


def test_model_params_are_probabilities():
    for bad in ({"p_c1": 1.1}, {"p_r": -0.1}, {"p_a": float("nan")}):
        with pytest.raises(ValueError):
            H.HumanModelParams(**bad)


def test_feature_maps_cover_every_task_state(kitchen):
    task, _, models = kitchen
    for kind, (feats, _, _) in models.items():
        f = feats.of_task_state
        assert f.min() >= 0 and f.max() < feats.n_features
        done = task.stage(np.arange(task.n_states)) < 0
        assert np.all((f >= feats.finished) == done), kind


def test_planner_human_imports_nothing_of_commplan_study():
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(H))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m and m.split(".")[0] in ("commplan_study", "analysis")]
