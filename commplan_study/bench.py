"""`commplan-study bench planner|study`: benchmarks that print figures.

bench planner
  latency   one full CommPlan trial with the wall-clock budget (default 0.3 s, the paper's step):
            per-decision time of search plus belief update (p50, p99, max), search effort;
  quality   paired simulated trials (same participants, same seeds) of Silent, Hand-crafted,
            CommPlan and the Oracle with the reproducible effort budget: mean shared reward, SE,
            messages per trial; and the simulated steps per second of the planner's model;
  pomdp_py  (if the `bench` extra is installed) pomdp_py's POMCP on the same derived POMDP with the
            same time budget: mean shared reward and simulations per second, as ratios.
bench study
  trials per minute of the study runner with 1 and 2 workers, and its overhead.
bench solver
  our DESPOT and the C++ reference side by side on Tag and RockSample(7,8) (K 500, D 90,
  gamma 0.95, --time-budget per move): discounted return +- SE of each, and the ratios of
  trials/s, node expansions/s and reward (planner.problems.bench.side_by_side).
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

import numpy as np

from commplan_study.errors import BadInput, require_extra
from planner import comm

CONDITIONS = ("Silent", "Hand-crafted", "CommPlan", "Oracle")


def add_parser(sub) -> None:
    from commplan_study.commands import nonneg_int, positive_int

    p = sub.add_parser("bench", help="benchmarks of the planner or the study runner")
    p.add_argument("what", choices=["planner", "study", "solver"])
    p.add_argument("--trials", type=positive_int, default=6,
                   help="paired trials per policy for the quality figures (default 6)")
    p.add_argument("--time-budget", type=float, default=0.3,
                   help="seconds per decision for the latency run and pomdp_py (default 0.3)")
    p.add_argument("--effort", type=positive_int, default=None,
                   help="DESPOT trials per decision for the quality run (default: the planner's)")
    p.add_argument("--latency-steps", type=nonneg_int, default=None,
                   help="cap the latency trial at this many steps (default: the whole trial)")
    p.add_argument("--scenarios", type=positive_int, default=None,
                   help="DESPOT scenarios K (default: the planner's)")
    p.add_argument("--workers", type=positive_int, default=2,
                   help="processes for the quality run (default 2)")
    p.add_argument("--skip-latency", action="store_true", help="no latency run")
    p.add_argument("--pomdp-py-trials", type=nonneg_int, default=None,
                   help="paired trials of the pomdp_py side-by-side (needs the `bench` extra; "
                        "default 3 when it is installed, else skipped; 0 skips it)")
    p.add_argument("--protocol", default="quick", help="protocol for `bench study` (default quick)")
    p.add_argument("--runs-tag", type=nonneg_int, default=120,
                   help="`bench solver`: runs of Tag (default 120)")
    p.add_argument("--runs-rocksample", type=nonneg_int, default=50,
                   help="`bench solver`: runs of RockSample(7,8) (default 50)")
    p.add_argument("--reference", default=None,
                   help="`bench solver`: the C++ reference's run.sh (default: $COMMPLAN_DESPOT_REF, "
                        "else ../shared/tools/despot-ref/run.sh beside the project)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _percentiles(xs) -> dict:
    a = np.asarray(xs, dtype=float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean()), "n": int(a.size)}


class _Timed:
    """Wraps a policy to time each decision as the robot pays for it: act + the belief update
    that follows it (the update for step t happens before the decision of step t + 1)."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self.decision_s, self.effort = [], []
        self._pending = 0.0

    def reset(self, obs, rng):
        self.policy.reset(obs, rng)

    def act(self, obs):
        t0 = time.perf_counter()
        d = self.policy.act(obs)
        self._pending = time.perf_counter() - t0
        self.effort.append(d.stats.get("effort", 0))
        return d

    def update(self, obs):
        t0 = time.perf_counter()
        self.policy.update(obs)
        self.decision_s.append(self._pending + time.perf_counter() - t0)


def _quality_trial(name: str, k: int, seed: int, settings: dict):
    """One paired trial (worker side): policy `name` against participant k, seed seed*1000+k."""
    from commplan_study import models
    from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
    from commplan_study.trial import make_policy, run_trial

    task, cm = models.default_task(), models.default_comm()
    pol = _policy_cache.get(name) or _policy_cache.setdefault(
        name, make_policy(name, task, cm, settings=settings))
    h = SimulatedHuman(task, DEFAULT_POPULATION.participant(seed, k), cm)
    steps = _Steps()
    t0 = time.perf_counter()
    s = run_trial(task, cm, pol, h, seed * 1000 + k, writer=steps)
    wall = time.perf_counter() - t0
    said = [r["robot"]["message"] for r in steps.records if r["robot"]["message"] is not None]
    by_type = {kind: sum(comm.MESSAGE_TYPE[comm.ROBOT_MESSAGES.index(m)] == kind for m in said)
               for kind in comm.MESSAGE_KINDS}
    return s, wall, by_type


