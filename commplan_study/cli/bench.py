"""`bench planner|study|solver`: the benchmarks that print figures (commplan_study.benchmarks;
`bench solver`: our DESPOT and the C++ reference side by side on Tag and RockSample(7,8), K 500,
D 90, gamma 0.95, --time-budget per move: discounted return +- SE of each and the ratios of
trials/s, node expansions/s and reward, planner.problems.bench.side_by_side)."""

from __future__ import annotations

import importlib.util
import json
import sys

from commplan_study.arguments import add_count
from commplan_study.cli.args import add_workers, nonneg_int, positive_int
from commplan_study.design import BUILTIN
from commplan_study.errors import BadInput, require_extra


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def add_parser(sub) -> None:
    bench = sub.add_parser(
        "bench",
        help="benchmarks of the planner, the study runner or the solver",
        description="`bench planner`, `bench study` or `bench solver`; each "
        "has its own --help with its own flags.",
    )
    which = bench.add_subparsers(
        dest="what",
        required=True,
        metavar="planner|study|solver",
        parser_class=type(bench),
        help="which benchmark to run",
    )

    p = which.add_parser(
        "planner", help="decision latency and each policy's shared reward, against simulated people"
    )
    add_count(
        p,
        "--people",
        old="--trials",
        type=positive_int,
        default=6,
        help="simulated people of the quality figures, each one trial of every policy, "
        "paired (default 6)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=0.3,
        help="seconds per decision for the latency run and pomdp_py (default 0.3)",
    )
    add_count(
        p,
        "--despot-trials",
        old="--effort",
        type=positive_int,
        default=None,
        help="DESPOT trials per decision of the quality run, its search effort (default: "
        "the planner's)",
    )
    p.add_argument(
        "--latency-steps",
        type=nonneg_int,
        default=None,
        help="cap the latency trial at this many steps (default: the whole trial)",
    )
    p.add_argument(
        "--scenarios",
        type=positive_int,
        default=None,
        help="DESPOT scenarios K (default: the planner's)",
    )
    add_workers(p, "the quality run's trials")
    p.add_argument("--skip-latency", action="store_true", help="no latency run")
    add_count(
        p,
        "--pomdp-py-people",
        old="--pomdp-py-trials",
        type=nonneg_int,
        default=None,
        help="simulated people of the pomdp_py side-by-side, paired (default 3 when the "
        "`bench` extra is installed, else skipped; 0 skips it)",
    )
    p.add_argument(
        "--protocol",
        default=None,
        help=f"whose task, communication and population: a file or a built-in name "
        f"({', '.join(BUILTIN)}; default hri2020)",
    )
    _seed_json(p)

    p = which.add_parser(
        "study", help="the study runner's throughput and overhead, with 1 and 2 workers"
    )
    p.add_argument(
        "--protocol",
        default=None,
        help=f"the protocol it runs: a file or a built-in name "
        f"({', '.join(BUILTIN)}; default quick)",
    )
    _seed_json(p, seed=False)

    p = which.add_parser(
        "solver", help="our DESPOT beside the C++ reference on Tag and RockSample(7,8)"
    )
    p.add_argument("--time-budget", type=float, default=0.3, help="seconds per move (default 0.3)")
    p.add_argument("--runs-tag", type=nonneg_int, default=120, help="runs of Tag (default 120)")
    p.add_argument(
        "--runs-rocksample",
        type=nonneg_int,
        default=50,
        help="runs of RockSample(7,8) (default 50)",
    )
    p.add_argument(
        "--reference",
        default=None,
        help="the run script of a local build of the C++ reference DESPOT "
        "(AdaCompNUS/despot; default: $COMMPLAN_DESPOT_REF)",
    )
    _seed_json(p)


def _seed_json(p, seed: bool = True) -> None:
    if seed:
        p.add_argument(
            "--seed",
            type=nonneg_int,
            default=0,
            help="seed of the benchmark's participants and trials (default 0)",
        )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run)


