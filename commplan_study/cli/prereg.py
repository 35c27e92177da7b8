"""`commplan-study prereg PROTOCOL`: the preregistration of a study, before anyone is run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from commplan_study.cli.args import protocol_help
from commplan_study.errors import BadInput, read_input


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "prereg",
        help="a preregistration (Markdown, the OSF template's headings) of a protocol",
        description="Writes the preregistration of the study a protocol defines: hypotheses "
        "(the paper's H1 and H2), design, counterbalancing, planned N and, from a "
        "`power --json` result, the power of each test at N, measures, tests, "
        "alpha and exclusion rules, under the OSF Preregistration template's "
        "headings. Its last line is a block that `analyze STUDY --prereg FILE` "
        "reads to report the deviations from it.",
    )
    p.add_argument(
        "protocol",
        metavar="PROTOCOL",
        help=protocol_help(),
    )
    p.add_argument(
        "--power",
        metavar="POWER.json",
        help="the JSON of `commplan-study power STUDY --json` (the sample size rationale)",
    )
    p.add_argument(
        "--out", metavar="FILE.md", help="write the preregistration here (default: stdout)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from commplan_study.design.prereg import render
    from commplan_study.design.protocol import load_protocol
    from commplan_study.files import check_output_file, write_text

    protocol = load_protocol(args.protocol)
    power = None
    if args.power:
        raw = read_input(args.power, "the JSON of `commplan-study power --json`")
        try:
            power = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise BadInput(
                f"{args.power}: not JSON (expected the output of `commplan-study power --json`)"
            ) from None
        if (
            not isinstance(power, dict)
            or not isinstance(power.get("power"), list)
            or not all(
                isinstance(r, dict) and "n" in r and isinstance(r.get("tests"), list)
                for r in power["power"]
            )
        ):
            raise BadInput(
                f"{args.power}: field 'power': expected a list of {{n, tests}} "
                "(the output of `commplan-study power --json`)"
            )
    text = render(protocol, power)
    if args.out:
        out = Path(args.out)
        check_output_file(out, ".md", field="out")
        write_text(out, text)
        print(f"wrote {out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0
