"""Issue 29's smaller items (a newcomer's path): help texts, `bench` per benchmark, `replay`'s
output and display, `inspect`'s rounding and dialogue, a missing model file, the Williams
warning, `demo --out` on someone's folder, the 'wrote ...' line at 80 columns."""

from __future__ import annotations

import argparse
import re

import pytest

from commplan_study.cli import build_parser, main
from commplan_study.design import BUILTIN
from commplan_study.design.schedule import balance_warning
from test_protocol import tiny_text
from test_trial_log import AskingGreedy, logged_trial


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, deeper in _subparsers(sub):
                    yield f"{name} {inner}", deeper


def test_every_protocol_argument_names_every_built_in_protocol():
    """'built-in name: hri2020, quick' named 2 of the 5."""
    seen = []
    for name, sub in _subparsers(build_parser()):
        for a in sub._actions:
            if a.dest == "protocol" and a.help and name not in ("demo",):
                seen.append(name)
                assert all(b in a.help for b in BUILTIN), (name, a.help)
    assert {"trial", "run", "schedule", "sweep", "prereg", "replicate", "bench planner"} <= set(
        seen
    )


def test_bench_help_is_per_benchmark():
    """`bench --help` listed the flags of three benchmarks as one."""
    subs = dict(_subparsers(build_parser()))
    flags = {
        name: {o for a in subs[f"bench {name}"]._actions for o in a.option_strings}
        for name in ("planner", "study", "solver")
    }
    assert "--runs-tag" in flags["solver"] and "--runs-tag" not in flags["planner"]
    assert "--pomdp-py-people" in flags["planner"] and "--pomdp-py-people" not in flags["solver"]
    assert flags["study"] == {"-h", "--help", "--protocol", "--json"}
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["bench", "solver", "--trials", "3"])
    assert e.value.code == 2


@pytest.fixture(scope="module")
def talking_log(tmp_path_factory, task, comm_model):
    path = tmp_path_factory.mktemp("nc") / "talk.mcap"
    logged_trial(task, comm_model, path, seed=3, policy=AskingGreedy(task))
    return path


