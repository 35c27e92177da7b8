"""`commplan-study export STUDY --psych-ds DIR | --format csv|parquet [--out DIR]`: a study
directory as an open dataset, or as its tidy per-trial and per-step tables."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from commplan_study.errors import BadInput


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="a study as a Psych-DS dataset, or its tidy trial and step tables",
        description="--psych-ds DIR writes a Psych-DS dataset of a study directory: "
        "dataset_description.json (schema.org JSON-LD, variableMeasured listing "
        "every column written) and data/ with keyword-named CSVs: the trials (one "
        "row per planned trial, its summary), and, with people, the questionnaires "
        "and the demographic form. --format csv|parquet writes trials.FMT (one row "
        "per planned trial) and steps.FMT (one row per step of every completed "
        "trial, the log's fields with dotted names: docs/log-schema.md) after "
        "checking every log as `verify` does; parquet needs the 'parquet' extra "
        "(pyarrow).",
    )
    p.add_argument("study", metavar="STUDY", help="a study directory (study.sqlite + logs)")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--psych-ds",
        metavar="DIR",
        dest="psych_ds",
        help="the dataset's directory (created; files in it are replaced)",
    )
    what.add_argument(
        "--format",
        choices=["csv", "parquet"],
        help="the tidy tables trials and steps in this format",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="with --format: where they go (default STUDY/export; files replaced)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from commplan_study.files import write_all
    from commplan_study.runner.manifest import MANIFEST
    from commplan_study.runner.psychds import export

    study = Path(args.study)
    if not (study / MANIFEST).is_file():
        raise BadInput(
            f"{study}: no {MANIFEST} (expected a study directory made by `run` or `session`)"
        )
    if args.format:
        from commplan_study.runner.export import export_tables

        out = Path(args.out) if args.out else study / "export"
        files = export_tables(study, args.format)
        try:
            write_all(out, files)
        except OSError as exc:
            raise BadInput(f"{out}: cannot write the tables ({exc.strerror or exc})") from None
        print(f"wrote {', '.join(files)} to {out}", file=sys.stderr)
        return 0
    if args.out:
        raise BadInput("--out goes with --format; --psych-ds names its own directory")
    out = Path(args.psych_ds)
    files = export(study, out)
    data = {k[len("data/") :]: v for k, v in files.items() if k.startswith("data/")}
    try:
        write_all(out / "data", data)
        write_all(out, {k: v for k, v in files.items() if "/" not in k})
    except OSError as exc:
        raise BadInput(f"{out}: cannot write the dataset ({exc.strerror or exc})") from None
    print(f"wrote {', '.join(files)} to {out}", file=sys.stderr)
    return 0
