"""`personalise PROTOCOL`: the probe's recovery of who she is, and the paired comparison of the
paper's robot, the probe-personalised one, the online one (and both), the one told her true
parameters and Silent, on the pilot population: the protocol's domain's (`Domain.personalise_benchmark`; the kitchen's
commplan_study.domains.kitchen.personalise)."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from commplan_study.arguments import add_count
from commplan_study.cli.args import (
    add_update_readme,
    add_workers,
    nonneg_int,
    protocol_help,
    add_sets,
)
from commplan_study.cli.output import emit
from commplan_study.vocabulary import PERSONALISE_ROBOTS as ROBOTS


def robot_list(text: str) -> list[str]:
    names = [r.strip() for r in text.split(",") if r.strip()]
    bad = [r for r in names if r not in ROBOTS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f"{bad[0] if bad else text!r}: expected robots among {', '.join(ROBOTS)}"
        )
    return names


def add_parser(sub) -> None:
    p = sub.add_parser(
        "personalise",
        help="the training-trial probe's estimate of each pilot person (recovery against her "
        "true parameters) and paired trials of Silent, CommPlan, CommPlan-probe, "
        "CommPlan-online, CommPlan-probe+online and Oracle-params",
    )
    p.add_argument(
        "protocol", help=protocol_help("hri2020-personal"), nargs="?", default="hri2020-personal"
    )
    add_count(
        p,
        "--recovery-people",
        old="--recovery",
        type=nonneg_int,
        default=60,
        help="pilot people whose probe estimate is checked against the truth (default 60)",
    )
    p.add_argument(
        "--people",
        type=nonneg_int,
        default=30,
        help="pilot people of the paired comparison, the first of the recovery's (default 30; "
        "0: recovery only)",
    )
    add_sets(
        p,
        "SECTION.FIELD=v",
        "one value of a setting, as sweep's --set (e.g. planner.budget.trials=40, "
        "population.p_c1=0.5); repeat for several",
    )
    p.add_argument(
        "--robots",
        type=robot_list,
        default=None,
        metavar="R1,R2,...",
        help="the robots of the paired comparison (default all: " + ", ".join(ROBOTS) + ")",
    )
    p.add_argument(
        "--own-tables-people",
        type=nonneg_int,
        default=None,
        metavar="N",
        help="run CommPlan-probe and Oracle-params, whose model is hers alone and needs DESPOT "
        "bound tables of its own (a minute or more each), on the first N paired people only "
        "(default: all)",
    )
    add_workers(p)
    p.add_argument(
        "--out",
        default="personalise",
        help="the folder of the probe logs, the figures and the result JSON "
        "(default ./personalise)",
    )
    add_update_readme(
        p,
        "also write the tables and figures into docs/ and into the block 'personalise' "
        "(in README or the docs/ page holding it)",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_personalise_command)


def run_personalise_command(args) -> int:
    import time

    from commplan_study.cli.output import publish, readme_to_update
    from commplan_study.design.protocol import load_protocol, with_overrides
    from commplan_study.errors import BadInput
    from commplan_study.files import write_text

    proto = load_protocol(args.protocol)
    overrides = {}
    for key, values in args.sets:
        if len(values) != 1:
            raise BadInput(f"{key}: expected one value, got {len(values)}", field="set")
        overrides[key] = values[0]
    with_overrides(proto, overrides)  # validated before any trial
    bench = proto.domain.personalise_benchmark()  # a domain without a probe refuses here
    readme = readme_to_update(args, *bench.README_MARKERS)  # before an hour of trials
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise BadInput("exists and is not a folder", field="out", value=out)
    t0 = time.perf_counter()
    result = bench.run_personalise(
        proto,
        recovery_people=args.recovery_people,
        people=args.people,
        overrides=overrides,
        robots=args.robots or ROBOTS,
        own_tables_people=args.own_tables_people,
        workers=args.workers,
        logs=out / "logs",
    )
    result["wall_s"] = time.perf_counter() - t0
    result["command"] = shlex.join(
        [
            "commplan-study",
            "personalise",
            args.protocol,
            "--recovery-people",
            str(args.recovery_people),
            "--people",
            str(args.people),
            *(a for k, v in args.sets for a in ("--set", f"{k}={v[0]}")),
            *(("--robots", ",".join(args.robots)) if args.robots else ()),
            *(
                ("--own-tables-people", str(args.own_tables_people))
                if args.own_tables_people is not None
                else ()
            ),
        ]
    )
    rec_png, cmp_png = out / "personalise-recovery.png", out / "personalise.png"
    bench.figures(result, rec_png, cmp_png if args.people else None)
    result["figures"] = [str(rec_png)] + ([str(cmp_png)] if args.people else [])
    write_text(out / "personalise.json", json.dumps(result, indent=2) + "\n")
    published = None
    if readme is not None:
        docs = {
            "personalise-recovery.png": rec_png.read_bytes(),
            "personalise.json": (json.dumps(result, indent=2) + "\n").encode(),
        }
        if args.people:
            docs["personalise.png"] = cmp_png.read_bytes()
        published = publish(
            readme,
            result,
            *bench.README_MARKERS,
            lambda href: bench.render(
                result, href, href.replace("-recovery", "") if args.people else None
            ),
            "personalise-recovery.png",
            docs,
        )
    lines = [
        f"{result['protocol']}: pilot population seed {result['pilot_seed']}; planner K "
        f"{result['planner']['K']} D {result['planner']['D']}, {result['planner']['trials']} "
        f"DESPOT trials a decision; {result['wall_s'] / 60:.1f} min",
        f"recovery on {args.recovery_people} people (90 % intervals):",
    ]
    for name, c in result["recovery"]["parameters"].items():
        lines.append(
            f"  {name}: coverage {c['coverage']:.2f} ({c['hits']}/{c['n']}; calibrated: "
            f"{c['mc95'][0]:.2f}-{c['mc95'][1]:.2f}), width {c['mean_width']:.2f}, MAE "
            f"{c['mae_posterior']:.3f} (prior {c['mae_prior']:.3f})"
        )
    cmp = result["comparison"]
    if cmp.get("robots"):
        lines.append(f"paired comparison on {cmp['people']} people (shared reward):")
        for r, c in cmp["robots"].items():
            kinds = "/".join(f"{v:.2f}" for v in c["messages_by_type"].values())
            lines.append(
                f"  {r}: {c['mean']:.1f} ± {c['se']:.1f}; {c['messages_per_trial']:.2f} msg "
                f"(command/inform/ask {kinds})"
            )
        for n, c in cmp["contrasts"].items():
            lines.append(f"  {n}: {bench._ci(c)}")
    lines.append(f"figures: {', '.join(result['figures'])}; result: {out / 'personalise.json'}")
    if published is not None:
        lines.append(published)
    emit(args, result, lines)
    return 0
