"""`commplan-study analyze STUDY|CSV`: statistics, Table 1 and figures of a within-subject study."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from commplan_study.errors import BadInput


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze", help="statistics, tables and figures of a study or a tidy CSV",
        description="Friedman and pairwise Wilcoxon signed-rank tests (R's conventions, Holm), "
                    "the paper's Table 1 (mean ± SE per condition) and paired figures. Writes "
                    "table1.md, table1.tex, table1.csv, stats.json and MEASURE.png/.pdf under "
                    "STUDY/results/ (a CSV: results/ beside it) or --out.")
    p.add_argument("source", metavar="STUDY|CSV",
                   help="a study directory (study.sqlite + logs) or a tidy CSV (participant, "
                        "condition, optional repetition, numeric measures)")
    p.add_argument("--out", metavar="DIR", help="output directory")
    p.add_argument("--json", action="store_true",
                   help="print the Analysis JSON alone on stdout")
    p.add_argument("--measure", metavar="NAME", nargs="+", action="extend",
                   help="measures to test (default: shared_reward task_time_s)")
    p.add_argument("--fluency", action="store_true",
                   help="read every log's steps for Hoffman's fluency measures (cached); implied "
                        "by --measure human_idle|robot_idle|concurrent_activity|functional_delay")
    p.add_argument("--no-order-check", dest="order_check", action="store_false",
                   help="skip the MixedLM order-effect check")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from analysis import figures, tables
    from commplan_study.files import write_all
    from analysis.report import analyze
    from analysis.trials import FLUENCY_FIELDS, load

    err = Console(stderr=True)
    source = Path(args.source)
    fluency = args.fluency or any(m in FLUENCY_FIELDS for m in (args.measure or []))
    err.print(f"reading {source}" + (" (with fluency from the steps)" if fluency else ""))
    trials = load(source, fluency=fluency)
    err.print(f"{len(trials.table)} trials analysed, {len(trials.excluded)} excluded")
    result = analyze(trials, args.measure, order_check=args.order_check)
    if source.is_dir():
        from analysis.questionnaire import analyze_study

        result.questionnaire = analyze_study(source, result.conditions)
    doc = result.to_json()

    if args.out:
        out = Path(args.out)
    elif source.is_dir():
        out = source / "results"
    else:
        out = source.parent / "results"
    # everything rendered first, written after: an error leaves no half-written result set
    files = {"table1.md": tables.markdown(result).encode(),
             "table1.tex": tables.latex(result).encode(),
             "table1.csv": tables.csv(result).encode(),
             **({"questionnaire_scores.csv": tables.scores_csv(result).encode()}
                if result.questionnaire is not None else {}),
             "stats.json": (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()}
    files.update(figures.render(result))
    try:
        write_all(out, files)
    except OSError as exc:
        raise BadInput(f"{out}: cannot write results ({exc.strerror or exc})") from None

    if args.json:
        sys.stdout.write(json.dumps(doc, allow_nan=False) + "\n")
    else:
        console = Console()
        if not console.is_terminal:  # a pipe or file: do not wrap the tables at 80 columns
            console = Console(width=160)
        for table in tables.rich_tables(result):
            console.print(table)
        if result.excluded:
            console.print("Excluded: " + "; ".join(
                f"{e['participant']}: {e['reason']}" for e in result.excluded))
    err.print(f"wrote {', '.join(files)} to {out}")
    return 0
