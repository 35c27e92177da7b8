"""What `analyze` prints and writes, as a reader of the paper sees it (issue 15, analysis output).

Widths are measured in characters: the output is plain text, one character per column.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import struct
import subprocess
import sys
import termios

import numpy as np
import pandas as pd
import pytest

from commplan_study.cli import main
from test_analysis_cli import CONDITIONS, REPO, paper_like_csv, run_json
from test_analysis_trials import fake_log  # noqa: F401  (fixture: the fake log reader)
from test_analysis_trials import logged_study, study_rows, summary, write_study

ENV = {**os.environ, "PYTHONPATH": str(REPO)}
ENV.pop("COLUMNS", None)


def analyze_piped(*argv) -> subprocess.CompletedProcess:
    """`analyze` in a subprocess with stdout a pipe and no COLUMNS."""
    return subprocess.run(
        [sys.executable, "-m", "commplan_study.cli", "analyze", *map(str, argv)],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=300,
    )


def analyze_text(capsys, monkeypatch, *argv, columns: int = 80) -> str:
    """stdout of `analyze` run in this process, told the width by COLUMNS (as a pipe is)."""
    monkeypatch.setenv("COLUMNS", str(columns))
    assert main(["analyze", *map(str, argv)]) == 0
    return capsys.readouterr().out


def analyze_on_terminal(*argv, columns: int = 80) -> str:
    """stdout of `analyze` on a pseudo-terminal `columns` wide (what `stty cols 80` gives)."""
    leader, follower = pty.openpty()
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 50, columns, 0, 0))
    proc = subprocess.Popen(
        [sys.executable, "-m", "commplan_study.cli", "analyze", *map(str, argv)],
        stdout=follower,
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(leader)
    assert proc.wait(timeout=300) == 0
    return b"".join(chunks).decode().replace("\r\n", "\n")


def assert_readable(text: str, width: int, doc: dict) -> None:
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= width, max(lines, key=len)
    assert "…" not in text and "\x1b" not in text  # nothing cut, no escape codes in a file
    assert not [line for line in lines if line != line.rstrip()]  # no padding
    for measure in doc["measures"].values():
        for pair in measure["pairwise"]:
            for key in ("p", "p_holm"):  # every p-value in full, and z
                assert f"{pair[key]:.4f}" in text, (key, pair)
            assert f"{pair['z']:.2f}" in text
        assert f"{measure['friedman']['p']:.4f}" in text


def test_printed_output_fits_80_columns_on_a_terminal(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    doc = run_json(capsys, csv, "--out", tmp_path / "o")
    text = analyze_on_terminal(csv, "--out", tmp_path / "o", columns=80)
    assert_readable(text, 80, doc)
    assert re.search(r"^Table 1: .*N = 8\)\.$", text, re.M)  # the caption on one line


def test_piped_output_is_80_wide_without_columns(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    doc = run_json(capsys, csv, "--out", tmp_path / "o")
    done = analyze_piped(csv, "--out", tmp_path / "o")
    assert done.returncode == 0, done.stderr
    assert_readable(done.stdout, 80, doc)
    for name in ("Shared Reward", "Task Time (s)", "Number of Robot Comm.", *CONDITIONS):
        assert name in done.stdout


@pytest.mark.parametrize("columns, width", [(100, 100), (200, 80), (64, 64)])
def test_output_follows_columns(tmp_path, capsys, monkeypatch, columns, width):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    doc = run_json(capsys, csv, "--out", tmp_path / "o")
    assert_readable(analyze_text(capsys, monkeypatch, csv, columns=columns), width, doc)


def test_long_condition_names_still_show_every_value(tmp_path, capsys, monkeypatch):
    rows = [
        {"participant": f"S{i}", "condition": c, "score": float(i * (j + 1))}
        for i in range(1, 7)
        for j, c in enumerate(
            ["a rather long condition name number one", "another long condition name, second"]
        )
    ]
    csv = tmp_path / "long.csv"
    pd.DataFrame(rows).to_csv(csv, index=False)
    doc = run_json(capsys, csv)
    assert_readable(analyze_text(capsys, monkeypatch, csv, columns=60), 60, doc)


def test_fluency_flag_adds_the_fluency_measures(tmp_path, capsys, fake_log):
    study = logged_study(tmp_path / "S", fake_log, 4)
    doc = run_json(capsys, study, "--fluency")
    assert set(doc["measures"]) == {
        "shared_reward",
        "task_time_s",
        "human_idle",
        "robot_idle",
        "concurrent_activity",
        "functional_delay",
    }
    assert main(["analyze", str(study), "--fluency"]) == 0
    printed = capsys.readouterr().out
    for label in ("Human Idle", "Robot Idle", "Concurrent Activity", "Functional Delay"):
        assert label in printed
    assert (study / "results" / "human_idle.png").is_file()
    stats = pd.read_csv(study / "results" / "statistics.csv")
    assert "functional_delay" in set(stats["measure"])


def test_caption_gives_the_n_of_each_measure(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    df = pd.read_csv(csv)
    df.loc[(df["participant"] == "P03") & (df["condition"] == "Silent"), "task_time_s"] = np.nan
    df.to_csv(csv, index=False)
    out = tmp_path / "o"
    assert main(["analyze", str(csv), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    n = pd.read_csv(out / "table1.csv").iloc[0]
    assert (n["shared_reward_n"], n["task_time_s_n"], n["n_robot_comm_n"]) == (8, 7, 8)
    md = (out / "table1.md").read_text()
    assert "N = 8" in md and "Task Time (s): n = 7" in md
    assert "Task Time (s): n = 7" in " ".join(printed.split())  # wrapped at 80 columns
    assert r"Task Time (s): $n = 7$" in (out / "table1.tex").read_text()


def mixed_study(tmp_path):
    """4 participants with a training trial each; P03's CommPlan trials failed."""
    rows = study_rows(4)
    for r in rows:
        if r["participant"] == "P03" and r["condition"] == "CommPlan" and not r["training"]:
            r["status"], r["summary_json"] = "failed", None
    return write_study(tmp_path / "S", rows), rows


