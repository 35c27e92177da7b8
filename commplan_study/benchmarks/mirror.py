"""CommPlan in its own model's world, as a standing check.

    python -m commplan_study.benchmarks.mirror hri2020 --people 30 --budgets 30,100,300
    python -m commplan_study.benchmarks.mirror hri2020 --from docs/mirror.json

People sampled from the robot's complete model (`population.preset = "mirror"`,
domains.kitchen.model_sampled) meet Silent and CommPlan on the pilot seed, paired (one seed a person), at
each search budget. CommPlan's actions are a superset of Silent's and it plans for exactly these
people, so it must not lose in expectation. The criterion, stated before the run: at every
budget CommPlan - Silent's paired 95 % t interval does not lie below 0 (its upper end >= 0), and
CommPlan collides no more often than Silent (mean collisions a trial). Exit status 1 when a
budget fails it, naming the budget.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from commplan_study.errors import BadInput, read_json

BUDGET = "planner.budget.trials"


def verdict(result: dict) -> list[dict]:
    """One row per point of a mirror sweep (`sweep --json`, Silent and CommPlan): the budget, the
    paired people, CommPlan - Silent with its CI, each robot's collisions and stop steps a trial,
    and whether the point meets the criterion (module doc)."""
    rows = []
    for p in result["points"]:
        if p["set"].get("population.preset", "mirror") != "mirror":
            continue
        c = p["contrasts"]["CommPlan - Silent"]
        h = p["headroom"]["conditions"]
        ok_ci = c["ci95"][1] >= 0
        ok_coll = h["CommPlan"]["collisions"] <= h["Silent"]["collisions"]
        rows.append(
            {
                "budget": p["set"].get(BUDGET),
                "n": c["n"],
                "CommPlan - Silent": c,
                **{
                    f"{what} {r}": h[r][what]
                    for r in ("Silent", "CommPlan")
                    for what in ("collisions", "safety_stops", "occlusion_stops")
                },
                "messages": p["conditions"]["CommPlan"]["messages_per_trial"],
                "interval_not_below_0": ok_ci,
                "collides_no_more": ok_coll,
                "holds": ok_ci and ok_coll,
            }
        )
    return rows


def markdown(rows: list[dict]) -> list[str]:
    lines = [
        "| DESPOT trials a decision | people | CommPlan - Silent (95 % CI) | collisions a trial "
        "(Silent / CommPlan) | safety-stop steps (Silent / CommPlan) | CommPlan's messages | "
        "criterion |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["CommPlan - Silent"]
        lines.append(
            f"| {r['budget']} | {r['n']} | {c['mean']:+.1f} [{c['ci95'][0]:+.1f}, "
            f"{c['ci95'][1]:+.1f}] | {r['collisions Silent']:.2f} / {r['collisions CommPlan']:.2f} "
            f"| {r['safety_stops Silent']:.1f} / {r['safety_stops CommPlan']:.1f} | "
            f"{r['messages']:.1f} | {'holds' if r['holds'] else 'FAILS'} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m commplan_study.benchmarks.mirror")
    ap.add_argument("protocol", nargs="?", default="hri2020")
    ap.add_argument("--people", type=int, default=30, help="pilot people (default 30)")
    ap.add_argument("--budgets", default="30,100,300", help="DESPOT trials a decision, a,b,c")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--from", dest="source", default=None, help="a mirror sweep's JSON to judge")
    ap.add_argument("--json", action="store_true", help="one JSON document on stdout")
    args = ap.parse_args(argv)
    for flag, v in (("--workers", args.workers), ("--people", args.people)):
        if v < (1 if flag == "--workers" else 2):
            print(
                f"{ap.prog}: {flag} {v}: expected an integer >= {1 if flag == '--workers' else 2}",
                file=sys.stderr,
            )
            return 2
    try:
        if args.source:
            result = read_json(Path(args.source), "a mirror `sweep --json` document", "from")
        else:
            from commplan_study.benchmarks.sweep import run_sweep
            from commplan_study.design.protocol import load_protocol

            try:
                budgets = [int(b) for b in args.budgets.split(",")]
            except ValueError:
                raise BadInput(
                    f"{args.budgets}: expected integers a,b,c", field="budgets"
                ) from None
            result = run_sweep(
                load_protocol(args.protocol),
                [("population.preset", ["mirror"]), (BUDGET, budgets)],
                trials=args.people,
                workers=args.workers,
                conditions=("Silent", "CommPlan"),
            )
        rows = verdict(result)
    except BadInput as exc:
        print(f"{ap.prog}: {exc}", file=sys.stderr)
        return 2
    except (KeyError, TypeError, AttributeError):
        print(
            f"{ap.prog}: {args.source}: expected a mirror `sweep --json` (points with "
            "contrasts and headroom)",
            file=sys.stderr,
        )
        return 2
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
    else:
        print("\n".join(markdown(rows)))
    failed = [str(r["budget"]) for r in rows if not r["holds"]]
    if failed:
        print(f"{ap.prog}: the criterion fails at budget {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
