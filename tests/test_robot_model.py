"""The robot's human model read with a prior for its untrained rows, its arm-proximity features,
and its loading from the planner alone (issue 28 item 6, issue 27)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from commplan_study.domains.kitchen import models
from commplan_study.domains.kitchen.learning.model_file import default_human_model
from planner import amm as A
from planner.kitchen import human_model as H
from planner.kitchen.model_file import DEFAULT_MODEL_PATH, learning_prior, read_model
from planner.kitchen.task import HUMAN_WAIT, L1, L2, L3, L5, NEED_INGREDIENTS


@pytest.fixture(scope="module")
def shipped():
    amm, meta = read_model(DEFAULT_MODEL_PATH)
    return (
        amm,
        learning_prior(meta),
        H.KitchenFeatures(models.default_task(), meta["settings"]["feature_map"]),
    )


def test_the_untrained_rows_are_the_rows_no_count_reached():
    """Against counts made by hand: rows with a count are trained, every other row is not."""
    c = A.Counts.zeros(3, 2, 2)
    c.pi[0, 1, 0] = 1.0  # one step at feature 0, subgoal 1
    c.T[0, 1, 0, 1] = 1.0  # ... and its transition
    c.T[2, 0, 1, 0] = 0.25  # a fractional (EM) count is a count too
    prior = A.DirichletPrior(alpha=0.5, stickiness=1.0)
    pi, T = A.untrained_rows(A.posterior_mean(c, prior), prior)
    assert pi.tolist() == [[True, False], [True, True], [True, True]]
    expected = np.ones((3, 2, 2), bool)
    expected[0, 1, 0] = expected[2, 0, 1] = False
    assert np.array_equal(T, expected)


def test_the_shipped_model_has_243_untrained_working_rows(shipped):
    amm, prior, features = shipped
    pi, T = A.untrained_rows(amm, prior)
    assert int(pi[: features.n_working].sum()) == 243 and pi[: features.n_working].size == 300
    assert np.all(
        T[: features.n_working][pi[: features.n_working]]
    )  # an unseen (f, x): every a unseen


def test_the_uniform_prior_is_the_model_as_learned(shipped):
    amm, prior, features = shipped
    assert features.with_untrained_prior(amm, prior, "uniform") is amm
    a, b = default_human_model(), default_human_model(H.HumanModelParams(untrained_prior="uniform"))
    assert np.array_equal(a.pi_H, b.pi_H) and np.array_equal(a.T_X, b.T_X)


def test_the_landmark_prior_changes_only_the_untrained_rows(shipped):
    amm, prior, features = shipped
    out = features.with_untrained_prior(amm, prior, "landmark")
    pi, T = A.untrained_rows(amm, prior)
    pi[features.finished :], T[features.finished :] = False, False
    assert np.array_equal(out.pi_H[~pi], amm.pi_H[~pi]) and np.array_equal(out.T_X[~T], amm.T_X[~T])
    assert np.array_equal(out.b_x, amm.b_x)
    assert not np.allclose(out.pi_H[pi], amm.pi_H[pi])
    guide = features.landmark_guided_model(by_stage=True)
    assert np.array_equal(out.pi_H[pi], guide.pi_H[pi]) and np.array_equal(out.T_X[T], guide.T_X[T])
    with pytest.raises(ValueError, match="untrained prior"):
        features.with_untrained_prior(amm, prior, "flat")


def test_the_landmark_prior_follows_the_task_order_of_the_stage():
    """A subgoal her stage cannot finish (L3 before she has the ingredients) is left for the
    stage's next activity (L5); the stage's own subgoal is kept."""
    features = H.KitchenFeatures(models.default_task(), "position-stage")
    m = features.landmark_guided_model(by_stage=True)
    f = int(features.index(features.task.landmark_cell["L3"], NEED_INGREDIENTS))
    assert m.T_X[f, L3, HUMAN_WAIT, L5] == 1.0
    assert m.T_X[f, L5, HUMAN_WAIT, L5] == 1.0
    g = int(features.index(features.task.landmark_cell["L1"], 1))  # have-ingredients
    assert m.T_X[g, L1, HUMAN_WAIT, L1] == 1.0 - H.LANDMARK_SWITCH
    assert m.T_X[g, L1, HUMAN_WAIT, L2] == H.LANDMARK_SWITCH
    assert m.pi_H[g, L1].argmax() == HUMAN_WAIT  # at her landmark she waits
    # the EM start (no stage order) is what it was: x kept, or a switch along the cycle
    plain = features.landmark_guided_model()
    assert plain.T_X[f, L3, HUMAN_WAIT, L3] == 1.0 - H.LANDMARK_SWITCH


def test_the_arm_feature_reads_the_end_effector():
    task = models.default_task()
    f = H.KitchenFeatures(task, "position-stage-arm")
    assert f.n_features == 2 * 60 + task.n_cells
    states = np.arange(task.n_states)
    near = f.of_task_state[states] % H.N_ARM == 1
    working = task.stage(states) >= 0
    ee = task.robot_xy(states)
    d = np.abs(task.human_cell % task.nx - ee[:, 0]) + np.abs(task.human_cell // task.nx - ee[:, 1])
    assert np.array_equal(near[working], (d <= task.params.safety_radius + 1)[working])
    assert near[working].any() and (~near[working]).any()
    # the same cell and stage with the arm far and near are two features of one cell
    assert np.array_equal(f.cell_of_feature[f.of_task_state[working]], task.human_cell[working])


def test_a_protocol_names_its_untrained_prior():
    from commplan_study.design.protocol import load_protocol, with_overrides
    from commplan_study.errors import BadInput

    p = load_protocol("hri2020")
    assert p.domain.robot_settings(p).human_model.untrained_prior == "uniform"
    q = with_overrides(p, {"human_model.untrained_prior": "landmark"})
    assert q.domain.robot_settings(q).human_model.untrained_prior == "landmark"
    assert q.planner_settings()["human_model"]["untrained_prior"] == "landmark"
    with pytest.raises(BadInput, match="human_model.untrained_prior"):
        with_overrides(p, {"human_model.untrained_prior": "flat"})


def test_the_true_mirror_of_a_sweep_is_the_protocols_model():
    """Her own pace in the true mirror, sampled from the robot's model with each prior: the sweep
    builds her from the protocol's human model (it crashed before, handing a tuple of items)."""
    from commplan_study.benchmarks import sweep
    from commplan_study.design.protocol import load_protocol

    p = load_protocol("hri2020")
    steps = {
        prior: sweep._trial(
            p.raw,
            str(p.path),
            {"population.preset": "mirror", "human_model.untrained_prior": prior},
            sweep.PACE,
            3,
        )["steps"]
        for prior in ("uniform", "landmark")
    }
    assert steps["uniform"] != steps["landmark"]
    assert all(0 < s < p.study.max_steps for s in steps.values())