def test_exclusions_are_counted_and_listed_consistently(tmp_path, capsys):
    study, rows = mixed_study(tmp_path)
    assert main(["analyze", str(study)]) == 0
    captured = capsys.readouterr()
    m = re.search(
        r"analysed (\d+) of (\d+) trials \((\d+) of (\d+) participants\); "
        r"excluded: (\d+) participants?, (\d+) trials?",
        captured.err,
    )
    assert m, captured.err
    analysed, total, kept, everybody, n_people, n_trials = map(int, m.groups())
    assert (total, everybody, kept, n_people) == (len(rows), 4, 3, 1)
    # every trial is analysed or excluded with a reason: 4 training, 2 failed, P03's 4 others
    assert (analysed, n_trials) == (18, 10) and analysed + n_trials == total
    doc = run_json(capsys, study)
    assert len(doc["excluded_trials"]) == n_trials and doc["n_trials_analysed"] == analysed
    out = captured.out
    assert "P03: no usable trial of condition CommPlan (status failed)" in out
    for e in doc["excluded_trials"]:  # each excluded trial listed, with its reason
        assert f"{e['participant']} #{e['position']}" in out
    assert re.search(r"training \(4\): P01 #1 CommPlan, P02 #1 CommPlan", out)


def censored_study(tmp_path):
    """P03's two CommPlan trials reach max_steps (the runner finished, the task did not)."""
    rows = study_rows(4)
    for r in rows:
        if r["participant"] == "P03" and r["condition"] == "CommPlan" and not r["training"]:
            r["summary_json"] = json.dumps(summary(-330.0, 99.0, comm=5, completed=False))
    return write_study(tmp_path / "S", rows)


def test_max_steps_trials_are_reported_beside_table1(tmp_path, capsys):
    study = censored_study(tmp_path)
    doc = run_json(capsys, study)
    assert doc["n_participants"] == 3
    assert [c["participant"] for c in doc["censored"]["trials"]] == ["P03", "P03"]
    assert doc["censored"]["kept"] is False
    assert main(["analyze", str(study)]) == 0
    out = capsys.readouterr().out
    table1_end = out.index("CommPlan", out.index("Table 1"))
    note = out[table1_end : out.index("\n\n", table1_end)]
    assert "2 trials reached max_steps" in note and "excluded" in note
    md = (study / "results" / "table1.md").read_text()
    assert "2 trials reached max_steps" in md


def test_keep_censored_keeps_max_steps_trials(tmp_path, capsys):
    study = censored_study(tmp_path)
    doc = run_json(capsys, study, "--keep-censored")
    assert doc["n_participants"] == 4 and doc["censored"]["kept"] is True
    commplan = doc["measures"]["task_time_s"]["summary"]["CommPlan"]
    assert commplan["n"] == 4
    assert main(["analyze", str(study), "--keep-censored"]) == 0
    out = capsys.readouterr().out
    assert "2 trials reached max_steps" in out and "censored" in out


