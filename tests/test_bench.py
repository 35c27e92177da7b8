"""`commplan-study bench planner --json` keeps the keys scripts rely on (ARCHITECTURE.md)."""

import json
import math
import subprocess
import sys
import time

import pytest


def test_bench_planner_json_contract(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "bench",
            "planner",
            "--people",
            "2",
            "--despot-trials",
            "1",
            "--scenarios",
            "5",
            "--latency-steps",
            "6",
            "--workers",
            "1",
            "--pomdp-py-people",
            "0",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    out = json.loads(result.stdout)
    assert set(out["latency_s"]) >= {"p50", "p99", "max"} and out["latency_s"]["n"] == 6
    assert out["steps_per_s"] > 0
    assert set(out["policies"]) == {"Silent", "Hand-crafted", "CommPlan", "Oracle"}
    for p in out["policies"].values():
        assert set(p) >= {"n", "mean_shared_reward", "se", "mean_robot_comm"} and p["n"] == 2
        assert p["mean_shared_reward"] < 0
        # the messages by type add up to the messages per trial
        assert sum(p["mean_robot_comm_by_type"].values()) == pytest.approx(p["mean_robot_comm"])
    assert out["policies"]["Silent"]["mean_robot_comm"] == 0
    assert "pomdp_py" in out
    # her own pace bounds every robot's team time from below (the robot can only slow her)
    pace = out["her_own_pace"]
    assert 100 < pace["mean_steps"] < 1500 and pace["silent_minus_pace_steps"] >= -2


def test_bench_rejects_a_bad_budget():
    result = subprocess.run(
        [sys.executable, "-m", "commplan_study.cli", "bench", "planner", "--time-budget", "-1"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1


def test_bench_planner_is_the_protocols_domains():
    """`bench planner` asks the protocol's domain (`Domain.bench_planner`): Movers has none, and
    says so in one line naming task.domain, before any trial."""
    result = subprocess.run(
        [sys.executable, "-m", "commplan_study.cli", "bench", "planner", "--protocol", "movers"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        "commplan-study bench: error: --task.domain: the movers domain does not run bench planner"
    ]


def test_the_reference_is_found_only_where_it_is_given(tmp_path, monkeypatch):
    """No default path outside the project: `--reference` or $COMMPLAN_DESPOT_REF, else none."""
    from planner.problems.bench import REFERENCE_ENV, find_reference

    monkeypatch.delenv(REFERENCE_ENV, raising=False)
    assert find_reference() is None
    run_sh = tmp_path / "run.sh"
    run_sh.write_text("#!/bin/sh\n")
    assert find_reference(str(run_sh)) == run_sh
    monkeypatch.setenv(REFERENCE_ENV, str(run_sh))
    assert find_reference() == run_sh
    assert find_reference(str(tmp_path / "missing.sh")) is None


def test_bench_solver_runs_ours_without_the_reference():
    """`bench solver`'s path through our side (it once failed at its first line: the problems'
    initial_belief() became (belief, updater))."""
    from planner.problems.bench import side_by_side

    out = side_by_side({"tag": 1, "rocksample": 1}, time_s=0.02, n_scenarios=20, depth=10)
    for problem in ("tag", "rocksample"):
        ours = out["problems"][problem]["ours"]
        assert ours["runs"] == 1 and math.isfinite(ours["mean"])


def test_the_reference_runs_beside_ours_however_much_it_prints(tmp_path):
    """The reference runs while ours does, as the side-by-side says: its -v 3 log (here a fake
    reference printing 700 kB, far more than a pipe holds) must not stall it until ours is done.
    It once went to a pipe that nothing read before ours finished: the reference slept in
    write() at 20 % of a core, and the two ran one after the other."""
    from planner.problems.bench import side_by_side

    marker = tmp_path / "reference-finished"
    fake = tmp_path / "run.sh"
    fake.write_text(
        "#!/bin/bash\n"
        "for i in $(seq 3000); do\n"
        "  echo 'INFO: Trials: no. / max length = 10 / 3'\n"
        "  echo 'INFO: # nodes: expanded / total / policy = 20 / 40 / 1'\n"
        "  echo 'INFO: Time (CPU s): path / expansion / backup / total = 0.1 / 0.1 / 0.1 / 0.25'\n"
        "  echo 'INFO: [RunStep] Time spent in N6despot6DESPOTE::Search(): 0.26'\n"
        "done\n"
        "echo 'Average total discounted reward (stderr) = -6.5 (0.5)'\n"
        f"touch '{marker}'\n"
    )
    fake.chmod(0o755)
    seen = []

    def log(msg):
        if "ours run" in msg:  # ours has finished a run: the reference must be done
            for _ in range(200):
                if marker.exists():
                    break
                time.sleep(0.05)
            seen.append(marker.exists())

    out = side_by_side({"tag": 1}, time_s=0.02, n_scenarios=20, depth=10, reference=fake, log=log)
    assert seen == [True]
    ref = out["problems"]["tag"]["reference"]
    assert ref["moves"] == 3000 and ref["trials_per_s"] == pytest.approx(40.0)
    assert out["problems"]["tag"]["ratios"]["trials_per_s"] > 0