PLANNER_ALONE = """
import sys
sys.modules["commplan_study"] = None   # any import of the study fails
import numpy as np
from planner.kitchen import comm
from planner.kitchen.model_file import load_human_model
from planner.kitchen.policies import Observation
from planner.planned import PlannedPolicy
from planner.kitchen.pomdp import KitchenPOMDP
from planner.kitchen.task import KitchenTask
from planner.solver.despot import Despot
from planner.solver.settings import Budget, DespotSettings
task, cm = KitchenTask.build(), comm.CommModel(comm.CommParams())
pomdp = KitchenPOMDP(task, cm, load_human_model(task, cm),
                     messages=tuple(range(len(comm.ROBOT_MESSAGES))))
robot = PlannedPolicy(
    "CommPlan", pomdp, Despot(pomdp, DespotSettings(K=8, D=8, budget=Budget(trials=4)))
)
first = Observation(step=0, state=task.start, comm_state=cm.initial)
robot.reset(first, np.random.default_rng(0))
print("decided", robot.act(first).robot_action)
"""


def test_the_planner_alone_builds_the_commplan_robot():
    out = subprocess.run(
        [sys.executable, "-c", PLANNER_ALONE], capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("decided")


def test_the_default_model_loads_as_it_did(shipped):
    """The study's default model is the planner's: the same arrays."""
    amm, prior, features = shipped
    m = default_human_model()
    ref = H.CompleteHumanModel(amm, features, models.default_comm(), H.HumanModelParams())
    assert np.array_equal(m.pi_H, ref.pi_H) and np.array_equal(m.T_X, ref.T_X)
    assert L1 != L2  # names imported for the stage tests


def test_learn_scores_the_compared_models_with_each_untrained_prior(tmp_path, capsys):
    """`learn --compare embedded`: the shipped model's held-out figures on the same held-out
    trials, each prior, against the same figures computed here from the sequences."""
    import json

    from commplan_study.cli import main
    from commplan_study.domains.kitchen.learning.demonstrations import (
        load_demonstrations,
        split_heldout,
    )

    demos = tmp_path / "demos"
    assert main(["demos", "--out", str(demos), "--people", "2", "--trials", "2"]) == 0
    capsys.readouterr()
    from commplan_study.cli.learning import page_markers

    (tmp_path / "docs").mkdir()
    page = tmp_path / "docs" / "page.md"  # the block in a docs page beside the README
    begin, end = page_markers("m")
    page.write_text(f"# top\n{begin}\nold\n{end}\nbottom\n")
    (tmp_path / "README.md").write_text("# readme\n")
    assert (
        main(
            [
                "learn",
                str(demos),
                "--out",
                str(tmp_path / "m.npz"),
                "--features",
                "position-stage-arm",
                "--compare",
                "embedded",
                "--update-readme",
                str(tmp_path / "README.md"),
                "--json",
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    text = page.read_text()
    assert (
        text.startswith("# top\n" + begin)
        and text.endswith(end + "\nbottom\n")
        and "old" not in text
    )
    ll = report["compared"][0]["untrained_prior"]["landmark"]["log_likelihood_per_step"]
    assert f"| embedded | position-stage | landmark | {ll:.3f} |" in text
    assert (
        "--features position-stage-arm" in text
        and "| learned here | position-stage-arm | uniform |" in text
    )
    (c,) = report["compared"]
    assert c["model"] == "embedded" and c["feature_map"] == "position-stage"
    amm, meta = read_model(DEFAULT_MODEL_PATH)
    features = H.KitchenFeatures(models.default_task(), "position-stage")
    _, test = split_heldout(load_demonstrations(demos, features), 1)
    seqs = [d.sequence for d in test]
    for kind in H.UNTRAINED_PRIORS:
        m = features.with_untrained_prior(amm, learning_prior(meta), kind)
        total, n = A.action_log_likelihood(m, seqs)
        assert c["untrained_prior"][kind]["log_likelihood_per_step"] == pytest.approx(
            total / n, abs=1e-12
        )
    assert (
        c["untrained_prior"]["uniform"]["log_likelihood_per_step"]
        != c["untrained_prior"]["landmark"]["log_likelihood_per_step"]
    )
    ho = report["heldout"]["log_likelihood_per_step"]
    assert ho["model_landmark"] is not None and ho["model"] > ho["uniform"]


def test_learn_refuses_a_compared_model_that_is_not_there(tmp_path, capsys):
    from commplan_study.cli import main

    assert (
        main(
            [
                "learn",
                str(tmp_path),
                "--out",
                str(tmp_path / "m.npz"),
                "--compare",
                str(tmp_path / "nope.npz"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "--compare" in err and "no such model file" in err and len(err.strip().splitlines()) == 1


def test_a_sweep_writes_its_table_into_a_docs_page(tmp_path, capsys):
    import json

    from commplan_study.benchmarks.sweep import readme_markers
    from commplan_study.cli import main

    docs = tmp_path / "docs"
    docs.mkdir()
    begin, end = readme_markers("prior")
    page = docs / "page.md"
    page.write_text(f"# top\n{begin}\nold\n{end}\nbottom\n")
    readme = tmp_path / "README.md"
    readme.write_text("# readme: the block lives in a docs page\n")
    assert (
        main(
            [
                "sweep",
                "quick",
                "--set",
                "planner.budget.trials=1,2",
                "--people",
                "2",
                "--conditions",
                "Silent,CommPlan",
                "--figure",
                str(tmp_path / "prior.png"),
                "--update-readme",
                str(readme),
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    text = page.read_text()
    assert text.startswith("# top\n" + begin) and text.endswith(end + "\nbottom\n")
    assert "old" not in text and "| budget.trials = 2 |" in text
    assert "](prior.png)" in text  # the figure beside the page, named relative to it
    assert json.loads((docs / "prior.json").read_text())["points"] == out["points"]
    assert [p["set"]["planner.budget.trials"] for p in out["points"]] == [1, 2]
