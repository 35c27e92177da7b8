"""The probe and its estimate (domains.kitchen.learning.personalise), Oracle-params, `[robot] personalise`, and a
personalised study's records (issue 31, items 1, 3, 4)."""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
import pytest
from scipy import stats

from commplan_study import seeds
from commplan_study.domains.kitchen import models
from commplan_study.domains.kitchen.conditions import make_policy, make_probe_policy
from commplan_study.design import protocol as P
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import SimulatedHuman
from commplan_study.domains.kitchen.learning import personalise as L
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.trial.loop import run_trial, trial_metadata
from planner.kitchen.human_model import HumanModelParams, KitchenFeatures
from commplan_study.domains.kitchen.settings import comm_params, robot_settings, task_params

PERSONAL_QUICK = """extends = "quick"

[study]
name = "quick-personal"
participants = 1

[robot]
personalise = "probe"
"""


def _record(step, cell, stage, done=0, message=None, utterance=None, pending=None, intent=None):
    """A step record with the fields the probe's estimate reads (and the simulator's subgoal)."""
    return {
        "step": step,
        "state": {"human_cell": list(cell), "human_stage": stage, "sandwiches_done": done},
        "comm_state": {"pending_command": pending, "committed_intent": intent},
        "robot": {"message": message},
        "human": {"utterance": utterance, "subgoal": "L5"},
    }


def _meal(start, station, done, command=None, ask=None):
    """Her meal: collect at the pantry (2, 0), (optionally commanded there), walk and cook at
    `station`, wrap, as step records; `ask` = (answer or None) asked on her way."""
    st = {"L1": (0, 1), "L2": (4, 1)}[station]
    recs, t = [], start
    pending = None
    recs.append(_record(t, (2, 0), "need-ingredients", done))
    t += 1
    for i in range(3):
        msg = f"command-sandwich-{command}" if (command and i == 0) else None
        if msg:
            pending = command
        recs.append(_record(t, (2, 0), "have-ingredients", done, message=msg, pending=pending))
        t += 1
    asked = ask is not None
    recs.append(
        _record(
            t,
            (1 if station == "L1" else 3, 0),
            "have-ingredients",
            done,
            message="ask-where" if asked else None,
            pending=pending,
        )
    )
    t += 1
    recs.append(
        _record(
            t,
            st,
            "have-ingredients",
            done,
            utterance=ask if asked and ask != "none" else None,
            pending=pending,
        )
    )
    t += 1
    cooked = f"cooked-at-{station}"
    recs.append(_record(t, st, cooked, done))
    return recs, t + 1


def _log(meals):
    recs, t = [], 0
    for i, m in enumerate(meals):
        r, t = _meal(t, done=i, **m)
        recs += r
    recs.append(_record(t, (2, 0), "need-ingredients", len(meals)))
    return recs


def test_beta_posteriors_against_a_hand_computation():
    task = models.default_task()
    # one free choice of L1, one command to L1 she followed, one ask answered truthfully (L1,
    # her next subgoal) and one not answered
    recs = _log(
        [
            {"station": "L1", "ask": "L1"},
            {"station": "L1", "command": "L1", "ask": "none"},
        ]
    )
    pri = L.Priors()
    est = L.estimate(recs, task, pri, L.ProbeScript())
    assert est.counts["choices"] == 2 and est.counts["commanded"] == 1
    assert est.counts["asks"] == 2 and est.counts["answered"] == 1
    assert est.counts["true_answers"] == 1
    # p_r: Beta(4.5 + 1, 0.5 + 1); p_t: Beta(4.5 + 1, 0.5 + 0): conjugate, exact
    pr, pt = est.posterior["p_r"], est.posterior["p_t"]
    assert pr["mean"] == pytest.approx(5.5 / 7.0)
    assert pr["low"] == pytest.approx(stats.beta.ppf(0.05, 5.5, 1.5))
    assert pr["high"] == pytest.approx(stats.beta.ppf(0.95, 5.5, 1.5))
    assert pt["mean"] == pytest.approx(5.5 / 6.0)
    # (q, p_c1) under uniform priors: free L1 gives q; the followed command p + (1 - p) q.
    # Joint density ∝ q (p + (1 - p) q) on the unit square; its normaliser is
    # ∫∫ q p + q^2 (1 - p) = 1/4 + 1/6 = 5/12, E[q] = (1/6 + 1/8) / (5/12) = 7/10 and
    # E[p] = (1/6 + 1/18) / (5/12) = 8/15; p_c2 is untouched: 1/2
    post = est.posterior
    assert post["pref_l1"]["mean"] == pytest.approx(7 / 10, abs=1e-3)
    assert post["p_c1"]["mean"] == pytest.approx(8 / 15, abs=1e-3)
    assert post["p_c2"]["mean"] == pytest.approx(0.5, abs=1e-6)


