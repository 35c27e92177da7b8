"""`commplan-study demos` and `learn`: demonstration logs, held-out figures against baselines, EM on
partly labelled logs, the embedded default model, timing, and bad input (one line, exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.learning import demonstrations as Dm
from commplan_study.domains.kitchen.learning import fitting as Ft
from commplan_study.domains.kitchen.learning import model_file as Mf
from commplan_study.domains.kitchen import models
from commplan_study.cli import main
from commplan_study.log import read_trial
import amm_synthetic
from planner import amm as A
from planner.kitchen import comm
from planner.kitchen import human_model as H

REPO = Path(__file__).resolve().parents[1]


def _run(capsys, argv):
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own errors: one line, status 2 (commplan_study.cli)
        status = exc.code
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def demo_dirs(tmp_path_factory):
    """The default demonstrations (3 participants x 5 trials), fully and 60 % labelled."""
    root = tmp_path_factory.mktemp("demos")
    full, part = root / "full", root / "part"
    assert main(["demos", "--out", str(full)]) == 0
    assert main(["demos", "--out", str(part), "--label-fraction", "0.6"]) == 0
    return full, part


def _without_wall_clock(records):
    return [
        {**r, "planner": {k: v for k, v in r["planner"].items() if k != "time_s"}} for r in records
    ]


def test_demos_are_ordinary_no_communication_trial_logs(demo_dirs):
    full, _ = demo_dirs
    logs = sorted(full.rglob("*.mcap"))
    assert [p.relative_to(full).as_posix() for p in logs] == [
        f"P0{k}/trial-0{j}.mcap" for k in (1, 2, 3) for j in range(1, 6)
    ]
    log = read_trial(logs[0])
    assert log.complete and log.summary["n_robot_comm"] == 0
    assert (
        log.metadata["participant"] == "P01"
        and log.metadata["demonstration"]["label_fraction"] == 1.0
    )
    working = [r for r in log.records if r["state"]["human_stage"] != "all-done"]
    assert all(r["human"]["subgoal"] in comm.SUBGOALS for r in working)
    assert all(r["robot"]["message"] is None for r in log.records)
    # five different trials per participant
    seeds = {read_trial(p).metadata["seed"] for p in logs}
    assert len(seeds) == 15


def test_demos_are_deterministic_and_blanking_labels_changes_nothing_else(demo_dirs, tmp_path):
    full, part = demo_dirs
    assert main(["demos", "--out", str(tmp_path), "--people", "1", "--trials", "1"]) == 0
    again = read_trial(tmp_path / "P01" / "trial-01.mcap").records
    first = read_trial(full / "P01" / "trial-01.mcap").records
    assert _without_wall_clock(again) == _without_wall_clock(first)
    blanked = read_trial(part / "P01" / "trial-01.mcap").records
    kept = [b["human"]["subgoal"] is not None for b in blanked]
    assert 0.5 < np.mean(kept) < 0.7
    for f, b in zip(first, blanked):
        assert b["human"]["subgoal"] in (None, f["human"]["subgoal"])
        assert {**b, "human": {**b["human"], "subgoal": None}, "planner": 0} == {
            **f,
            "human": {**f["human"], "subgoal": None},
            "planner": 0,
        }


def test_learned_model_beats_the_baselines_on_held_out_demonstrations(demo_dirs, tmp_path, capsys):
    full, _ = demo_dirs
    out = tmp_path / "m.npz"
    status, stdout, _ = _run(capsys, ["learn", str(full), "--out", str(out), "--json"])
    assert status == 0
    report = json.loads(stdout)
    ll, acc = (
        report["heldout"]["log_likelihood_per_step"],
        report["heldout"]["next_subgoal_accuracy"],
    )
    print("held-out action log-likelihood per step:", ll, "\nnext-subgoal accuracy:", acc)
    # the marginal baseline already knows that she mostly waits (she dwells at landmarks), so
    # the margin over it is the smaller one: 0.18 nats per step on these 3 held-out sequences
    for baseline, margin in (("uniform", 0.2), ("prior", 0.2), ("marginal", 0.1)):
        assert ll["model"] > ll[baseline] + margin
        assert acc["model"] > acc[baseline] + 0.3
    assert acc["model"] > 0.85
    assert report["training"]["sequences"] == 12 and len(report["data"]["test"]) == 3
    assert report["model"] == str(out)
    # the file records its data and settings
    amm, meta = Mf.load_model(out)
    assert meta["settings"]["feature_map"] == H.DEFAULT_FEATURE_MAP
    assert meta["settings"]["prior_alpha"] == Ft.DEFAULT_PRIOR.alpha
    assert len(meta["data"]["train"]) == 12 and all(
        len(d["sha256"]) == 64 for d in meta["data"]["train"]
    )
    # the text form prints the same figures
    status, stdout, _ = _run(capsys, ["learn", str(full), "--out", str(out)])
    assert (
        status == 0 and "action log-likelihood / step" in stdout and f"{ll['model']:.3f}" in stdout
    )


def test_both_feature_maps_beat_the_baselines(demo_dirs):
    full, _ = demo_dirs
    figures = {}
    for kind in H.FEATURE_MAPS:
        _, report = Ft.learn(full, feature_map=kind)
        figures[kind] = {
            k: report["heldout"][k]["model"]
            for k in ("log_likelihood_per_step", "next_subgoal_accuracy")
        }
        assert (
            figures[kind]["log_likelihood_per_step"]
            > report["heldout"]["log_likelihood_per_step"]["marginal"]
        )
    print("held-out figures by feature map:", figures)
    # the default is the better of the two
    best = max(figures, key=lambda k: figures[k]["next_subgoal_accuracy"])
    assert H.DEFAULT_FEATURE_MAP == best


def test_em_on_partly_labelled_demos_is_close_to_the_labelled_fit(demo_dirs):
    full, part = demo_dirs
    labelled, rep_full = Ft.learn(full)
    t0 = time.perf_counter()
    em, rep_part = Ft.learn(part)
    wall = time.perf_counter() - t0
    assert rep_part["training"]["method"] == "em" and rep_part["training"]["em_converged"]
    assert 0.5 < rep_part["training"]["labelled_fraction"] < 0.7
    features = H.KitchenFeatures(models.default_task(), H.DEFAULT_FEATURE_MAP)
    train, _ = Dm.split_heldout(Dm.load_demonstrations(full, features), 1)
    c = A.labelled_counts([d.sequence for d in train], features.n_features, **H.SIZES)
    gap = (
        amm_synthetic.total_variation(em.pi_H, labelled.pi_H, c.pi.sum(-1)),
        amm_synthetic.total_variation(em.T_X, labelled.T_X, c.T.sum(-1)),
    )
    print(
        f"EM (60 % labels) vs labelled fit, visit-weighted TV: pi_H {gap[0]:.4f}, T_X {gap[1]:.4f}; "
        f"held-out ll {rep_part['heldout']['log_likelihood_per_step']['model']:.4f} vs "
        f"{rep_full['heldout']['log_likelihood_per_step']['model']:.4f}; learn wall {wall:.2f} s"
    )
    assert gap[0] < 0.02 and gap[1] < 0.02
    assert (
        abs(
            rep_part["heldout"]["log_likelihood_per_step"]["model"]
            - rep_full["heldout"]["log_likelihood_per_step"]["model"]
        )
        < 0.02
    )


def test_learning_from_15_sequences_takes_seconds(demo_dirs):
    _, part = demo_dirs
    features = H.KitchenFeatures(models.default_task(), H.DEFAULT_FEATURE_MAP)
    seqs = [d.sequence for d in Dm.load_demonstrations(part, features)]
    assert len(seqs) == 15
    t0 = time.perf_counter()
    _, info = Ft.fit(seqs, features, Ft.DEFAULT_PRIOR, "em")
    wall = time.perf_counter() - t0
    print(
        f"EM on 15 sequences ({sum(map(len, seqs))} steps, 40 % unlabelled): {wall:.2f} s, "
        f"{info['em_iterations']} iterations"
    )
    assert wall < 10.0


def test_embedded_default_model_is_rebuilt_identically(tmp_path):
    out = tmp_path / "default.npz"
    Ft.build_default_model(tmp_path / "demos", out)
    rebuilt, meta = Mf.load_model(out)
    shipped, shipped_meta = Mf.load_model(Mf.DEFAULT_MODEL_PATH)
    for name in ("b_x", "pi_H", "T_X"):
        np.testing.assert_array_equal(getattr(rebuilt, name), getattr(shipped, name))
    assert meta["data"]["train_data_sha256"] == shipped_meta["data"]["train_data_sha256"]
    assert shipped_meta["demonstrations"] == Dm.DEFAULT_DEMOS


def test_load_default_model_is_a_complete_model():
    m = Mf.load_default_model(models.default_task(), models.default_comm())
    assert isinstance(m, H.CompleteHumanModel)
    assert m.params == H.HumanModelParams()
    np.testing.assert_allclose(m.T_X.sum(-1), 1.0, atol=1e-12)
    assert m.b_x0.argmax() == H.L5  # every demonstration starts at the pantry
    task, cm = models.default_task(), models.default_comm()
    b = m.belief_update(
        np.tile(m.b_x0, (2, 1)),
        np.full(2, task.start),
        np.full(2, cm.initial),
        np.zeros(2, int),
        np.full(2, -1),
        np.full(2, -1),
    )
    assert b.shape == (2, 5) and np.allclose(b.sum(-1), 1)
    stricter = Mf.load_default_model(
        models.default_task(), models.default_comm(), H.HumanModelParams(p_c1=1.0)
    )
    assert stricter.params.p_c1 == 1.0


# --- bad input --------------------------------------------------------------------------------------


def _one_line_error(capsys, argv, *needles):
    status, out, err = _run(capsys, argv)
    assert status == 2, (out, err)
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


def test_learn_rejects_an_empty_directory(tmp_path, capsys):
    _one_line_error(
        capsys, ["learn", str(tmp_path), "--out", str(tmp_path / "m.npz")], "no trial logs"
    )
    _one_line_error(
        capsys,
        ["learn", str(tmp_path / "nope"), "--out", str(tmp_path / "m.npz")],
        "no such directory",
    )
    assert not (tmp_path / "m.npz").exists()


def test_labelled_only_fit_rejects_logs_without_labels(demo_dirs, tmp_path, capsys):
    _, part = demo_dirs
    err = _one_line_error(
        capsys,
        ["learn", str(part), "--out", str(tmp_path / "m.npz"), "--method", "labelled"],
        "human.subgoal",
        "--method em",
    )
    assert "trial-0" in err
    assert not (tmp_path / "m.npz").exists()


def test_learn_rejects_a_corrupt_log(demo_dirs, tmp_path, capsys):
    full, _ = demo_dirs
    good = (full / "P01" / "trial-01.mcap").read_bytes()
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "garbage.mcap").write_bytes(b"not an mcap file at all")
    _one_line_error(
        capsys,
        ["learn", str(tmp_path / "a"), "--out", str(tmp_path / "m.npz")],
        "garbage.mcap",
        "not an MCAP file",
    )
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "cut.mcap").write_bytes(good[: len(good) * 9 // 10])  # a killed writer
    _one_line_error(
        capsys,
        ["learn", str(tmp_path / "b"), "--out", str(tmp_path / "m.npz")],
        "cut.mcap",
        "incomplete",
    )
    (tmp_path / "b" / "cut.mcap").write_bytes(good[: len(good) // 3])  # killed before a chunk
    _one_line_error(
        capsys,
        ["learn", str(tmp_path / "b"), "--out", str(tmp_path / "m.npz")],
        "cut.mcap",
        "incomplete",
    )
    assert not (tmp_path / "m.npz").exists()


@pytest.mark.parametrize("prior", ["0", "-1", "nan", "x"])
def test_learn_rejects_a_prior_that_is_not_positive(demo_dirs, tmp_path, capsys, prior):
    full, _ = demo_dirs
    _one_line_error(
        capsys, ["learn", str(full), "--out", str(tmp_path / "m.npz"), "--prior", prior], "--prior"
    )
    assert not (tmp_path / "m.npz").exists()


def test_demos_rejects_bad_arguments(tmp_path, capsys):
    _one_line_error(
        capsys, ["demos", "--out", str(tmp_path), "--label-fraction", "1.5"], "--label-fraction"
    )
    _one_line_error(capsys, ["demos", "--out", str(tmp_path), "--people", "0"], "--people")
    (tmp_path / "file").write_text("x")
    _one_line_error(capsys, ["demos", "--out", str(tmp_path / "file")], "not a directory")


def test_load_model_rejects_a_file_that_is_not_a_model(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"nope")
    with pytest.raises(BadInput, match="not a model file"):
        Mf.load_model(bad)


def test_bad_input_through_the_console_script(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "learn",
            str(tmp_path),
            "--out",
            str(tmp_path / "m.npz"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert proc.returncode == 2
    assert proc.stdout == "" and proc.stderr.count("\n") == 1
    assert proc.stderr.startswith("commplan-study learn: error: ") and str(tmp_path) in proc.stderr


# --- the protocol's domain (issue 44): the commands name none ---------------------------------


def test_demos_records_the_protocols_domain(tmp_path, capsys):
    """`demos --protocol movers` records Movers demonstrators with Movers' own options: the
    demonstrations `replicate` learns its model from (the first of them, here)."""
    status, out, err = _run(
        capsys, ["demos", "--protocol", "movers", "--people", "2", "--out", str(tmp_path), "--json"]
    )
    assert status == 0, err
    doc = json.loads(out)
    assert doc["participants"] == 2 and doc["seed"] == 4404 and doc["condition"] == "default"
    assert doc["trials"] is None and doc["label_fraction"] is None  # options Movers does not take
    logs = [read_trial(Path(p)) for p in doc["logs"]]
    assert [p.relative_to(tmp_path).as_posix() for p in map(Path, doc["logs"])] == [
        "P01/trial-01.mcap",
        "P02/trial-01.mcap",
    ]
    for log in logs:
        assert log.metadata["task"]["domain"] == "movers" and log.completed
        assert all(r["robot"]["message"] is None for r in log.records)


def test_the_domain_refuses_an_option_it_does_not_take(tmp_path, capsys):
    _one_line_error(
        capsys,
        ["demos", "--protocol", "movers", "--trials", "2", "--out", str(tmp_path)],
        "--trials",
        "the movers domain's demos does not take it",
    )
    _one_line_error(
        capsys,
        ["learn", str(tmp_path), "--protocol", "movers", "--out", str(tmp_path / "m.npz")],
        "--protocol",
        "the movers domain does not learn its model",
    )
    _one_line_error(
        capsys,
        ["learn", str(tmp_path), "--out", str(tmp_path / "m.npz"), "--features", "nope"],
        "--features",
        "expected one of position, position-stage",
    )
    assert list(tmp_path.iterdir()) == []
