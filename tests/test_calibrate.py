"""`calibrate`: refuses the study's people, writes its fit into a valid protocol, and the conflict
channel is off (the old participant) at 0."""

import subprocess
import sys

import pytest

from commplan_study.benchmarks import calibrate
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.errors import BadInput


def test_calibrate_refuses_the_study_seed():
    proto = load_protocol("hri2020")
    with pytest.raises(BadInput, match="study's seed"):
        calibrate.calibrate(proto, pilot_seed=proto.study.seed)
    with pytest.raises(BadInput, match="demonstrators"):
        calibrate.calibrate(proto, pilot_seed=1616)


def test_calibrate_cli_refuses_the_study_seed_in_one_line():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "commplan_study.cli",
            "calibrate",
            "hri2020",
            "--pilot-seed",
            "2020",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--pilot-seed" in r.stderr and "study" in r.stderr


def test_calibrate_needs_a_calibration_table(tmp_path):
    text = load_protocol("hri2020").raw.decode()
    bare = tmp_path / "bare.toml"
    bare.write_text(text[: text.index("[calibration]")])
    with pytest.raises(BadInput, match=r"\[calibration\]"):
        calibrate.calibrate(load_protocol(bare))


def test_the_fit_is_written_into_a_valid_protocol():
    proto = load_protocol("hri2020")
    best = {
        "task_time_s": 94.0,
        "task_time_se": 3.0,
        "shared_reward": -315.0,
        "shared_reward_se": 10.0,
        "z_task_time": -0.35,
        "z_shared_reward": -0.93,
    }
    result = {
        "parameter": "hesitation",
        "fitted": 0.3,
        "distribution": calibrate.candidate(0.3),
        "objective": 0.99,
        "pilot_seed": 7117,
        "participants": 12,
        "trials": 40,
        "evaluations": [best] * 7,
        "best": best,
        "package_version": "x",
    }
    text = calibrate.calibrated_text(proto, result)
    again = parse_protocol(text.encode(), proto.path)
    h = again.population().hesitation
    assert (h.kind, h.value) == ("fixed", 0.3)
    assert again.settings.calibration.result.fitted == pytest.approx(0.3)
    assert again.settings.calibration.result.pilot_seed == 7117
    # written twice: one result table, the new one
    twice = calibrate.calibrated_text(
        again, {**result, "fitted": 0.5, "distribution": calibrate.candidate(0.5)}
    )
    assert twice.count("[calibration.result]") == 1
    assert parse_protocol(twice.encode()).settings.calibration.result.fitted == 0.5
    # everything else unchanged
    assert (
        text.split("[population.hesitation]")[0]
        == proto.raw.decode().split("[population.hesitation]")[0]
    )


def test_a_candidate_is_one_value_for_everyone():
    assert calibrate.candidate(0.9) == {"kind": "fixed", "value": 0.9}