def test_grid_posterior_of_free_choices_is_the_conjugate_beta():
    # with free choices only, q's posterior is Beta(1 + L1s, 1 + L2s): the grid agrees
    chosen = [{"station": s, "command": None, "avoid": None} for s in ("L1", "L1", "L2")]
    post = L.choice_posterior(chosen, L.Priors())["pref_l1"]
    assert post["mean"] == pytest.approx(3 / 5, abs=1e-3)
    assert post["low"] == pytest.approx(stats.beta.ppf(0.05, 3, 2), abs=5e-3)
    assert post["high"] == pytest.approx(stats.beta.ppf(0.95, 3, 2), abs=5e-3)
    assert post["beta"] == pytest.approx([3, 2], rel=0.02)


def test_inform_choice_likelihood_is_the_models():
    # informed that the robot goes to L3, she avoids L1 with p_c2: choosing L2 is evidence for
    # p_c2 only if she would have chosen L1; with q known to be high, p_c2's mean rises
    pri = L.Priors(pref_l1=L.BetaPrior(50.0, 1.0))
    avoided = [{"station": "L2", "command": None, "avoid": "L1"}]
    kept = [{"station": "L1", "command": None, "avoid": "L1"}]
    assert L.choice_posterior(avoided, pri)["p_c2"]["mean"] > 0.6
    assert L.choice_posterior(kept, pri)["p_c2"]["mean"] < 0.4


def _probe_log(tmp_path, k=1, person=None, name="probe.mcap"):
    proto = P.load_protocol("quick")
    task = models.default_task(task_params(proto))
    cm = models.default_comm(comm_params(proto), proto.settings.task.timestep_s)
    person = person or proto.population().participant(7117, k)
    human = SimulatedHuman(task, person, cm)
    policy = make_probe_policy("Silent", task, cm, robot_settings(proto), L.ProbeScript())
    meta = trial_metadata(
        condition="Silent", seed=k, task=task, comm_model=cm, human=human, training=True
    )
    path = tmp_path / name
    run_trial(
        task, cm, policy, human, seeds.trial_seed(7117, k, 1), writer=TrialLogWriter(path, meta)
    )
    return path, task, person


def test_the_probe_says_its_script(tmp_path):
    path, task, _ = _probe_log(tmp_path)
    said = [r["robot"]["message"] for r in read_trial(path).records if r["robot"]["message"]]
    assert sum(m.startswith("command") for m in said) == 2
    assert said.count("ask-where") == 2
    assert sum(m.startswith("inform") for m in said) <= 1  # only if the robot heads for L3/L4


def test_no_leak_the_estimate_reads_the_log_observations_only(tmp_path):
    path, task, person = _probe_log(tmp_path)
    log = read_trial(path)
    est = L.estimate(log.records, task)
    # the same observations with the simulator's truth altered: her parameters in the log's
    # metadata and her true subgoal in every step
    other = dataclasses.replace(
        person, p_c1=1 - person.p_c1, p_c2=0.0, p_r=0.0, p_t=0.0, pref_l1=1 - person.pref_l1
    )
    meta = {**log.metadata, "human": {"source": "simulated", **dataclasses.asdict(other)}}
    altered = tmp_path / "altered.mcap"
    w = TrialLogWriter(altered, meta)
    for r in log.records:
        r2 = copy.deepcopy(r)
        r2["human"]["subgoal"] = "L3"
        w.write_step(r2)
    w.finish(log.summary, log.records[-1]["t_s"])
    again = read_trial(altered)
    assert again.metadata["human"]["p_c1"] == pytest.approx(1 - person.p_c1)
    assert L.estimate(again.records, task).record() == est.record()