def _print_planner(r: dict) -> None:
    lat = r.get(
        "latency_s", {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    )
    print(
        f"decision latency (search + belief update, budget {r['time_budget_s']} s, "
        f"{lat['n']} decisions): p50 {lat['p50']:.3f} s  p99 {lat['p99']:.3f} s  "
        f"max {lat['max']:.3f} s"
    )
    if "latency_trial" in r:
        e = r["latency_trial"]["effort_per_decision"]
        print(
            f"search effort per decision: p50 {e['p50']:.0f} trials, max {e['max']:.0f} "
            f"(the calibration of the effort budget; simulated studies use "
            f"{r['quality_settings']['budget']['trials']} trials per decision)"
        )
    print(
        f"model: {r['steps_per_s']:,.0f} simulated POMDP steps/s "
        f"({r['step_call_us']:.0f} us per batched call of 100)"
    )
    print(f"paired trials with planner settings {r['quality_settings']}:")
    print(
        f"  {'policy':<13} {'n':>3} {'shared reward':>15} {'SE':>6} {'messages':>9}"
        f"  (command / inform / ask)"
    )
    for name, p in r["policies"].items():
        b = p["mean_robot_comm_by_type"]
        print(
            f"  {name:<13} {p['n']:>3} {p['mean_shared_reward']:>15.1f} {p['se']:>6.1f} "
            f"{p['mean_robot_comm']:>9.1f}  ({b['command']:.1f} / {b['inform']:.1f} / {b['ask']:.1f})"
        )
    for k, g in r["paired_differences"].items():
        print(f"  {k}: {g['mean']:+.1f} ± {g['se']:.1f}")
    p = r["her_own_pace"]
    print(
        f"  her own pace (robot parked at home): {p['mean_steps']:.1f} steps; Silent takes "
        f"{p['silent_minus_pace_steps']:+.1f} ± {p['se']:.1f} more, and is within 2 steps of it "
        f"in {p['silent_within_2_steps']} of {r['policies']['Silent']['n']} trials: the most "
        f"any robot could save"
    )
    if r["pomdp_py"] is None:
        print("pomdp_py: skipped, or not installed (pip install 'commplan-study[bench]')")
    else:
        q = r["pomdp_py"]
        print(
            f"pomdp_py POMCP: mean shared reward {q['mean_shared_reward']:.1f} "
            f"(ours {q['ours_mean_shared_reward']:.1f}); simulations/s {q['sims_per_s']:,.0f} "
            f"(ours {q['ours_sims_per_s']:,.0f}); ratios reward {q['reward_ratio']:.2f}, "
            f"speed {q['speed_ratio']:.1f}x"
        )


def _solver(args) -> dict:
    from planner.problems.bench import find_reference, side_by_side

    if args.time_budget <= 0:
        raise BadInput(f"--time-budget: expected seconds > 0, got {args.time_budget}")
    ref = find_reference(args.reference)
    if args.reference and ref is None:
        raise BadInput(f"--reference: no such file {args.reference}")
    if ref is None:
        _log(
            "bench solver: no C++ reference given (--reference or $COMMPLAN_DESPOT_REF): "
            "running ours only"
        )
    runs = {p: n for p, n in (("tag", args.runs_tag), ("rocksample", args.runs_rocksample)) if n}
    return side_by_side(runs, time_s=args.time_budget, seed=args.seed, reference=ref, log=_log)


def _print_solver(r: dict) -> None:
    print(
        f"DESPOT at {r['time_s']} s of CPU per move (the reference's budget), "
        f"K {r['n_scenarios']}, D {r['depth']}, gamma {r['discount']}; "
        f"reference: {r['reference'] or 'not found (ours only)'}"
    )
    print("  (speeds are per CPU second of search; `max` is the longest move in CPU s)")
    for problem, e in r["problems"].items():
        o, ref = e["ours"], e["reference"]
        print(f"{problem}:")
        print(
            f"  ours       {o['mean']:8.2f} ± {o['se']:.2f} over {o['runs']} runs; "
            f"{o['mean_trials_per_move']:.0f} trials/move, {o['trials_per_s']:,.0f} trials/s, "
            f"{o['expansions_per_s']:,.0f} expansions/s, max {o['max_move_s']:.3f} s"
        )
        if ref is None:
            continue
        print(
            f"  reference  {ref['mean']:8.2f} ± {ref['se']:.2f}; "
            f"{ref['mean_trials_per_move']:.0f} trials/move, {ref['trials_per_s']:,.0f} trials/s, "
            f"{ref['expansions_per_s']:,.0f} expansions/s, max {ref['max_move_s']:.3f} s"
        )
        q, d = e["ratios"], e["reward_difference"]
        print(
            f"  ratios ours/reference: trials/s {q['trials_per_s']:.2f}, expansions/s "
            f"{q['expansions_per_s']:.2f}, reward {q['reward']:.2f}; ours - reference "
            f"{d['ours_minus_reference']:+.2f} (combined SE {d['combined_se']:.2f})"
        )


def run(args) -> int:
    from commplan_study.benchmarks.study import bench_study  # imported when the command runs
    from commplan_study.design.protocol import load_protocol

    if args.what == "solver":
        result = _solver(args)
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_solver(result)
        return 0
    if args.what == "study":
        result = bench_study(args.protocol or "quick", workers_list=(1, 2), json=args.json)
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        return 0
    pomdp_py_trials = args.pomdp_py_people
    if pomdp_py_trials:  # asked for: the extra must be there, checked before the long run
        require_extra("pomdp_py", "bench", "--pomdp-py-people")
    elif pomdp_py_trials is None:
        pomdp_py_trials = 3 if importlib.util.find_spec("pomdp_py") else 0
        if not pomdp_py_trials:
            _log("pomdp_py side-by-side skipped (pip install 'commplan-study[bench]' to run it)")
    protocol = load_protocol(args.protocol or "hri2020")
    result = protocol.domain.bench_planner(  # the protocol's domain's robots (Domain.bench_planner)
        protocol,
        trials=args.people,
        time_budget=args.time_budget,
        effort=args.despot_trials,
        seed=args.seed,
        latency_steps=args.latency_steps,
        scenarios=args.scenarios,
        workers=args.workers,
        skip_latency=args.skip_latency,
        pomdp_py_trials=pomdp_py_trials,
    )
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_planner(result)
    return 0
