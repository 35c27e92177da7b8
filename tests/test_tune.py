"""`tune`: the search over CommPlan's price of a message (benchmarks.tune).

The slow tests run real (quick-protocol) trials: a search killed with SIGKILL mid-trial and
resumed loses no trial and repeats none, and proposes what an unbroken search does; the same
search on a real Dask scheduler with two worker processes gives the same figures as in process.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from commplan_study.benchmarks import tune
from commplan_study.cli import main
from commplan_study.design.protocol import load_protocol, parse_protocol
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.settings import robot_settings

SPACE = """
[parameters."planner.cost.inform.rho_a"]
low = 0.1
high = 10.0
log = true

[parameters."planner.cost.command.rho_b"]
low = 1.0
high = 30.0
"""
# a tiny search: 2 pilot people, rungs after 1 and 2, 3 candidates (the paper's first)
ARGS = ["--candidates", "3", "--people", "2", "--min-people", "1", "--eta", "2", "--startup", "2"]


@pytest.fixture
def space(tmp_path):
    p = tmp_path / "space.toml"
    p.write_text(SPACE)
    return p


def _finished(out: Path):
    import optuna

    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=f"sqlite:///{out / tune.STORAGE}")
    return study.get_trials(deepcopy=False)


def test_space_file_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "s.toml"
    for text, expected in (
        ('[parameters."planner.cost.inform.rho_a"]\nlow = 2.0\nhigh = 1.0\n', "low < high"),
        (
            '[parameters."communication.rho_a"]\nlow = 0.5\nhigh = 2.0\n',
            "not a field of the planner's cost",
        ),
        (
            '[parameters."planner.cost.ask.rho_b"]\nlow = 0.0\nhigh = 2.0\nlog = true\n',
            "a log range needs low > 0",
        ),
        ("[space]\n", "expected one table"),
    ):
        bad.write_text(text)
        with pytest.raises(BadInput, match=expected) as exc:
            tune.load_space(bad)
        assert str(bad) in str(exc.value)


def test_tune_refuses_the_study_seed_and_a_space_without_the_paper_cost(tmp_path, space, capsys):
    from commplan_study.design.protocol import load_protocol

    out, study = tmp_path / "T", str(load_protocol("quick").study.seed)  # quick's people
    assert (
        main(
            [
                "tune",
                "quick",
                "--space",
                str(space),
                "--out",
                str(out),
                *ARGS,
                "--pilot-seed",
                study,
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"--pilot-seed: {study} is the study's seed" in err
    assert (
        main(
            [
                "tune",
                "quick",
                "--space",
                str(space),
                "--out",
                str(out),
                *ARGS,
                "--validate-seed",
                study,
            ]
        )
        == 2
    )
    assert f"--validate-seed: {study} is the study's seed" in capsys.readouterr().err
    assert (
        main(
            [
                "tune",
                "quick",
                "--space",
                str(space),
                "--out",
                str(out),
                *ARGS,
                "--validate-seed",
                "7117",
            ]
        )
        == 2
    )  # the search's own people
    assert "is the search's pilot seed" in capsys.readouterr().err
    narrow = tmp_path / "narrow.toml"
    narrow.write_text('[parameters."planner.cost.ask.rho_b"]\nlow = 16.0\nhigh = 20.0\n')
    assert main(["tune", "quick", "--space", str(narrow), "--out", str(out), *ARGS]) == 2
    assert "does not hold the paper's value 15.0" in capsys.readouterr().err
    assert not out.exists()  # nothing written


def test_rungs_of_successive_halving():
    assert tune.rungs(12, 2, 3) == [2, 6, 12]
    assert tune.rungs(12, 4, 3) == [4, 12]
    assert tune.rungs(2, 1, 2) == [1, 2]
    assert tune.rungs(5, 5, 3) == [5]


def _cli(out, space, *extra):
    return [
        sys.executable,
        "-m",
        "commplan_study.cli",
        "tune",
        "quick",
        "--space",
        str(space),
        "--out",
        str(out),
        *ARGS,
        *extra,
    ]


@pytest.mark.slow
def test_tune_killed_and_resumed_loses_and_repeats_no_trial(tmp_path, space):
    """SIGKILL during the second candidate, then the same command again."""
    out = tmp_path / "K"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_cli(out, space), stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("tune: trial 1/3 ["):  # the paper's cost done
            time.sleep(1.0)  # the second candidate's first trial is under way
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, "".join(lines)
    before = _finished(out)
    assert [t.state.name for t in before] == ["COMPLETE", "RUNNING"], before
    first = (before[0].params, before[0].value, before[0].datetime_complete)
    silent_cache = out / "silent-7117.json"
    silent_mtime = silent_cache.stat().st_mtime_ns

    res = subprocess.run(
        _cli(out, space, "--json"), capture_output=True, text=True, env=env, timeout=900
    )
    assert res.returncode == 0, res.stderr
    assert "trial 1 was interrupted: marked failed, its candidate runs again" in res.stderr
    assert silent_cache.stat().st_mtime_ns == silent_mtime  # Silent ran once
    after = _finished(out)
    states = [t.state.name for t in after]
    assert states[:2] == ["COMPLETE", "FAIL"] and after[1].user_attrs["interrupted"]
    done = [t for t in after if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(done) == 3  # none lost
    assert (done[0].params, done[0].value, done[0].datetime_complete) == first  # not rerun
    # the interrupted candidate ran again, once, in its own place; no candidate twice
    assert done[1].params == after[1].params
    assert len({json.dumps(t.params, sort_keys=True) for t in done}) == 3
    result = json.loads(res.stdout)
    assert result["trials"] == 3 and result["interrupted"] == 1

    # what an unbroken search proposes and finds: the same
    ref = subprocess.run(
        _cli(tmp_path / "U", space, "--json"), capture_output=True, text=True, env=env, timeout=900
    )
    assert ref.returncode == 0, ref.stderr
    unbroken = json.loads(ref.stdout)
    strip = [{k: h[k] for k in ("params", "value", "state", "people")} for h in unbroken["history"]]
    assert [
        {k: h[k] for k in ("params", "value", "state", "people")} for h in result["history"]
    ] == strip
    assert unbroken["figures"] == result["figures"]
    assert (out / "history.png").stat().st_size > 10_000


@pytest.mark.slow
def test_tune_on_a_local_dask_scheduler_with_two_workers(tmp_path, space):
    distributed = pytest.importorskip("distributed")
    inline = tmp_path / "I"
    assert main(["tune", "quick", "--space", str(space), "--out", str(inline), *ARGS]) == 0
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, host="127.0.0.1"
    ) as cluster:
        on_dask = tmp_path / "D"
        assert (
            main(
                [
                    "tune",
                    "quick",
                    "--space",
                    str(space),
                    "--out",
                    str(on_dask),
                    *ARGS,
                    "--dask",
                    cluster.scheduler_address,
                ]
            )
            == 0
        )
    a = json.loads((inline / "search-result.json").read_text())
    b = json.loads((on_dask / "search-result.json").read_text())
    assert a["history"] == b["history"] and a["figures"] == b["figures"]


@pytest.mark.slow
def test_tune_validates_and_writes_a_protocol_that_extends_its_base(tmp_path, space):
    out, proto, page = tmp_path / "T", tmp_path / "quick-tuned.toml", tmp_path / "cost.md"
    assert (
        main(
            [
                "tune",
                "quick",
                "--space",
                str(space),
                "--out",
                str(out),
                *ARGS,
                "--validate-seed",
                "7118",
                "--validate-people",
                "2",
                "--write-protocol",
                str(proto),
                "--report",
                str(page),
            ]
        )
        == 0
    )
    tuned = parse_protocol(proto.read_bytes(), proto)
    result = json.loads((out / "search-result.json").read_text())
    best = result["best"]["params"]
    cost = robot_settings(tuned).cost
    assert cost.rho_a[1] == pytest.approx(best["planner.cost.inform.rho_a"], rel=1e-3)
    assert cost.rho_b[0] == pytest.approx(best["planner.cost.command.rho_b"], rel=1e-3)
    assert tuned.settings.communication == load_protocol("quick").settings.communication
    t = tuned.settings.tuning
    assert (t.search_seed, t.validation_seed, t.trials) == (7117, 7118, 3)
    check = json.loads((out / "validation-7118.json").read_text())
    assert t.validation_gain == pytest.approx(
        check["figures"]["contrasts"]["tuned - Silent"]["mean"], rel=1e-3
    )
    text = page.read_text()
    assert "seed 7117" in text and "seed 7118" in text
    assert (tmp_path / "cost_shaping-history.png").exists()