@pytest.mark.slow
def test_recovery_coverage_within_monte_carlo_bounds(tmp_path):
    # a few pilot people: the share of 90 % intervals that hold her truth is no lower than a
    # calibrated posterior's 0.1 % binomial quantile (the prior is not the population's, so
    # this checks the estimate is not overconfident, not exact calibration)
    n = 8
    hits = {k: 0 for k in ("p_c1", "p_c2", "pref_l1", "p_r", "p_t")}
    for k in range(1, n + 1):
        path, task, person = _probe_log(tmp_path, k, name=f"p{k}.mcap")
        est = L.estimate(read_trial(path).records, task)
        for name in hits:
            post = est.posterior[name]
            hits[name] += post["low"] <= getattr(person, name) <= post["high"]
    floor = stats.binom.ppf(0.001, n, 0.9)
    assert all(h >= floor for h in hits.values()), hits


def test_reweight_pantry_hits_her_preference():
    task = models.default_task()
    from planner.kitchen.model_file import DEFAULT_MODEL_PATH, read_model

    amm, meta = read_model(DEFAULT_MODEL_PATH)
    f = KitchenFeatures(task, meta["settings"]["feature_map"])
    out = L.reweight_pantry(amm, f, 0.8)
    rows = np.flatnonzero(f.at_pantry())
    for r in rows[:5]:
        w = amm.pi_H[r, 4] * (amm.T_X[r, 4, :, 0] + amm.T_X[r, 4, :, 1])
        if w.sum() == 0:
            continue
        t1, t2 = out.T_X[r, 4, :, 0], out.T_X[r, 4, :, 1]
        share = (w * t1 / (t1 + t2)).sum() / w.sum()
        assert share == pytest.approx(0.8, abs=1e-6)
        # each action's mass to the stations is kept
        np.testing.assert_allclose(t1 + t2, amm.T_X[r, 4, :, 0] + amm.T_X[r, 4, :, 1])
    other = np.setdiff1d(np.arange(len(amm.T_X)), rows)
    np.testing.assert_array_equal(out.T_X[other], amm.T_X[other])


def test_records_carry_their_sha256():
    base = HumanModelParams()
    rec = L.personal_record("oracle", {"p_c1": 0.3, "p_c2": 0.5, "pref_l1": 0.9}, base)
    assert rec["sha256"] == L.record_sha256(rec)
    assert rec["human_model"]["p_c1"] == 0.3 and rec["human_model"]["p_r"] == base.p_r
    changed = {**rec, "pref_l1": 0.2}
    assert L.record_sha256(changed) != rec["sha256"]
    assert L.rounded({"x": 0.333, "y": 0.0, "z": 1.0}) == {"x": 0.35, "y": 0.025, "z": 0.975}


# --- Oracle-params: simulated people only ------------------------------------------------------


def test_oracle_params_needs_her_parameters():
    task = models.default_task()
    cm = models.default_comm()
    with pytest.raises(BadInput, match="Oracle-params needs a simulated person"):
        make_policy("Oracle-params", task, cm, robot_settings(P.load_protocol("quick")))


def _with_conditions(tmp_path, conditions, extra=""):
    f = tmp_path / "p.toml"
    f.write_text(
        'extends = "quick"\n[study]\nname = "q"\nconditions = '
        + json.dumps(conditions)
        + "\n"
        + extra
    )
    return P.load_protocol(f)


def test_oracle_params_refused_for_recorded_and_live_humans(tmp_path):
    from commplan_study.runner.session import check_human_for_conditions
    from commplan_study.web.session import check_live_protocol

    proto = _with_conditions(tmp_path, ["Silent", "Oracle-params"])
    check_human_for_conditions(proto, "simulated")
    with pytest.raises(BadInput) as e:
        check_human_for_conditions(proto, "recorded")
    msg = str(e.value)
    assert "\n" not in msg and "study.conditions" in msg and "Oracle-params" in msg
    live = _with_conditions(
        tmp_path, ["Silent", "Oracle-params"], "[planner.budget]\ntime_s = 0.3\n"
    )
    with pytest.raises(BadInput, match="Oracle-params is told a simulated"):
        check_live_protocol(live)


