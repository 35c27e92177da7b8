"""`departures PROTOCOL`: every way the protocol's simulated person departs from the robot's model
of her, with its value, the range it is swept over, its source and the conditions it can touch."""

from __future__ import annotations

import textwrap

from commplan_study.cli.output import emit
from commplan_study.design import BUILTIN


def add_parser(sub) -> None:
    p = sub.add_parser(
        "departures",
        help="the simulated person's departures from the robot's model: value, range, source",
    )
    p.add_argument("protocol", help=f"a protocol file or a built-in name ({', '.join(BUILTIN)})")
    p.add_argument("--markdown", action="store_true", help="a Markdown table (for a results page)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run)


def _range(r) -> str:
    return "-" if r is None else f"{r[0]:g}-{r[1]:g}"


def markdown(rows: list[dict]) -> list[str]:
    out = [
        "| departure | value | range | touches | source |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| `{r['name']}` | {r['value']} | {_range(r['range'])} | {r['touches']} | "
            f"{r['source']} |"
        )
    return out


def run(args) -> int:
    from commplan_study.design.protocol import load_protocol

    proto = load_protocol(args.protocol)
    rows = proto.domain.departures(proto)
    if args.markdown:
        lines = markdown(rows)
    else:
        lines = [
            f"{proto.study.name}: how the simulated person departs from the robot's model",
            "(touches: talking = only a robot that speaks; all = every condition)",
        ]
        for r in rows:
            lines.append(
                f"  {r['name']:<21} {r['value']:<12} range {_range(r['range']):<10} {r['touches']}"
            )
            lines += textwrap.wrap(
                r["source"], width=80, initial_indent=" " * 4, subsequent_indent=" " * 4
            )
    emit(args, {"protocol": proto.study.name, "departures": rows}, lines)
    return 0
