"""`commplan-study export STUDY --psych-ds DIR`: a study directory as an open dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from commplan_study.errors import BadInput


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="a study as a Psych-DS dataset",
        description="Writes a Psych-DS dataset of a study directory: dataset_description.json "
                    "(schema.org JSON-LD, variableMeasured listing every column written) and "
                    "data/ with keyword-named CSVs: the trials (one row per planned trial, its "
                    "summary), and, with people, the questionnaires and the demographic form.")
    p.add_argument("study", metavar="STUDY", help="a study directory (study.sqlite + logs)")
    p.add_argument("--psych-ds", metavar="DIR", required=True, dest="psych_ds",
                   help="the dataset's directory (created; files in it are replaced)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from commplan_study.files import write_all
    from commplan_study.runner.manifest import MANIFEST
    from commplan_study.runner.psychds import export

    study = Path(args.study)
    if not (study / MANIFEST).is_file():
        raise BadInput(f"{study}: no {MANIFEST} (expected a study directory made by `run` or "
                       "`session`)")
    out = Path(args.psych_ds)
    files = export(study, out)
    data = {k[len("data/"):]: v for k, v in files.items() if k.startswith("data/")}
    try:
        write_all(out / "data", data)
        write_all(out, {k: v for k, v in files.items() if "/" not in k})
    except OSError as exc:
        raise BadInput(f"{out}: cannot write the dataset ({exc.strerror or exc})") from None
    print(f"wrote {', '.join(files)} to {out}", file=sys.stderr)
    return 0
