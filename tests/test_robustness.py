"""The robustness map (`robustness`): its assumption space, its trials with common random
numbers, its indices against SALib's on the same outputs, and a kill and resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from commplan_study.benchmarks import robustness as RB
from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol
from commplan_study.domains.kitchen import simulated
from test_protocol import tiny_text

KEPT = ("resumption_lag_s", "hesitation", "intent_share")  # the tiny map's three assumptions


def tiny_protocol(tmp: Path, extra: str = "") -> Path:
    """quick cut down (2 people, one repetition, no training, K 2, D 3, one DESPOT trial) with
    three ranged assumptions; every other departure fixed at its range's centre, no range."""
    import re

    text = tiny_text(
        participants=2,
        repetitions=1,
        training=False,
        conditions=["Silent", "Hand-crafted", "CommPlan"],
        training_condition="Silent",
        max_steps=450,
    )
    for key, value in (("scenarios", 2), ("depth", 3), ("trials", 1)):
        text, n = re.subn(rf"(?m)^{key} = \d+", f"{key} = {value}", text, count=1)
        assert n == 1
    (tmp / "base.toml").write_text(text)
    lines = ['extends = "base.toml"', "", "[study]", 'name = "tiny"', ""]
    for row in simulated.departures_table(load_protocol("hri2020").population()):
        if row["name"] not in KEPT:
            lo, hi = row["range"]
            lines += [f"[population.{row['name']}]", 'kind = "fixed"', f"value = {(lo + hi) / 2}"]
    path = tmp / "tiny.toml"
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def test_the_assumption_space_is_every_ranged_departure_of_hri2020():
    space = RB.assumptions(load_protocol("hri2020"))
    table = simulated.departures_table(load_protocol("hri2020").population())
    assert [a["name"] for a in space] == [r["name"] for r in table if r["range"]]
    assert len(space) == 12
    assert all(a["bounds"] == r["range"] for a, r in zip(space, table))


def test_a_sample_point_fixes_each_assumption_inside_its_range(tmp_path):
    proto = load_protocol(tiny_protocol(tmp_path))
    space = RB.assumptions(proto)
    assert [a["name"] for a in space] == list(KEPT)
    X = RB.morris_points(space, 3, 4, seed=1)
    assert X.shape == (3 * (len(space) + 1), len(space))
    for row in X:
        point = RB._point([a["name"] for a in space], row)
        pop = RB.with_overrides(proto, point).population()
        for a in space:
            d = getattr(pop, a["name"])
            lo, hi = a["bounds"]
            assert d.kind == "fixed" and lo <= d.value <= hi


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("map")
    proto = load_protocol(tiny_protocol(tmp))
    said = []
    r = RB.run_map(
        proto, tmp / "m", trajectories=2, people=2, workers=1, progress=False, say=said.append
    )
    return proto, tmp, r, said


def test_the_map_says_its_size_and_time_before_it_runs(mapped):
    _, _, r, said = mapped
    assert r["trials"]["total"] == (2 * 4 + 1) * 3 * 2 == 54
    assert "54 trials in all" in said[0]
    assert "s a trial (measured on a CommPlan trial, after one to warm up)" in said[1]
    assert r["trials"]["ran_now"] == 54 and r["trials"]["reused"] == 0


def test_its_indices_are_salibs_on_the_stored_trials(mapped):
    """A second reader: the points' outputs recomputed from the trial files alone, their Morris
    indices by SALib directly, equal the map's."""
    from SALib.analyze import morris

    proto, tmp, r, _ = mapped
    space = r["assumptions"]
    X = RB.morris_points(space, 2, 4, seed=0)
    names = [a["name"] for a in space]
    for o in r["outputs"]:
        contrast, measure = o.rsplit(" [", 1)
        a, b = contrast.split(" - ")
        measure = measure.rstrip("]")
        ys = []
        for row in X:
            key = RB.point_key(RB.settings_sha256(proto), {}, RB._point(names, row))
            d = [
                json.loads((tmp / "m" / "trials" / key / f"{a}-{k:03d}.json").read_text())[measure]
                - json.loads((tmp / "m" / "trials" / key / f"{b}-{k:03d}.json").read_text())[
                    measure
                ]
                for k in (1, 2)
            ]
            ys.append(np.mean(d))
        ref = morris.analyze(RB._problem(space), X, np.array(ys), num_levels=4, seed=0)
        got = [r["morris"][o][n]["mu_star"] for n in names]
        assert got == pytest.approx(list(ref["mu_star"]))
        # the sign shares count the points (Morris's and the protocol's own)
        s = r["sign_shares"][o]
        allv = np.array(ys + [r["nominal"][o]])
        assert s["points"] == 9 and s["above_0"] == pytest.approx(np.mean(allv > 0))


def test_common_random_numbers_the_same_people_and_seeds_at_every_point(mapped):
    """Silent says nothing: of the three assumptions only hesitation touches a robot that does
    not talk, so each person's Silent trial is the same trial at every point of one hesitation
    (the same person, the same seed), and differs between hesitations."""
    proto, tmp, r, _ = mapped
    names = [a["name"] for a in r["assumptions"]]
    by_hesitation = {}
    for row in RB.morris_points(r["assumptions"], 2, 4, seed=0):
        point = RB._point(names, row)
        key = RB.point_key(RB.settings_sha256(proto), {}, point)
        trial = json.loads((tmp / "m" / "trials" / key / "Silent-001.json").read_text())
        del trial["wall_s"]
        by_hesitation.setdefault(point["population.hesitation"], []).append(trial)
    assert len(by_hesitation) >= 2
    for trials in by_hesitation.values():
        assert all(t == trials[0] for t in trials)
    assert len({json.dumps(t[0]) for t in by_hesitation.values()}) > 1