def test_oracle_params_refused_by_a_worker_for_a_recorded_human(tmp_path):
    from commplan_study.design.schedule import PlannedTrial
    from commplan_study.runner.executors import TrialJob, execute_trial

    proto = _with_conditions(tmp_path, ["Silent", "Oracle-params"])
    t = PlannedTrial("P01", 1, 2, "Oracle-params", 1, False, 5)
    job = TrialJob(proto.raw, str(proto.path), t, str(tmp_path / "x.mcap"), "recorded", "x")
    with pytest.raises(BadInput, match="a recorded human has none"):
        execute_trial(job)


@pytest.mark.slow
def test_trial_command_runs_oracle_params(tmp_path):
    # the model told her parameters: its record, with its sha256, in the log's metadata (builds
    # her model's bound tables: minutes on a loaded machine)
    from commplan_study.cli.trial import one_trial

    out = tmp_path / "o.mcap"
    one_trial("Oracle-params", 3, out, protocol="quick", max_steps=5, progress=False)
    meta = read_trial(out).metadata
    assert meta["personal"]["method"] == "oracle"
    assert meta["personal"]["sha256"] == L.record_sha256(meta["personal"])
    assert meta["personal"]["human_model"]["p_c1"] == pytest.approx(
        L.rounded({"x": meta["human"]["p_c1"]})["x"]
    )


# --- the protocol field ------------------------------------------------------------------------