_policy_cache: dict = {}


class _Parked:
    """A robot that never leaves home: with it, the trial measures the participant's own pace."""

    name = "parked"

    def reset(self, obs, rng):
        pass

    def update(self, obs):
        pass

    def act(self, obs):
        from planner.policies import Decision

        return Decision(0)


class _Steps:
    """The trial loop's log writer, kept in memory: the step records, nothing written."""

    def __init__(self):
        self.records = []

    def write_step(self, rec, flush=False):
        self.records.append(rec)

    def write_utterance(self, *args):
        pass

    def finish(self, *args):
        pass

    def abort(self):
        pass


def her_own_pace(k: int, seed: int) -> int:
    """Steps participant k (trial seed seed*1000+k) takes to make her four sandwiches with the
    robot parked at home: her own pace, which no robot can beat (it can only get in her way;
    common random numbers give her the same dwell times and choices as in the paired trials)."""
    from commplan_study import models
    from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
    from commplan_study.trial import run_trial

    task, cm = models.default_task(), models.default_comm()
    h = SimulatedHuman(task, DEFAULT_POPULATION.participant(seed, k), cm)
    steps = _Steps()
    run_trial(task, cm, _Parked(), h, seed * 1000 + k, writer=steps)
    done = task.human_progress.max()
    return next((r["step"] + 1 for r in steps.records
                 if task.human_progress[r["next_state"]] == done), len(steps.records))