def test_replay_save_refuses_to_overwrite_and_an_unwritable_place_is_one_line(
    talking_log, tmp_path, capsys, monkeypatch
):
    existing = tmp_path / "x.rrd"
    existing.write_bytes(b"kept")
    assert main(["replay", str(talking_log), "--save", str(existing)]) == 2
    assert "already exists; not overwritten" in capsys.readouterr().err
    assert existing.read_bytes() == b"kept"
    assert main(["replay", str(talking_log), "--save", "/proc/x.rrd"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--save /proc/x.rrd: cannot write there" in err[0]
    # no display (a server, ssh): one line saying what works, not the viewer's winit errors
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "RERUN_CLI_PATH"):
        monkeypatch.delenv(name, raising=False)
    assert main(["replay", str(talking_log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no display for the Rerun viewer" in err[0] and "--save" in err[0]


def test_inspect_rounds_its_lines_and_shows_the_dialogue(talking_log, capsys):
    from commplan_study.log import read_trial

    log = read_trial(talking_log)
    assert main(["inspect", str(talking_log), "--dialogue"]) == 0
    out = capsys.readouterr().out
    reward = re.search(r"shared_reward: (\S+)", out).group(1)
    assert reward == f"{log.summary['shared_reward']:.2f}"  # not -275.87298334620743
    said = [line for line in out.splitlines() if line.startswith("  step ")]
    assert len(said) == len(log.utterances) > 0
    first = log.utterances[0]
    assert said[0].endswith(first["message"]) and first["name"] in said[0]
    import json

    assert main(["inspect", str(talking_log), "--dialogue", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [d["message"] for d in doc["dialogue"]] == [u["message"] for u in log.utterances]
    assert doc["summary"]["shared_reward"] == log.summary["shared_reward"]  # full precision


def test_a_missing_model_file_names_the_protocol_the_field_and_the_resolved_path(tmp_path, capsys):
    text = tiny_text(participants=2, repetitions=1)
    text = text.replace("[human_model]\n", '[human_model]\nmodel = "../models/none.npz"\n', 1)
    proto = tmp_path / "p" / "p.toml"
    proto.parent.mkdir()
    proto.write_text(text)
    assert main(["run", str(proto), "--out", str(tmp_path / "S")]) == 2
    err = capsys.readouterr().err
    assert (
        f"{proto}: field human_model.model: no such model file {tmp_path / 'models' / 'none.npz'}"
        in err
    )
    assert not (tmp_path / "S").exists()


def test_the_williams_warning_counts_right_and_is_said_when_the_design_is_made(tmp_path, capsys):
    said = balance_warning(
        type("S", (), {"counterbalancing": "williams", "conditions": ["a", "b", "c"]})(), 7
    )
    assert "1 order has 2 participants and 5 orders have 1 participant;" in said
    proto = tmp_path / "p.toml"
    proto.write_text(tiny_text(participants=3, repetitions=1))
    out = tmp_path / "S"
    assert main(["run", str(proto), "--out", str(out), "--workers", "1"]) == 0
    assert "warning: 3 participants do not fill" in capsys.readouterr().err
    assert main(["run", str(proto), "--out", str(out), "--workers", "1"]) == 0  # resumed
    assert "do not fill" not in capsys.readouterr().err


def test_demo_refuses_an_unrelated_non_empty_directory(tmp_path, capsys):
    """`run` refused it; `demo --out` wrote its stages into it."""
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("mine")
    assert main(["demo", "--out", str(mine)]) == 2
    err = capsys.readouterr().err
    assert "is not a replicate/demo output" in err and "thesis.tex" in err
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]


def test_the_wrote_line_is_wrapped_to_columns(tmp_path, capsys, monkeypatch):
    from test_analysis_cli import paper_like_csv

    csv = paper_like_csv(tmp_path / "t.csv")
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["analyze", str(csv), "--no-order-check"]) == 0
    err = capsys.readouterr().err.splitlines()
    wrote = [i for i, line in enumerate(err) if line.startswith("wrote ")]
    assert wrote and all(len(line) <= 80 for line in err[wrote[0] :]), err
    assert "table1.tex" in " ".join(err[wrote[0] :])


# --- issue 40: a newcomer's first hour ---------------------------------------------------------


def test_trial_participant_is_the_studys_participant_and_says_which_seed_drew_her(tmp_path, capsys):
    """`trial --participant 1` drew her with study seed 0, another person than the study's P01
    (seed 2020), yet said "participant 1 of quick" and labelled the log P01."""
    import json
    from dataclasses import asdict

    from commplan_study.design.protocol import load_protocol
    from commplan_study.log import read_trial

    quick = load_protocol("quick")
    argv = ["trial", "--protocol", "quick", "--condition", "greedy", "--participant", "2"]
    out = tmp_path / "t.mcap"
    assert main([*argv, "--max-steps", "3", "--out", str(out), "--json"]) == 0
    said = capsys.readouterr()
    meta = read_trial(out).metadata
    study_p02 = asdict(quick.population().participant(quick.study.seed, 2))
    assert {k: meta["human"][k] for k in study_p02} == study_p02
    assert meta["participant"] == "P02" and json.loads(said.out)["study_seed"] == quick.study.seed
    assert f"P02 of quick, drawn with its study seed {quick.study.seed}" in said.err
    other = tmp_path / "o.mcap"
    assert main([*argv, "--study-seed", "0", "--max-steps", "3", "--out", str(other)]) == 0
    said = capsys.readouterr()
    assert read_trial(other).metadata["participant"] == "seed0-P02"
    assert "participant 2 of study seed 0, not quick's P02" in said.out


def test_trial_shows_progress_and_rounds_its_reward(tmp_path, capsys):
    out = tmp_path / "t.mcap"
    assert main(["trial", "--condition", "greedy", "--max-steps", "30", "--out", str(out)]) == 0
    said = capsys.readouterr()
    assert "trial: step 1 of at most 30" in said.err  # silent for minutes before
    assert re.search(r"shared_reward: -30\.00$", said.out, re.M), said.out


def test_inspect_tells_the_logs_completeness_from_the_tasks_and_names_a_missing_study(
    tmp_path, capsys
):
    """It said "complete, 60 steps" and then "completed: False", and a blank `study:`."""
    out = tmp_path / "t.mcap"
    assert main(["trial", "--condition", "greedy", "--max-steps", "20", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["inspect", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].endswith(": a whole log, 20 steps, 0 utterances"), lines[0]
    assert "completed: False (the step limit came first)" in "\n".join(lines)
    study = next(line for line in lines if line.strip().startswith("study:"))
    assert study.split(":", 1)[1].strip().startswith("none"), study


def test_prereg_of_an_extending_protocol_gives_its_own_numbers(tmp_path, capsys):
    """The README's my.toml (extends hri2020, 12 participants) got the title "... 15
    participants ..." (hri2020's description) and the sample "N = 12 participants"."""
    my = tmp_path / "my.toml"
    my.write_text('extends = "hri2020"\n\n[study]\nname = "my-study"\nparticipants = 12\n')
    assert main(["prereg", str(my), "--out", str(tmp_path / "p.md")]) == 0
    text = (tmp_path / "p.md").read_text().split("<!-- commplan-prereg")[0]
    title = text.split("### Title\n\n", 1)[1].splitlines()[0]
    assert "12 participants" in title and "15 participants" not in text, title
    assert "N = 12 participants" in text


def test_replay_save_takes_a_directory_for_one_log_and_checks_the_input_first(
    talking_log, tmp_path, capsys
):
    """`replay LOG --save DIR` said "expected a file name ending in .rrd" even for an existing
    directory (the README shows `--save DIR`), and said it before a missing LOG."""
    there = tmp_path / "there"
    there.mkdir()
    assert main(["replay", str(talking_log), "--save", str(there)]) == 0
    assert [f.suffix for f in there.iterdir()] == [".rrd"]
    new, again = tmp_path / "new", tmp_path / "again.mcap"  # new: made, in one that exists
    again.write_bytes(talking_log.read_bytes())
    assert main(["replay", str(talking_log), str(again), "--save", str(new)]) == 0
    assert len(list(new.glob("*.rrd"))) == 2
    capsys.readouterr()
    missing = tmp_path / "nope.mcap"
    assert main(["replay", str(missing), "--save", str(tmp_path / "x.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{missing}: no such file" in err[0], err


def test_an_existing_output_names_the_flag_that_replaces_it(talking_log, tmp_path, capsys):
    out = tmp_path / "x.rrd"
    out.write_bytes(b"kept")
    assert main(["replay", str(talking_log), "--save", str(out)]) == 2
    assert "(--overwrite replaces it)" in capsys.readouterr().err  # not "the overwrite option"


def test_a_built_in_protocols_design_note_is_said_once_in_the_schedules_header(
    tmp_path, capsys, monkeypatch
):
    """quick and hri2020 printed their own 178-column Williams warning on every `schedule` and
    `run`, and a schedule row was 129-227 columns."""
    monkeypatch.setenv("COLUMNS", "200")  # 80 is the widest, whatever the terminal
    assert main(["schedule", "hri2020"]) == 0
    said = capsys.readouterr()
    assert said.out.count("do not fill whole Williams blocks") == 1 and said.err == ""
    assert said.out.splitlines()[1].startswith("note: 15 participants do not fill")
    assert max(len(line) for line in said.out.splitlines()) <= 80
    assert main(["run", "quick", "--out", str(tmp_path / "S"), "--workers", "1"]) == 0
    assert "do not fill" not in capsys.readouterr().err  # quick's own 3: its known design
    mine = tmp_path / "mine.toml"
    mine.write_text(tiny_text(participants=3, repetitions=1))
    assert main(["run", str(mine), "--out", str(tmp_path / "M"), "--workers", "1"]) == 0
    err = capsys.readouterr().err.splitlines()
    warned = [i for i, line in enumerate(err) if line.startswith("warning: 3 participants")]
    assert warned and all(len(line) <= 80 for line in err[warned[0] : warned[0] + 3])


def test_an_extends_error_names_the_file_that_holds_it(tmp_path, capsys):
    mine = tmp_path / "my.toml"
    mine.write_text('extends = "hri2021"\n')
    assert main(["schedule", str(mine)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{mine}: field extends: no protocol 'hri2021'" in err[0], err


def test_analyze_says_nothing_before_its_one_line_error(tmp_path, capsys):
    assert main(["analyze", str(tmp_path)]) == 2  # a directory, not a study's
    assert capsys.readouterr().err.strip().splitlines() == [
        f"commplan-study analyze: error: {tmp_path}: not a study directory (no study.sqlite)"
    ]
    assert main(["analyze", str(tmp_path / "none.csv")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_p_value_below_the_floor_reads_p_less_than(capsys):
    """The results page said "p = < 0.001"."""
    import json
    from pathlib import Path

    from commplan_study.pipeline import results as R

    doc = json.loads((Path(__file__).parents[1] / "docs" / "results.json").read_text())
    # a p below the floor in the page's own figures, whatever the committed run found
    doc["measures"]["shared_reward"]["friedman"]["p"] = 2e-5
    page = R.render(doc, "shared_reward.png")
    assert "p < 0.001" in page and "= <" not in page


def test_one_name_one_count_across_commands_and_the_table_in_the_docs():
    """`--trials` was trials per demonstrator, pilot people, DESPOT trials a decision, Optuna
    candidates and paired trials per policy; people were `--trials`, `--participants` or
    `--people`; `--workers` defaulted to the cores for `run` and to 1 or 2 elsewhere."""
    from pathlib import Path

    from commplan_study.cli import options

    rows = options.rows()
    by_name: dict[str, list[tuple[str, str, str]]] = {}
    for command, option, what, default in rows:
        by_name.setdefault(option, []).append((command, what, default))
    assert [c for c, _, _ in by_name["--trials"]] == ["demos"]  # trials per person, only
    assert all("people" in w or "demonstrators" in w for _, w, _ in by_name["--people"])
    assert all("participants" in w for _, w, _ in by_name["--participants"])
    assert all(w.startswith("DESPOT trials per decision") for _, w, _ in by_name["--despot-trials"])
    assert {d for _, _, d in by_name["--workers"]} == {
        "the number of cores; 1 runs in this process"
    }
    assert len(by_name["--workers"]) >= 8
    for gone in ("--effort", "--recovery", "--pomdp-py-trials", "--n"):
        assert gone not in by_name
    page = (Path(__file__).parents[1] / "docs" / "commands.md").read_text(encoding="utf-8")
    assert options.block() in page, (
        "docs/commands.md's option table is not the parsers': "
        "python -m commplan_study.cli.options --update docs/commands.md"
    )


def test_an_old_option_name_still_works_for_a_release_with_a_note(capsys):
    parser = build_parser()
    args = parser.parse_args(["sweep", "quick", "--set", "planner.depth=4", "--trials", "3"])
    assert args.people == 3
    assert "--trials is now --people" in capsys.readouterr().err
    args = parser.parse_args(["calibrate", "quick", "--participants", "4", "--trials", "9"])
    assert (args.people, args.despot_trials) == (4, 9)
    assert parser.parse_args(["calibrate", "quick"]).people is None  # the new one's default
    assert "--trials" not in parser._subparsers._group_actions[0].choices["sweep"].format_help()


def test_trial_and_session_name_one_participant_alike():
    parser = build_parser()
    trial = parser.parse_args(["trial", "--out", "x.mcap", "--participant", "P03"])
    session = parser.parse_args(["session", "quick", "--study", "S", "--participant", "3"])
    assert trial.participant == 3 and session.participant == "P03"


# --- the README's first hour ------------------------------------------------------------------

REPO = __import__("pathlib").Path(__file__).parents[1]
# docs/confirmation/ holds records, not prose: the preregistration carries its protocol verbatim
USER_DOCS = [
    REPO / "README.md",
    *sorted(p for p in (REPO / "docs").rglob("*.md") if "confirmation" not in p.parts),
]


def test_the_readmes_ten_second_path_runs_as_written(tmp_path):
    """The quick start's commands after the install, run as a newcomer pastes them: each exits
    0 and leaves what the README says it does."""
    import shlex
    import subprocess
    import sys

    text = (REPO / "README.md").read_text(encoding="utf-8")
    block = text.split("## Quick start")[1].split("```bash\n")[1].split("```")[0]
    lines = [ln.split("  #")[0].strip() for ln in block.splitlines()]
    path = [ln for ln in lines if ln.startswith("commplan-study ")]
    assert [ln.split()[1] for ln in path] == ["run", "analyze", "replay"], path
    for line in path:
        argv = shlex.split(line)[1:]
        if argv[0] == "replay":  # the shell's glob, done here
            argv = [argv[0], *sorted(str(p) for p in tmp_path.glob(argv[1])), *argv[2:]]
        done = subprocess.run(
            [sys.executable, "-m", "commplan_study.cli", *argv],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, (line, done.stderr[-2000:])
    study = tmp_path / "quick-study"
    assert len(list(study.glob("logs/P0*/*.mcap"))) == 12
    assert (study / "results").is_dir() and len(list((study / "replay").glob("*.rrd"))) == 4


def test_the_user_documentation_names_no_issue_or_commit():
    """The docs mentioned issue numbers and commits ("main at `7e64680`"), which mean nothing
    to a user; a protocol's sha256 prefix is data, not a commit."""
    import json

    record = json.loads((REPO / "docs" / "confirmation" / "prediction.json").read_text())
    # the confirmation's sentence names its record's hashes by their first 12 digits
    hashes = [record[k] for k in ("protocol_sha256", "model_sha256", "source_sha256")]
    for page in USER_DOCS:
        text = page.read_text(encoding="utf-8")
        assert not re.search(r"\b[Ii]ssues? \d+", text), page
        for m in re.finditer(r"`([0-9a-f]{7,40})`", text):
            if any(h.startswith(m.group(1)) for h in hashes):
                continue
            assert "sha256" in text[max(0, m.start() - 40) : m.start()], (page, m.group(0))


def test_the_docs_agree_on_extras_and_where_the_log_schema_is():
    install = (REPO / "docs" / "install.md").read_text(encoding="utf-8")
    assert "`parquet`" in install  # the extras listed omitted it
    log_format = (REPO / "docs" / "log-format.md").read_text(encoding="utf-8")
    assert "(log-schema.md)" in log_format  # not back to ARCHITECTURE.md, which sends here
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    results = readme.split("## Results")[1]
    assert "43 minutes" in results and "43 minutes" in install  # one time, or why two
    assert "p = <" not in readme and (REPO / "CHANGELOG.md").is_file()
    prose = results.split("<!-- results: end -->")[1]
    assert not re.search(r"\bstall\b|previous run", prose)  # history: the changelog


def test_the_experimenters_socket_sees_a_state_that_came_and_went_while_it_was_busy():
    """tests/browser.Experimenter.wait_until read every queued message and asked its predicate
    of the latest only: a trial `running` and then `completed` before it looked (a loaded
    machine, a 3 s trial) was never seen running, and the wait failed by the machine's speed."""
    import json

    from browser import Experimenter

    def status(state):
        return json.dumps({"type": "status", "schedule": [{"status": state}]})

    class Socket:  # both messages already queued, as when the test process was descheduled
        queue = [status("running"), status("completed")]

        def recv(self, timeout=None):
            if not self.queue:
                raise TimeoutError
            return self.queue.pop(0)

    ex = object.__new__(Experimenter)
    ex.ws, ex.status, ex.phase, ex.step = Socket(), {}, {}, 0
    ex.wait_until(lambda x: x.status["schedule"][0]["status"] == "running", timeout=1)
    ex.wait_until(lambda x: x.status["schedule"][0]["status"] == "completed", timeout=1)