def test_personalise_field_validated(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('extends = "quick"\n[robot]\npersonalise = "always"\n')
    with pytest.raises(BadInput) as e:
        P.load_protocol(f)
    msg = str(e.value)
    assert "\n" not in msg and str(f) in msg and "robot.personalise" in msg
    assert "'none'" in msg and "'probe'" in msg
    f.write_text('extends = "quick"\n[study]\ntraining = false\n[robot]\npersonalise = "probe"\n')
    with pytest.raises(BadInput, match="needs study.training = true"):
        P.load_protocol(f)
    f.write_text('extends = "quick"\n[robot.probe]\ncommands = [5]\n')
    with pytest.raises(BadInput, match="robot.probe.commands"):
        P.load_protocol(f)


def test_bad_personalise_is_one_line_exit_2(tmp_path, capsys):
    from commplan_study.cli import main

    f = tmp_path / "bad.toml"
    f.write_text('extends = "quick"\n[robot]\npersonalise = "online-ish"\n')
    assert main(["schedule", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "robot.personalise" in err and str(f) in err


def test_personalise_is_the_protocols_domains(tmp_path, capsys):
    """`personalise` asks the protocol's domain (`Domain.personalise_benchmark`): Movers has no
    probe, and says so in one line naming task.domain, with nothing written."""
    from commplan_study.cli import main

    out = tmp_path / "out"
    assert main(["personalise", "movers", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "commplan-study personalise: error: --task.domain: the movers domain does not "
        "personalise its robot from a probe"
    ]
    assert not out.exists()


def test_hri2020_keeps_the_papers_robot_and_the_personal_protocol_probes():
    assert P.load_protocol("hri2020").settings.robot.personalise == "none"
    p = P.load_protocol("hri2020-personal")
    assert p.settings.robot.personalise == "probe"
    assert L.protocol_probe(p) == L.ProbeScript() and L.protocol_priors(p) == L.Priors()
    # everything but the study's name, description and [robot] is hri2020's
    diff = {k for k, _, _ in P.setting_differences(P.load_protocol("hri2020"), p)}
    assert {d.split(".")[0] for d in diff} == {"study", "robot"}
    assert {d for d in diff if d.startswith("study")} == {"study.name", "study.description"}


# --- a personalised study: the record in the manifest and in every later log ----------------------


def test_probe_record_stored_in_the_manifest(tmp_path):
    from commplan_study.runner.directory import open_study
    from commplan_study.runner.executors import InlineExecutor
    from commplan_study.runner.personal import job_record
    from commplan_study.runner.study import run_trials

    f = tmp_path / "qp.toml"
    f.write_text(PERSONAL_QUICK)
    proto = P.load_protocol(f)
    with open_study(proto, tmp_path / "S") as study:
        training = [t for t in study.trials if t.training]
        later = [t for t in study.trials if not t.training]
        with pytest.raises(BadInput, match="has not completed"):
            job_record(study, later[0])
        run_trials(study, training, InlineExecutor(), 1)
        rec = json.loads(job_record(study, later[0]))
        assert rec["method"] == "probe" and rec["sha256"] == L.record_sha256(rec)
        assert study.manifest.personal("P01") == rec
        row = study.manifest.conn.execute("SELECT * FROM personal").fetchone()
        assert row["sha256"] == rec["sha256"] and row["probe_log"] == training[0].log_path
        assert job_record(study, training[0]) is None  # the probe itself is the training robot
        # read from the log alone: the same record again
        log = read_trial(study.log_path(training[0]))
        est = L.estimate(log.records, models.default_task(task_params(proto)))
        assert rec["estimate"] == json.loads(json.dumps(est.record()))


@pytest.mark.slow
def test_personalised_study_logs_carry_her_record(tmp_path):
    # a whole personalised quick study of one person (builds her model's bound tables: minutes)
    from commplan_study.runner.directory import open_study
    from commplan_study.runner.study import run_study

    f = tmp_path / "qp.toml"
    f.write_text(PERSONAL_QUICK)
    r = run_study(f, tmp_path / "S", workers=1, progress=False)
    assert r["completed"] == r["planned"] == 4
    with open_study(P.load_protocol(f), tmp_path / "S") as study:
        rec = study.manifest.personal("P01")
        for t in study.trials:
            meta = read_trial(study.log_path(t)).metadata
            if t.training:
                assert "personal" not in meta
            else:
                assert meta["personal"]["sha256"] == rec["sha256"]


# --- "online" and "probe+online" (issue 31, items 2 and 4) ----------------------------------------


def test_type_posterior_is_the_exact_integral_over_each_types_bins():
    # one followed command to L1 and one free choice of L2, uniform priors: the likelihood
    # (c1 + (1 - c1) q) (1 - q) integrated in closed form over each (p_c1, pref_l1) bin
    from planner.kitchen.typed_model import bin_edges, type_grid

    chosen = [
        {"command": "L1", "avoid": None, "station": "L1"},
        {"command": None, "avoid": None, "station": "L2"},
    ]
    types = type_grid()
    got = L.type_posterior(chosen, L.Priors(), types)
    ce, qe = bin_edges([1 / 6, 1 / 2, 5 / 6]), bin_edges([1 / 6, 1 / 2, 5 / 6])

    def mass(t):
        i, j = [1 / 6, 1 / 2, 5 / 6].index(t.p_c1), [1 / 6, 1 / 2, 5 / 6].index(t.pref_l1)
        a1, b1, a2, b2 = ce[i], ce[i + 1], qe[j], qe[j + 1]
        # the likelihood integrated over c in closed form: c1 (1 - q) + c0 q, with c0, c1 the
        # integrals of 1 and c over the bin; times (1 - q) a quadratic in q: Simpson is exact
        c0, c1 = b1 - a1, (b1**2 - a1**2) / 2
        qs = np.array([a2, (a2 + b2) / 2, b2])
        w = (b2 - a2) / 6 * np.array([1, 4, 1])
        f = (c1 * (1 - qs) + c0 * qs) * (1 - qs)
        return float(w @ f)

    exact = np.array([mass(t) for t in types])
    # the grid's midpoint rule is within (cell 0.01)^2 of the exact integral
    np.testing.assert_allclose(got, exact / exact.sum(), atol=2e-4)
    assert got.argmax() == types.index(
        next(t for t in types if t.p_c1 == 5 / 6 and t.pref_l1 == 1 / 6)
    )
    # no choices: the prior's mass per bin, 1/9 each under uniform priors
    np.testing.assert_allclose(L.type_posterior([], L.Priors(), types), np.full(9, 1 / 9))


def test_online_record_makes_the_typed_model_with_her_prior():
    from planner.kitchen.typed_model import TypedHumanModel, type_grid

    task = models.default_task()
    cm = models.default_comm()
    chosen = [{"command": "L2", "avoid": None, "station": "L2"}]
    base = HumanModelParams()
    rec = L.online_record(chosen, L.Priors(), base, estimate={"x": 1})
    assert rec["method"] == "probe+online" and rec["sha256"] == L.record_sha256(rec)
    assert rec["human_model"] == dataclasses.asdict(base) and rec["estimate"] == {"x": 1}
    m = L.human_model_of_record(task, cm, json.loads(json.dumps(rec)))
    assert isinstance(m, TypedHumanModel) and m.types == type_grid()
    np.testing.assert_allclose(m.prior, L.type_posterior(chosen, L.Priors(), type_grid()))
    np.testing.assert_allclose(m.theta_posterior(m.b_x0), m.prior)
    # "online" without a record: the same types, the uniform prior
    u = L.robot_human_model("online", task, cm, base)
    assert isinstance(u, TypedHumanModel) and np.allclose(u.prior, 1 / 9)
    assert L.robot_human_model("none", task, cm, base) is None
    # a record wins over the kind: Oracle-params in an online study plans with her truth
    oracle = L.personal_record(
        "oracle", {"p_c1": 0.3, "p_c2": 0.6, "p_r": 0.9, "p_t": 0.8, "pref_l1": 0.7}, base
    )
    assert not isinstance(L.robot_human_model("online", task, cm, base, oracle), TypedHumanModel)


def test_online_values_validated(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('extends = "quick"\n[robot]\npersonalise = "online"\n')
    assert P.load_protocol(f).settings.robot.personalise == "online"
    f.write_text('extends = "quick"\n[study]\ntraining = false\n[robot]\npersonalise = "online"\n')
    assert P.load_protocol(f).settings.robot.personalise == "online"  # no probe: no training
    f.write_text(
        'extends = "quick"\n[study]\ntraining = false\n[robot]\npersonalise = "probe+online"\n'
    )
    with pytest.raises(BadInput, match='"probe\\+online" needs study.training = true'):
        P.load_protocol(f)


def test_probe_online_record_stored_in_the_manifest(tmp_path):
    from planner.kitchen.typed_model import type_grid

    from commplan_study.runner.directory import open_study
    from commplan_study.runner.executors import InlineExecutor
    from commplan_study.runner.personal import job_record
    from commplan_study.runner.study import run_trials

    f = tmp_path / "qp.toml"
    f.write_text(PERSONAL_QUICK.replace('personalise = "probe"', 'personalise = "probe+online"'))
    proto = P.load_protocol(f)
    with open_study(proto, tmp_path / "S") as study:
        training = [t for t in study.trials if t.training]
        later = [t for t in study.trials if not t.training]
        run_trials(study, training, InlineExecutor(), 1)
        rec = json.loads(job_record(study, later[0]))
        assert rec["method"] == "probe+online" and study.manifest.personal("P01") == rec
        log = read_trial(study.log_path(training[0]))
        est = L.estimate(log.records, models.default_task(task_params(proto)))
        assert rec["estimate"] == json.loads(json.dumps(est.record()))
        assert np.allclose(
            rec["prior"], L.type_posterior(list(est.chosen), L.Priors(), type_grid())
        )


def test_comparison_pairs_each_difference_over_the_people_both_robots_ran():
    from commplan_study.domains.kitchen import personalise as BP

    def trial(reward):
        return {
            "summary": {
                "shared_reward": reward,
                "completed": True,
                "task_time_s": 1.0,
                "n_robot_comm": 0,
            },
            "by_type": {"command": 0, "inform": 0, "ask": 0},
            "wall_s": 1.0,
        }

    rows = {
        "Silent": {k: trial(-300.0 - k) for k in (1, 2, 3, 4)},
        "CommPlan": {k: trial(-290.0 - 2 * k) for k in (1, 2, 3, 4)},
        "Oracle-params": {k: trial(-280.0) for k in (1, 2)},  # its own tables: two people
    }
    c = BP._compare(rows)
    assert c["robots"]["Silent"]["n"] == 4 and c["robots"]["Oracle-params"]["n"] == 2
    cs = c["contrasts"]["CommPlan - Silent"]
    assert cs["n"] == 4 and cs["mean"] == pytest.approx(np.mean([10 - k for k in (1, 2, 3, 4)]))
    co = c["contrasts"]["Oracle-params - Silent"]
    assert co["n"] == 2 and co["mean"] == pytest.approx(np.mean([21, 22]))
    assert BP.OWN_TABLES == ("CommPlan-probe", "Oracle-params")