def bench_planner(*, trials: int, time_budget: float, effort: int | None, seed: int,
                  latency_steps: int | None, scenarios: int | None = None,
                  workers: int = 2, skip_latency: bool = False, pomdp_py_trials: int = 3) -> dict:
    from commplan_study import models
    from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
    from commplan_study.trial import DEFAULT_MAX_STEPS, DEFAULT_PLANNER, make_policy, run_trial

    if time_budget <= 0:
        raise BadInput(f"--time-budget: expected seconds > 0, got {time_budget}")
    task, cm = models.default_task(), models.default_comm()
    out: dict = {"time_budget_s": time_budget}

    # latency: one full CommPlan trial with the wall-clock budget
    live_settings = {"budget": {"time_s": time_budget}}
    if scenarios:
        live_settings["scenarios"] = scenarios
    live = make_policy("CommPlan", task, cm, settings=live_settings)
    if not skip_latency:
        timed = _Timed(live)
        human = SimulatedHuman(task, DEFAULT_POPULATION.participant(seed, 1), cm)
        _log(f"latency: one CommPlan trial at {time_budget} s per decision ...")
        t0 = time.perf_counter()
        summary = run_trial(task, cm, timed, human, seed,
                            max_steps=latency_steps or DEFAULT_MAX_STEPS)
        out["latency_s"] = _percentiles(timed.decision_s)
        out["latency_trial"] = {**summary, "wall_s": time.perf_counter() - t0,
                                "effort_per_decision": _percentiles(timed.effort)}

    # model speed: simulated POMDP steps per second on batches of particles
    pomdp = live.pomdp
    rng = np.random.default_rng(seed)
    particles = pomdp.particles(task.start, cm.initial, live.human.b_x0, 100, rng)
    u = rng.random((100, pomdp.n_random))
    pomdp.step(particles, 0, u)
    n_calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 1.0:
        pomdp.step(particles, n_calls % pomdp.n_actions, u)
        n_calls += 1
    out["steps_per_s"] = n_calls * len(particles) / (time.perf_counter() - t0)
    out["step_call_us"] = 1e6 * (time.perf_counter() - t0) / n_calls

    # quality: paired trials, same participants and seeds for every policy, on a process pool
    settings = {"budget": {"trials": effort or DEFAULT_PLANNER["budget"]["trials"]}}
    if scenarios:
        settings["scenarios"] = scenarios
    out["quality_settings"] = settings
    # participant-major order: whatever has finished is a set of complete pairs
    jobs = [(name, k) for k in range(1, trials + 1) for name in CONDITIONS]
    results = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_quality_trial, name, k, seed, settings): (name, k)
                   for name, k in jobs}
        for fut in as_completed(futures):
            name, k = futures[fut]
            s, wall, _ = results[name, k] = fut.result()
            _log(f"quality: {name:<12} trial {k}/{trials}: reward {s['shared_reward']:.1f}, "
                 f"{s['steps']} steps, {s['n_robot_comm']} messages ({wall:.1f} s)")
    policies = {}
    for name in CONDITIONS:
        runs = [results[name, k] for k in range(1, trials + 1)]
        rewards = [s["shared_reward"] for s, _, _ in runs]
        comms = [s["n_robot_comm"] for s, _, _ in runs]
        wall = [w for _, w, _ in runs]
        r = np.asarray(rewards)
        policies[name] = {"n": trials, "mean_shared_reward": float(r.mean()),
                          "se": float(r.std(ddof=1) / np.sqrt(trials)) if trials > 1 else 0.0,
                          "mean_robot_comm": float(np.mean(comms)), "rewards": rewards,
                          "mean_robot_comm_by_type": {
                              kind: float(np.mean([b[kind] for _, _, b in runs]))
                              for kind in comm.MESSAGE_KINDS},
                          "mean_trial_wall_s": float(np.mean(wall))}
    out["policies"] = policies
    gaps = {}
    for a, b in (("CommPlan", "Silent"), ("CommPlan", "Hand-crafted"), ("Oracle", "CommPlan")):
        d = np.asarray(policies[a]["rewards"]) - np.asarray(policies[b]["rewards"])
        gaps[f"{a} - {b}"] = {"mean": float(d.mean()),
                              "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0}
    out["paired_differences"] = gaps
    # the room that communication has: how far Silent's team time is above her own pace
    pace = np.array([her_own_pace(k, seed) for k in range(1, trials + 1)], dtype=float)
    silent_steps = np.array([results["Silent", k][0]["steps"] for k in range(1, trials + 1)], float)
    d = silent_steps - pace
    out["her_own_pace"] = {"mean_steps": float(pace.mean()),
                           "silent_minus_pace_steps": float(d.mean()),
                           "se": float(d.std(ddof=1) / np.sqrt(trials)) if trials > 1 else 0.0,
                           "silent_within_2_steps": int((d <= 2).sum())}
    out["pomdp_py"] = (_pomdp_py_side_by_side(task, cm, time_budget, pomdp_py_trials, seed)
                       if pomdp_py_trials else None)
    return out


def _pomdp_py_side_by_side(task, cm, time_budget, trials, seed) -> dict | None:
    """pomdp_py's POMCP on the same derived POMDP and budget, when the extra is installed."""
    from commplan_study import pomdp_py_bridge

    return pomdp_py_bridge.compare(task, cm, time_budget=time_budget, trials=trials, seed=seed,
                                   log=_log)


def _print_planner(r: dict) -> None:
    lat = r.get("latency_s", {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")})
    print(f"decision latency (search + belief update, budget {r['time_budget_s']} s, "
          f"{lat['n']} decisions): p50 {lat['p50']:.3f} s  p99 {lat['p99']:.3f} s  "
          f"max {lat['max']:.3f} s")
    if "latency_trial" in r:
        e = r["latency_trial"]["effort_per_decision"]
        print(f"search effort per decision: p50 {e['p50']:.0f} trials, max {e['max']:.0f} "
              f"(the calibration of the effort budget; simulated studies use "
              f"{r['quality_settings']['budget']['trials']} trials per decision)")
    print(f"model: {r['steps_per_s']:,.0f} simulated POMDP steps/s "
          f"({r['step_call_us']:.0f} us per batched call of 100)")
    print(f"paired trials with planner settings {r['quality_settings']}:")
    print(f"  {'policy':<13} {'n':>3} {'shared reward':>15} {'SE':>6} {'messages':>9}"
          f"  (command / inform / ask)")
    for name, p in r["policies"].items():
        b = p["mean_robot_comm_by_type"]
        print(f"  {name:<13} {p['n']:>3} {p['mean_shared_reward']:>15.1f} {p['se']:>6.1f} "
              f"{p['mean_robot_comm']:>9.1f}  ({b['command']:.1f} / {b['inform']:.1f} / {b['ask']:.1f})")
    for k, g in r["paired_differences"].items():
        print(f"  {k}: {g['mean']:+.1f} ± {g['se']:.1f}")
    p = r["her_own_pace"]
    print(f"  her own pace (robot parked at home): {p['mean_steps']:.1f} steps; Silent takes "
          f"{p['silent_minus_pace_steps']:+.1f} ± {p['se']:.1f} more, and is within 2 steps of it "
          f"in {p['silent_within_2_steps']} of {r['policies']['Silent']['n']} trials: the most "
          f"any robot could save")
    if r["pomdp_py"] is None:
        print("pomdp_py: skipped, or not installed (pip install 'commplan-study[bench]')")
    else:
        q = r["pomdp_py"]
        print(f"pomdp_py POMCP: mean shared reward {q['mean_shared_reward']:.1f} "
              f"(ours {q['ours_mean_shared_reward']:.1f}); simulations/s {q['sims_per_s']:,.0f} "
              f"(ours {q['ours_sims_per_s']:,.0f}); ratios reward {q['reward_ratio']:.2f}, "
              f"speed {q['speed_ratio']:.1f}x")


def _solver(args) -> dict:
    from planner.problems.bench import find_reference, side_by_side

    if args.time_budget <= 0:
        raise BadInput(f"--time-budget: expected seconds > 0, got {args.time_budget}")
    ref = find_reference(args.reference)
    if args.reference and ref is None:
        raise BadInput(f"--reference: no such file {args.reference}")
    if ref is None:
        _log("bench solver: the C++ reference was not found (../shared/tools/despot-ref/run.sh or "
             "$COMMPLAN_DESPOT_REF): running ours only")
    runs = {p: n for p, n in (("tag", args.runs_tag), ("rocksample", args.runs_rocksample)) if n}
    return side_by_side(runs, time_s=args.time_budget, seed=args.seed, reference=ref, log=_log)


def _print_solver(r: dict) -> None:
    print(f"DESPOT at {r['time_s']} s of CPU per move (the reference's budget), "
          f"K {r['n_scenarios']}, D {r['depth']}, gamma {r['discount']}; "
          f"reference: {r['reference'] or 'not found (ours only)'}")
    print("  (speeds are per CPU second of search; `max` is the longest move in CPU s)")
    for problem, e in r["problems"].items():
        o, ref = e["ours"], e["reference"]
        print(f"{problem}:")
        print(f"  ours       {o['mean']:8.2f} ± {o['se']:.2f} over {o['runs']} runs; "
              f"{o['mean_trials_per_move']:.0f} trials/move, {o['trials_per_s']:,.0f} trials/s, "
              f"{o['expansions_per_s']:,.0f} expansions/s, max {o['max_move_s']:.3f} s")
        if ref is None:
            continue
        print(f"  reference  {ref['mean']:8.2f} ± {ref['se']:.2f}; "
              f"{ref['mean_trials_per_move']:.0f} trials/move, {ref['trials_per_s']:,.0f} trials/s, "
              f"{ref['expansions_per_s']:,.0f} expansions/s, max {ref['max_move_s']:.3f} s")
        q, d = e["ratios"], e["reward_difference"]
        print(f"  ratios ours/reference: trials/s {q['trials_per_s']:.2f}, expansions/s "
              f"{q['expansions_per_s']:.2f}, reward {q['reward']:.2f}; ours - reference "
              f"{d['ours_minus_reference']:+.2f} (combined SE {d['combined_se']:.2f})")


def run(args) -> int:
    if args.what == "solver":
        result = _solver(args)
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            _print_solver(result)
        return 0
    if args.what == "study":
        from commplan_study.study import bench_study

        result = bench_study(args.protocol, workers_list=(1, 2), json=args.json)
        if args.json:
            json.dump(result, sys.stdout, indent=2)
            sys.stdout.write("\n")
        return 0
    pomdp_py_trials = args.pomdp_py_trials
    if pomdp_py_trials:    # asked for: the extra must be there, checked before the long run
        require_extra("pomdp_py", "bench", "--pomdp-py-trials")
    elif pomdp_py_trials is None:
        pomdp_py_trials = 3 if importlib.util.find_spec("pomdp_py") else 0
        if not pomdp_py_trials:
            _log("pomdp_py side-by-side skipped (pip install 'commplan-study[bench]' to run it)")
    result = bench_planner(trials=args.trials, time_budget=args.time_budget, effort=args.effort,
                           seed=args.seed, latency_steps=args.latency_steps,
                           scenarios=args.scenarios, workers=args.workers,
                           skip_latency=args.skip_latency, pomdp_py_trials=pomdp_py_trials)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_planner(result)
    return 0