def test_results_files_have_the_umask_mode(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=4)
    old = os.umask(0o022)
    try:
        assert main(["analyze", str(csv), "--out", str(tmp_path / "o")]) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "o").iterdir()}
    assert modes and set(modes.values()) == {0o644}, modes


def test_two_csvs_in_one_folder_keep_their_own_results(tmp_path, capsys):
    a = paper_like_csv(tmp_path / "a.csv", n=5, seed=1)
    b = paper_like_csv(tmp_path / "b.csv", n=6, seed=2)
    for csv in (a, b):
        assert main(["analyze", str(csv)]) == 0
    capsys.readouterr()
    docs = [json.loads((tmp_path / f"results-{s}" / "stats.json").read_text()) for s in "ab"]
    assert [d["n_participants"] for d in docs] == [5, 6]


def test_statistics_tables_in_markdown_latex_csv_and_apa(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    out = tmp_path / "o"
    doc = run_json(capsys, csv, "--out", out)
    stats = pd.read_csv(out / "statistics.csv")
    # one row per test: a Friedman and three Wilcoxon tests per measure
    assert len(stats) == 2 * 4
    assert {
        "measure",
        "test",
        "n",
        "statistic",
        "df",
        "z",
        "p",
        "p_holm",
        "method",
        "effect",
        "effect_size",
        "ci_low",
        "ci_high",
    } <= set(stats.columns)
    f = stats[(stats["measure"] == "shared_reward") & (stats["test"] == "Friedman")].iloc[0]
    assert f["p"] == doc["measures"]["shared_reward"]["friedman"]["p"]

    apa = (out / "apa.txt").read_text().splitlines()
    friedman = [s for s in apa if "χ²" in s]
    assert len(friedman) == 2
    for sentence, m in zip(friedman, ("shared_reward", "task_time_s")):
        fr = doc["measures"][m]["friedman"]
        p = f"{fr['p']:.3f}".lstrip("0")
        assert f"χ²(2) = {fr['chi2']:.2f}, p = {p}, W = {fr['kendall_w']:.2f}" in sentence
    wilcoxon = r"V = \d+(\.\d)?, z = -?\d\.\d\d, p [=<] \.\d{3}"
    assert len([s for s in apa if re.search(wilcoxon, s)]) == 6

    tex = (out / "statistics.tex").read_text()
    assert r"\toprule" in tex and r"\midrule" in tex and r"\bottomrule" in tex
    assert r"\hline" not in tex and r"$\chi^2(2) = " in tex
    md = (out / "statistics.md").read_text()
    assert "## Shared Reward (N = 8)" in md
    assert "median" in md and "IQR" in md


def test_descriptives_have_median_and_iqr(tmp_path, capsys, monkeypatch):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    doc = run_json(capsys, csv)
    df = pd.read_csv(csv)
    means = df.groupby(["participant", "condition"])["task_time_s"].mean().unstack()
    s = doc["measures"]["task_time_s"]["summary"]["Hand-crafted"]
    # R's quantile(type = 7), numpy's default
    assert (s["q1"], s["q3"]) == pytest.approx(
        tuple(np.percentile(means["Hand-crafted"], [25, 75]))
    )
    printed = analyze_text(capsys, monkeypatch, csv)
    assert "median" in printed and "IQR" in printed
    assert f"{s['q1']:.1f}" in printed and f"{s['q3']:.1f}" in printed


def test_effect_sizes_have_bootstrap_cis_seeded(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=10)
    first = run_json(capsys, csv)
    again = run_json(capsys, csv)
    other = run_json(capsys, csv, "--seed", "1")
    m = first["measures"]["shared_reward"]
    assert set(m["friedman"]["kendall_w_ci"]) == {"low", "high"}
    for pair in m["pairwise"]:
        for key in ("r_ci", "rbc_ci"):
            lo, hi = pair[key]["low"], pair[key]["high"]
            assert lo <= hi
        assert -1 <= pair["rbc_ci"]["low"] <= pair["rbc_ci"]["high"] <= 1
    assert first["measures"] == again["measures"]  # seeded
    assert first["measures"] != other["measures"]
    assert first["bootstrap"]["method"].startswith("percentile bootstrap over participants")


def test_printed_table_has_z_and_r_ties_warning(tmp_path, capsys, monkeypatch):
    # every participant the same shared reward in two conditions: ties (and zeros) as in R
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    df = pd.read_csv(csv)
    df["shared_reward"] = df["shared_reward"].round(-2)
    df.to_csv(csv, index=False)
    doc = run_json(capsys, csv)
    warned = [p for p in doc["measures"]["shared_reward"]["pairwise"] if p["warnings"]]
    assert warned
    printed = analyze_text(capsys, monkeypatch, csv)
    assert "cannot compute exact p-value with ties" in printed
    header = next(line for line in printed.splitlines() if line.startswith("test  "))
    assert header.split()[:4] == ["test", "n", "statistic", "z"]


def test_table1_latex_uses_booktabs_and_math_mode(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    assert main(["analyze", str(csv), "--out", str(tmp_path / "o")]) == 0
    capsys.readouterr()
    tex = (tmp_path / "o" / "table1.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"\hline" not in tex
    assert "$N = 8$" in tex and "N = 8" not in tex.replace("$N = 8$", "")


def test_figure_titles_and_units(tmp_path, capsys, fake_log):
    from analysis import figures, report
    from commplan_study.runner import tables as study_tables

    study = logged_study(tmp_path / "S", fake_log, 4)
    t = study_tables.load(study, fluency=True)
    analysis = report.analyze(t, ["task_time_s", "human_idle"], order_check=False)
    title = figures.paired_figure(analysis, "task_time_s").axes[0].get_title()
    assert "χ²(2) = " in title and "chi2" not in title
    ax = figures.paired_figure(analysis, "human_idle").axes[0]
    assert "% of task time" in ax.get_ylabel()
    assert ax.yaxis.get_major_formatter()(0.5, 0).rstrip("0").startswith("50")


def test_no_max_steps_trial_is_said_for_a_study(tmp_path, capsys):
    study, _ = mixed_study(tmp_path)
    assert main(["analyze", str(study)]) == 0
    out = capsys.readouterr().out
    assert "No trial reached max_steps." in out[: out.index("\n\n")]  # beside Table 1


def test_negative_seed_is_one_line_exit_2(tmp_path, capsys):
    csv = paper_like_csv(tmp_path / "study.csv", n=3)
    with pytest.raises(SystemExit) as exit_:
        main(["analyze", str(csv), "--seed", "-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and "--seed: expected an integer >= 0, got -1" in err[-1]
    assert not (tmp_path / "results-study").exists()


def test_figure_rings_means_that_include_a_censored_trial(tmp_path):
    from analysis import figures, report
    from commplan_study.runner import tables as study_tables

    analysis = report.analyze(
        study_tables.load(censored_study(tmp_path), keep_censored=True),
        ["task_time_s"],
        order_check=False,
    )
    fig = figures.paired_figure(analysis, "task_time_s")
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == [
        "includes a trial stopped at max_steps",
        "mean ± SE (Table 1)",
    ]
    (rings,) = [c for c in fig.axes[0].collections if c.get_label().startswith("includes")]
    # P03's CommPlan mean (both its trials censored at 99 s) is the ringed point
    assert rings.get_offsets().tolist() == [[2 + np.linspace(-0.08, 0.08, 4)[2], 99.0]]


def test_figure_shows_table1s_mean_and_se_and_which_way_is_better(tmp_path):
    """Table 1 is mean ± SE of per-participant means: each condition's figure has that marker
    (a diamond with its bar, computed here from the per-participant means), says what the box
    is, and says which way is better."""
    from analysis import figures, report
    from analysis.trials import from_csv

    csv = paper_like_csv(tmp_path / "study.csv", n=8)
    t = from_csv(csv)
    analysis = report.analyze(t, ["shared_reward", "task_time_s"], order_check=False)
    for measure, better in (
        ("shared_reward", "higher is better"),
        ("task_time_s", "lower is better"),
    ):
        ax = figures.paired_figure(analysis, measure).axes[0]
        assert better in ax.get_ylabel() and "median and quartiles" in ax.get_title()
        means = analysis.measures[measure].means.groupby("condition")[measure]
        [marker] = [c for c in ax.containers if c.get_label() == "mean ± SE (Table 1)"]
        y = marker.lines[0].get_ydata()
        expected = [means.get_group(c).mean() for c in analysis.conditions]
        se = [means.get_group(c).std(ddof=1) / np.sqrt(8) for c in analysis.conditions]
        np.testing.assert_allclose(y, expected)
        top = marker.lines[2][0].get_segments()  # the error bars: [(x, m - se), (x, m + se)]
        np.testing.assert_allclose([s[1][1] - s[0][1] for s in top], 2 * np.array(se))
        [legend] = ax.figure.legends
        assert "mean ± SE (Table 1)" in [x.get_text() for x in legend.get_texts()]