def test_the_files_a_reader_takes_in(mapped):
    _, tmp, r, _ = mapped
    paths = RB.write(r, tmp / "m")
    md = paths["md"].read_text()
    assert "| CommPlan - Silent [shared_reward] |" in md and "mu*" in md
    assert paths["png"].stat().st_size > 10_000
    assert json.loads(paths["json"].read_text())["morris"].keys() == set(r["outputs"])


def test_killed_then_resumed_reuses_every_stored_trial_and_gives_the_same_map(
    mapped, tmp_path, monkeypatch
):
    proto, _, full, _ = mapped
    real = RB.run_one
    calls = []

    def killed(*args):
        calls.append(args)
        if len(calls) == 12:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(RB, "run_one", killed)
    with pytest.raises(KeyboardInterrupt, match="11 of 54 trials of Morris are stored"):
        RB.run_map(proto, tmp_path / "m", trajectories=2, people=2, progress=False, say=list)
    assert len(list((tmp_path / "m" / "trials").glob("*/*.json"))) == 11
    monkeypatch.setattr(RB, "run_one", real)
    again = RB.run_map(proto, tmp_path / "m", trajectories=2, people=2, progress=False, say=list)
    assert again["trials"]["reused"] == 11 and again["trials"]["ran_now"] == 54 - 11
    assert again["morris"] == full["morris"] and again["sign_shares"] == full["sign_shares"]


def test_a_map_resumed_under_another_plan_refuses(mapped, tmp_path):
    """Another simulator (here a --set setting) is refused; another size of the sample (more
    people) is the same map grown: its stored trials are reused."""
    import shutil

    proto, tmp, _, _ = mapped
    shutil.copytree(tmp / "m", tmp_path / "m")  # the module's map stays as it was
    with pytest.raises(RB.BadInput, match="another plan .*set"):
        RB.run_map(
            proto, tmp_path / "m", trajectories=2, people=2, sets={"planner.depth": 3},
            progress=False, say=list,
        )  # fmt: skip
    grown = RB.run_map(proto, tmp_path / "m", trajectories=2, people=3, progress=False, say=list)
    assert grown["trials"]["reused"] == 54 and grown["trials"]["ran_now"] == 81 - 54


def test_the_command_refuses_in_one_line(tmp_path, capsys):
    path = tiny_protocol(tmp_path)
    assert main(["robustness", str(path), "--levels", "3", "--out", str(tmp_path / "x")]) == 2
    assert main(["robustness", str(path), "--set", "population.hesitation=0.3"]) == 2
    assert main(["robustness", str(path), "--sobol", "4", "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith("commplan-study robustness: error: ") for e in err)
    assert "--levels" in err[0] and "--set" in err[1] and "--sobol" in err[2]


def test_sobol_on_the_top_assumptions(tmp_path):
    proto = load_protocol(tiny_protocol(tmp_path))
    r = RB.run_map(
        proto, tmp_path / "m", trajectories=1, people=2, sobol=2, sobol_n=2, progress=False,
        say=list,
    )  # fmt: skip
    assert r["trials"]["total"] == (4 + 1) * 6 + 2 * (2 + 2) * 6
    assert len(r["sobol"]["assumptions"]) == 2
    for per in r["sobol"]["outputs"].values():
        assert set(per) == set(r["sobol"]["assumptions"])
        assert all({"S1", "S1_ci95", "ST", "ST_ci95"} <= set(v) for v in per.values())
    assert r["sign_shares"]["CommPlan - Silent [shared_reward]"]["points"] == 5 + 8


def test_the_command_killed_by_sigterm_keeps_its_trials_and_resumes(tmp_path):
    """`kill PID` mid-map: exit 143, the line that says what it kept; the same command then
    reuses every stored trial."""
    import signal
    import subprocess
    import sys
    import time

    path = tiny_protocol(tmp_path)
    out = tmp_path / "m"
    argv = [sys.executable, "-m", "commplan_study.cli", "robustness", str(path), "--out",
            str(out), "--trajectories", "1", "--people", "2", "--workers", "1"]  # fmt: skip
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while len(list(out.glob("trials/*/*.json"))) < 6 and time.monotonic() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    kept = len(list(out.glob("trials/*/*.json")))
    assert 6 <= kept < 30 and f"{kept} of 30 trials of Morris are stored" in err
    again = subprocess.run([*argv, "--json"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    doc = json.loads(again.stdout)
    assert doc["trials"] == {"total": 30, "ran_now": 30 - kept, "reused": kept}


@pytest.mark.slow
def test_the_map_on_a_local_dask_scheduler_is_the_map_in_process(mapped, tmp_path):
    distributed = pytest.importorskip("distributed")
    proto, _, inline, _ = mapped
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        r = RB.run_map(
            proto, tmp_path / "d", trajectories=2, people=2, progress=False, say=list,
            dask=cluster.scheduler_address,
        )  # fmt: skip
    assert r["morris"] == inline["morris"] and r["sign_shares"] == inline["sign_shares"]


def test_a_map_resumes_after_its_protocol_names_a_confirmation_seed(mapped, tmp_path):
    """Adding [confirmation] changes the protocol's bytes, not what its trials ran: the map
    reuses every one of them."""
    proto, tmp, full, _ = mapped
    sealed = tmp / "tiny-sealed.toml"
    sealed.write_text((tmp / "tiny.toml").read_text() + "\n[confirmation]\nseed = 4141\n")
    import shutil

    shutil.copytree(tmp / "m", tmp_path / "m")
    again = RB.run_map(
        load_protocol(sealed), tmp_path / "m", trajectories=2, people=2, progress=False, say=list
    )
    assert again["trials"] == {"total": 54, "ran_now": 0, "reused": 54}
    assert again["morris"] == full["morris"]
