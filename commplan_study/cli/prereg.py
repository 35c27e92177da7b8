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
        "--out",
        metavar="FILE.md|DIR",
        help="write the preregistration here (default: stdout); with --predict a directory, "
        "the confirmatory run's output folder (default ./confirmation-NAME), which receives "
        "prediction.json and preregistration.md",
    )
    p.add_argument(
        "--predict",
        action="store_true",
        help="freeze the predictions of the confirmatory run (the protocol's [confirmation] "
        "seed) in a prediction record: each hypothesis's sign and interval from the pilot "
        "and the robustness map, with the sha256 of the protocol, the human model and the "
        "package's source tree",
    )
    p.add_argument(
        "--pilot",
        metavar="PILOT.json",
        help="with --predict: the JSON a `sweep` of the protocol wrote (its per-person rewards "
        "at the protocol's own settings; pilot people only)",
    )
    p.add_argument(
        "--map",
        metavar="DIR",
        help="with --predict: a `robustness` output folder of this protocol (its "
        "robustness.json: the share of the assumption space keeping each sign)",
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
    if args.predict:
        return _predict(args, protocol, text)
    if args.pilot or args.map:
        raise BadInput("--pilot and --map go with --predict", field="predict")
    if args.out:
        out = Path(args.out)
        check_output_file(out, ".md", field="out")
        write_text(out, text)
        print(f"wrote {out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _json_file(path: str, what: str) -> tuple[dict, str]:
    from commplan_study.files import sha256_file

    raw = read_input(path, what)
    try:
        doc = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise BadInput(f"{path}: not JSON (expected {what})") from None
    if not isinstance(doc, dict):
        raise BadInput(f"{path}: expected {what}")
    return doc, sha256_file(path)


def _predict(args, protocol, text: str) -> int:
    """`prereg --predict`: the prediction record and the preregistration with its section."""
    from commplan_study.design.prereg import BLOCK
    from commplan_study.files import write_text
    from commplan_study.pipeline import prediction as P

    if not args.pilot:
        raise BadInput("--predict needs the pilot's sweep JSON", field="pilot")
    pilot, pilot_sha = _json_file(args.pilot, "the JSON a `sweep` wrote")
    robustness = map_sha = None
    if args.map:
        path = Path(args.map) / "robustness.json"
        robustness, map_sha = _json_file(str(path), "the robustness.json `robustness` wrote")
    record = P.make_record(protocol, pilot, args.pilot, pilot_sha, robustness, map_sha)
    out = Path(args.out or f"confirmation-{protocol.study.name}")
    if out.suffix:
        raise BadInput("with --predict, expected a directory (the confirmatory run's --out)",
                       field="out", value=out)  # fmt: skip
    path = P.write_record(record, out)
    section = P.render_section(record)
    at = text.find(f"<!-- {BLOCK} ")
    text = text[:at] + section + "\n" + text[at:] if at >= 0 else text + "\n" + section
    write_text(out / "preregistration.md", text)
    print(f"wrote {path} and {out / 'preregistration.md'}", file=sys.stderr)
    for h, e in record["hypotheses"].items():
        lo, hi = e["interval"]
        # a hypothesis named as its contrast is said once
        name = h if h == e["contrast"] else f"{h} ({e['contrast']})"
        print(f"{name}: predicted {e['sign']} [{lo:+.1f}, {hi:+.1f}]")
    print(
        f"protocol {record['protocol_sha256']}\nmodel    {record['model_sha256']}\n"
        f"source   {record['source_sha256']} ({record['source_files']} files)"
    )
    return 0
