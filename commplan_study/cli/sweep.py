"""`sweep PROTOCOL --set population.X=a,b,c ...`: CommPlan's advantage across settings, on the
pilot population (commplan_study.benchmarks.sweep)."""

from __future__ import annotations

from pathlib import Path

from commplan_study.cli.args import positive_int, setting_values
from commplan_study.cli.output import emit


def add_parser(sub) -> None:
    p = sub.add_parser("sweep", help="paired trials of Silent, Hand-crafted and CommPlan at each "
                                     "setting of a grid, on the protocol's pilot population")
    p.add_argument("protocol", help="a protocol file or a built-in protocol (hri2020, quick)")
    p.add_argument("--set", dest="sets", action="append", type=setting_values, required=True,
                   metavar="SECTION.FIELD=a,b,c",
                   help="values of a population parameter (a fixed value each), population.preset "
                        "(none, mirror) or a planner setting; repeat for a grid")
    p.add_argument("--trials", type=positive_int, default=None,
                   help="paired trials per point, one per pilot person (default: pilot.participants)")
    p.add_argument("--workers", type=positive_int, default=1, help="processes (default 1)")
    p.add_argument("--figure", default="sweep.png", help="the PNG to write (default sweep.png)")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_sweep_command)


def _ci(c: dict) -> str:
    return f"{c['mean']:+7.1f} [{c['ci95'][0]:+7.1f}, {c['ci95'][1]:+7.1f}]"


def run_sweep_command(args) -> int:
    from commplan_study.benchmarks.sweep import CONDITIONS, figure, run_sweep
    from commplan_study.design.protocol import load_protocol
    from commplan_study.files import check_output_file

    proto = load_protocol(args.protocol)
    out = Path(args.figure)
    check_output_file(out, ".png", field="figure")
    result = run_sweep(proto, args.sets, trials=args.trials, workers=args.workers)
    figure(result, out)
    result["figure"] = str(out)
    lines = [f"{result['protocol']}: pilot population seed {result['pilot_seed']}, "
             f"{result['trials']} paired trials per point; shared reward, paired difference "
             f"[95 % CI]; messages per trial (command/inform/ask)"]
    for p in result["points"]:
        where = ", ".join(f"{k}={v}" for k, v in p["set"].items())
        cs = p["contrasts"]
        lines.append(f"  {where}:  CommPlan - Silent {_ci(cs['CommPlan - Silent'])}   "
                     f"CommPlan - Hand-crafted {_ci(cs['CommPlan - Hand-crafted'])}")
        lines.append("      " + "   ".join(
            f"{c} {p['conditions'][c]['mean']:.1f} ± {p['conditions'][c]['se']:.1f}, "
            f"{p['conditions'][c]['messages_per_trial']:.1f} msg ("
            + "/".join(f"{v:.1f}" for v in p['conditions'][c]['messages_by_type'].values()) + ")"
            for c in CONDITIONS))
    lines.append(f"figure: {out}")
    emit(args, result, lines)
    return 0
