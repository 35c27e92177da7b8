"""`commplan-study analyze STUDY|CSV`: statistics, Table 1 and figures of a within-subject study."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from commplan_study.cli.args import nonneg_int
from commplan_study.errors import BadInput


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="statistics, tables and figures of a study or a tidy CSV",
        description="Friedman and pairwise Wilcoxon signed-rank tests (R's conventions, Holm) "
        "with effect sizes and bootstrap intervals, the paper's Table 1 (mean ± SE "
        "per condition) and paired figures. Writes table1.md/.tex/.csv, "
        "statistics.md/.tex/.csv, descriptives.csv, apa.txt, stats.json and "
        "MEASURE.png/.pdf under STUDY/results/ (a CSV: results-NAME/ beside it) or "
        "--out.",
    )
    p.add_argument(
        "source",
        metavar="STUDY|CSV",
        help="a study directory (study.sqlite + logs) or a tidy CSV (participant, "
        "condition, optional repetition, numeric measures)",
    )
    p.add_argument("--out", metavar="DIR", help="output directory")
    p.add_argument("--json", action="store_true", help="print the Analysis JSON alone on stdout")
    p.add_argument(
        "--measure",
        metavar="NAME",
        nargs="+",
        action="extend",
        help="measures to test (default: shared_reward task_time_s)",
    )
    p.add_argument(
        "--fluency",
        action="store_true",
        help="also test Hoffman's fluency measures (human_idle, robot_idle, "
        "concurrent_activity, functional_delay), read from every log's steps "
        "(cached); implied for the ones named by --measure",
    )
    p.add_argument(
        "--keep-censored",
        action="store_true",
        help="keep trials that reached max_steps as censored results (task time at "
        "the limit) instead of excluding them; they are counted either way",
    )
    p.add_argument(
        "--seed",
        type=nonneg_int,
        default=0,
        help="seed of the bootstrap intervals of the effect sizes (default: 0)",
    )
    p.add_argument(
        "--no-order-check",
        dest="order_check",
        action="store_false",
        help="skip the order check (the mixed model of the position in the session)",
    )
    p.add_argument(
        "--model",
        choices=["lmm", "glmm", "clmm"],
        nargs="+",
        action="extend",
        help="also fit mixed models on every analysable trial (a random intercept per "
        "participant): lmm = the linear mixed model (REML; condition, repetition and "
        "position fixed) of each tested measure, t tests of the protocol's hypotheses "
        "([hypotheses]; by default H1 CommPlan - Silent and H2 CommPlan - Hand-crafted) "
        "with --ddf degrees of freedom, TOST at the "
        "protocol's [analysis] equivalence_margin, model-based means (lmm.md/.tex/"
        ".csv/.json); glmm = a Poisson mixed model of each count (messages, "
        "collisions; counts_glmm.md/.csv); clmm = a cumulative link mixed model of "
        "each questionnaire item and scale (questionnaire_clmm.md/.csv)",
    )
    p.add_argument(
        "--ddf",
        choices=["Satterthwaite", "Kenward-Roger"],
        default="Satterthwaite",
        help="degrees of freedom of the lmm's t tests (default: Satterthwaite)",
    )
    p.add_argument(
        "--prereg",
        metavar="PREREG.md",
        help="the study's preregistration (`commplan-study prereg`): deviations.md "
        "then also lists the settings that differ from it and the planned N "
        "(a study directory always gets deviations.md: exclusions, reruns, "
        "aborted trials)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from analysis import mixed_tables, model_tables, tables, text
    from analysis.report import analyze, measures_to_test
    from analysis.trials import FLUENCY_FIELDS
    from commplan_study.runner.tables import (
        STOP_STEPS,
        load,
        questionnaire,
        result_files,
        study_hypotheses,
    )
    from commplan_study.files import write_all

    source = Path(args.source)
    if args.prereg:  # checked before any work: a wrong file fails at once
        from commplan_study.runner.deviations import load_prereg

        if not source.is_dir():
            raise BadInput(
                f"{source}: --prereg needs a study directory (the deviations are of "
                "its manifest and protocol), not a CSV"
            )
        load_prereg(args.prereg)
    fluency = args.fluency or any(m in FLUENCY_FIELDS for m in (args.measure or []))
    if not source.exists():  # the error is the one line said, no "reading" before it
        raise BadInput(f"{source}: no such study directory or CSV file")
    checks = _check_study(source) if source.is_dir() else []
    print(
        f"reading {source}" + (" (with fluency from the steps)" if fluency else ""), file=sys.stderr
    )
    for warning in checks:  # said before the analysis, which may refuse what is left
        print(f"warning: {warning}", file=sys.stderr)
    trials = load(source, fluency=fluency, keep_censored=args.keep_censored)
    if source.is_dir() and "glmm" in (args.model or []) and STOP_STEPS not in trials.table:
        print(
            f"warning: glmm: stop steps are not modelled: {source} has no count of them for "
            "every analysed trial (trials completed before the runner recorded stop_steps)",
            file=sys.stderr,
        )
    measures = measures_to_test(trials, args.measure, args.fluency)
    hypotheses = study_hypotheses(source)  # the protocol's, which its prereg states too
    result = analyze(
        trials,
        measures,
        order_check=args.order_check,
        seed=args.seed,
        model=args.model,
        ddf=args.ddf,
        margins=_margins(source),
        hypotheses=hypotheses,
    )
    if source.is_dir():  # a study's questionnaires, if its participants answered any
        result.questionnaire = questionnaire(source, result.conditions)
        if result.questionnaire is not None and "clmm" in (args.model or []):
            from analysis.questionnaire import add_clmm

            add_clmm(result.questionnaire, result.conditions, hypotheses=hypotheses)
    if result.questionnaire is None and "clmm" in (args.model or []):
        # asked for, nothing to fit: said once, here (not a caveat of Table 1's numbers)
        print(f"warning: {_no_answers(source)}", file=sys.stderr)
    print(text.accounting(result), file=sys.stderr)
    for warning in result.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    result.warnings[:0] = checks  # the study's own state first: it qualifies everything after

    out = Path(args.out) if args.out else tables.results_dir(source)
    # everything rendered first, written after: an error leaves no half-written result set
    files = result_files(result, source if source.is_dir() else None, args.prereg)
    try:
        write_all(out, files)
    except OSError as exc:
        raise BadInput(f"{out}: cannot write results ({exc.strerror or exc})") from None

    if args.json:
        sys.stdout.write(json.dumps(result.to_json(), allow_nan=False) + "\n")
    else:
        width = shutil.get_terminal_size().columns
        sys.stdout.write(text.report(result, width))
        for res in mixed_tables.fitted(result).values():  # --model lmm
            lines = [f"{text.label(res.measure)}. " + mixed_tables.report_lines(res)[0]]
            lines += mixed_tables.report_lines(res)[1:]
            sys.stdout.write("".join(w + "\n" for line in lines for w in text.wrap(line, width)))
        lines = model_tables.report_lines(result)  # --model glmm, clmm
        sys.stdout.write("".join(w + "\n" for line in lines for w in text.wrap(line, width)))
    # wrapped as the report is: at COLUMNS=80 the list of files was one 250-character line
    said = f"wrote {len(files)} files to {out}: {', '.join(files)}"
    print("\n".join(text.wrap(said, shutil.get_terminal_size().columns)), file=sys.stderr)
    return 0


def _no_answers(source: Path) -> str:
    """Why `--model clmm` fits nothing: no questionnaire answers (none are ever invented)."""
    need = "the ordinal models need a study with people"
    if not source.is_dir():
        return f"clmm: a CSV holds no questionnaire answers ({source}); {need}"
    from commplan_study.runner.manifest import MANIFEST, read_answers

    if any(r["form"] == "questionnaire" for r in read_answers(source / MANIFEST)):
        return (
            f"clmm: every questionnaire answer in {source} is of a participant the protocol's "
            "[exclusions] leave out; no ordinal model fitted"
        )
    return f"clmm: no questionnaire answers in {source} (simulated people answer none); {need}"


def _margins(source: Path) -> dict[str, float]:
    """The equivalence margins of a study's protocol (`[analysis] equivalence_margin`); none
    for a CSV or a study whose protocol states none."""
    if not (source / "protocol.toml").is_file():
        return {}
    from commplan_study.design.protocol import load_protocol

    return dict(load_protocol(source / "protocol.toml").settings.analysis.equivalence_margin)


def _check_study(study: Path) -> list[str]:
    """`verify` and `status` of a study before it is analysed, as warnings: each bad log named
    (its trial is still analysed from the summary the manifest recorded at completion, which
    the log then matched, but the log no longer backs it), and an incomplete study with the
    command that resumes it."""
    from commplan_study.runner.integrity import not_done_text, status, verify

    v = verify(study)
    warnings = [
        f"log {p.line()}; its trial is analysed from the manifest's summary, which no "
        "log backs now (`commplan-study verify`)"
        for p in v["bad"]
    ]
    if v["unverified"]:
        warnings.append(
            f"{len(v['unverified'])} completed log(s) have no sha256 recorded at "
            "completion (an older study): read instead of checked"
        )
    st = status(study)
    if st["not_done"]:
        warnings.append(
            f"incomplete: {not_done_text(st)}; these are interim results, not the "
            f"study's; resume with: {' ; '.join(st['resume'])}"
        )
    return warnings
