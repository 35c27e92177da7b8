"""Closed-loop benchmark of :class:`planner.solver.despot.Despot` on Tiger, Tag and RockSample(7,8).

Protocol of the reference evaluator (AdaCompNUS/despot, ``Evaluator``): each run draws a
true start state, then for at most ``sim_len`` = 90 steps samples K particles from the exact
belief, plans, executes in the true world, and updates the belief with the real observation.
A run's score is its total discounted reward; we report the mean and its standard error.

Usage: ``python -m planner.problems.bench tag --runs 120 --time 1.0`` (prints JSON).

:func:`side_by_side` runs ours and the C++ reference (AdaCompNUS/despot, through a ``run.sh``
wrapper of its binaries) on the same problems with the same settings and returns both, with
the ratios of search speed and reward (``commplan-study bench solver``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.solver.despot import Despot
from planner.problems.rocksample import RockSample
from planner.problems.tag import Tag
from planner.problems.tiger import Tiger

#: Solver settings per problem: the reference defaults (K 500, D 90, xi 0.95) and its
#: per-problem regularisation (Tag's main.cpp sets pruning_constant 0.01; others 0).
PROBLEMS = {
    "tiger": (Tiger, dict(lam=0.0)),
    "tag": (Tag, dict(lam=0.01)),
    "rocksample": (RockSample, dict(lam=0.0)),
}


def run_episode(
    model,
    solver: Despot,
    seed: int,
    run: int,
    *,
    time_s: float | None = None,
    trials: int | None = None,
    sim_len: int = 90,
    belief_kind: str = "exact",
) -> dict:
    """One closed-loop episode. World, particle sampling and planning draw from separate
    generators spawned from (seed, run), so a run is reproducible under an effort budget. A
    time budget is CPU time of this process, as the reference's (``clock()``): on a shared
    machine a wall-clock budget would measure the other processes' load. ``move_s`` is the CPU
    time of each search, ``move_wall_s`` its wall time."""
    world_rng, belief_rng, plan_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence([seed, run]).spawn(3)
    )
    state = np.array([model.start_state(world_rng)], dtype=np.int64)
    belief, updater = (
        model.initial_belief()
        if belief_kind == "exact"
        else model.initial_belief(belief_kind, belief_rng)
    )
    total, disc = 0.0, 1.0
    trials_used, expanded, move_s, move_wall_s, steps = [], [], [], [], 0
    for _ in range(sim_len):
        particles = belief.sample(solver.K, belief_rng)
        t0, c0 = time.perf_counter(), time.process_time()
        action, stats = solver.plan(
            particles, plan_rng, time_s=time_s, trials=trials, clock=time.process_time
        )
        move_s.append(time.process_time() - c0)
        move_wall_s.append(time.perf_counter() - t0)
        trials_used.append(stats.trials)
        expanded.append(stats.nodes_expanded)
        state, obs, r, term = model.step(state, action, world_rng.random((1, model.n_random)))
        total += disc * float(r[0])
        disc *= model.discount
        steps += 1
        if term[0]:
            break
        belief = updater.update(belief, action, int(obs[0]))
    return dict(
        discounted_return=total,
        steps=steps,
        trials=trials_used,
        expanded=expanded,
        move_s=move_s,
        move_wall_s=move_wall_s,
    )


def run_benchmark(
    problem: str,
    runs: int,
    time_s: float | None,
    seed: int = 0,
    *,
    trials: int | None = None,
    belief: str = "exact",
    progress=None,
    n_scenarios: int = 500,
    depth: int = 90,
    discount: float = 0.95,
) -> dict:
    """Mean total discounted reward over ``runs`` episodes with a per-move budget of
    ``time_s`` seconds (or ``trials`` trials). ``belief`` is "exact" or, for RockSample,
    "particle" (the reference's default belief). ``progress(i, episode)`` is called per run."""
    if problem not in PROBLEMS:
        raise ValueError(f"unknown problem {problem!r}; choose from {sorted(PROBLEMS)}")
    cls, opts = PROBLEMS[problem]
    model = cls(discount=discount)
    solver = Despot(model, K=n_scenarios, D=depth, xi=0.95, **opts)
    # load the compiled search now, not inside the first timed move
    solver.plan(
        model.initial_belief()[0].sample(4, np.random.default_rng(0)),
        np.random.default_rng(0),
        trials=1,
    )
    returns, all_trials, all_expanded, all_move_s, all_wall = [], [], [], [], []
    for i in range(runs):
        ep = run_episode(model, solver, seed, i, time_s=time_s, trials=trials, belief_kind=belief)
        returns.append(ep["discounted_return"])
        all_trials += ep["trials"]
        all_expanded += ep["expanded"]
        all_move_s += ep["move_s"]
        all_wall += ep["move_wall_s"]
        if progress is not None:
            progress(i, ep)
    r = np.asarray(returns)
    return dict(
        problem=problem,
        belief=belief,
        runs=runs,
        mean=float(r.mean()),
        se=float(r.std(ddof=1) / np.sqrt(runs)) if runs > 1 else float("nan"),
        mean_trials_per_move=float(np.mean(all_trials)),
        mean_move_s=float(np.mean(all_move_s)),
        # Search speed over all moves: effort per CPU second of planning.
        trials_per_s=float(np.sum(all_trials) / np.sum(all_move_s)),
        expansions_per_s=float(np.sum(all_expanded) / np.sum(all_move_s)),
        max_move_s=float(np.max(all_move_s)),
        max_move_wall_s=float(np.max(all_wall)),
        returns=[float(x) for x in r],
    )


#: The reference's command line per problem (its own defaults otherwise: xi 0.95, Tag's
#: pruning constant 0.01 set in its main, RockSample's particle belief).
REFERENCE_ARGS = {"tag": ["tag"], "rocksample": ["rocksample", "--size", "7", "--number", "8"]}
#: Our belief tracker matching the reference's: exact for Tag (its Tau), particles for RockSample.
REFERENCE_BELIEF = {"tag": "exact", "rocksample": "particle"}
REFERENCE_ENV = "COMMPLAN_DESPOT_REF"


def find_reference(explicit: str | None = None) -> Path | None:
    """The reference's run script (a local build of AdaCompNUS/despot that runs its Tag and
    RockSample with the arguments above): ``explicit``, else $COMMPLAN_DESPOT_REF; None if
    neither is given or the file is absent."""
    given = explicit or os.environ.get(REFERENCE_ENV)
    if not given:
        return None
    path = Path(given)
    return path if path.is_file() else None


def parse_reference_log(text: str) -> dict:
    """Figures of one reference run from its ``-v 3`` output: per move the trials, the nodes
    expanded, the CPU time of the search (its budget is CPU time) and the wall time of
    ``Search()``; the summary's mean and SE of the total discounted reward."""
    trials = [int(m) for m in re.findall(r"Trials: no\. / max length = (\d+) /", text)]
    expanded = [int(m) for m in re.findall(r"# nodes: expanded / total / policy = (\d+) /", text)]
    search_s = [
        float(m)
        for m in re.findall(
            r"Time \(CPU s\): path / expansion / backup / total = \S+ / \S+ / \S+ / (\S+)", text
        )
    ]
    wall_s = [float(m) for m in re.findall(r"Time spent in \S*Search\(\): ([0-9.eE+-]+)", text)]
    m = re.search(r"Average total discounted reward \(stderr\) = (\S+) \((\S+)\)", text)
    if m is None or not trials or len(trials) != len(expanded) or len(trials) != len(search_s):
        raise RuntimeError("could not read the reference's output (expected its -v 3 log)")
    return dict(
        mean=float(m.group(1)),
        se=float(m.group(2)),
        moves=len(trials),
        mean_trials_per_move=float(np.mean(trials)),
        trials_per_s=float(np.sum(trials) / np.sum(search_s)),
        expansions_per_s=float(np.sum(expanded) / np.sum(search_s)),
        mean_move_s=float(np.mean(search_s)),
        max_move_s=float(np.max(search_s)),
        max_move_wall_s=float(np.max(wall_s)),
    )


def _reference_command(
    script: Path,
    problem: str,
    runs: int,
    time_s: float,
    seed: int,
    n_scenarios: int,
    depth: int,
    discount: float,
) -> list[str]:
    return [
        str(script),
        *REFERENCE_ARGS[problem],
        "-t",
        str(time_s),
        "-n",
        str(n_scenarios),
        "-d",
        str(depth),
        "-g",
        str(discount),
        "--runs",
        str(runs),
        "-r",
        str(seed),
        "--silence",
        "-v",
        "3",
    ]


def side_by_side(
    runs: dict[str, int],
    *,
    time_s: float = 0.3,
    n_scenarios: int = 500,
    depth: int = 90,
    discount: float = 0.95,
    seed: int = 1,
    reference: Path | None = None,
    log=None,
) -> dict:
    """Ours and the reference on each problem of ``runs`` (problem -> number of runs). The
    reference runs in a subprocess at the same time as ours on the same problem (the machine
    has two cores), so both see the same load. Returns per problem both results and the
    ratios ours / reference of trials per second, expansions per second and reward."""
    log = log or (lambda msg: None)
    out = {
        "time_s": time_s,
        "n_scenarios": n_scenarios,
        "depth": depth,
        "discount": discount,
        "reference": str(reference) if reference else None,
        "problems": {},
    }
    for problem, n_runs in runs.items():
        proc = None
        if reference is not None:
            cmd = _reference_command(
                reference, problem, n_runs, time_s, seed, n_scenarios, depth, discount
            )
            log(f"{problem}: reference running ({' '.join(cmd[1:])})")
            # into a file, not a pipe: nothing reads a pipe while ours runs, and the reference's
            # -v 3 log fills one in a few hundred moves, after which it sleeps in write()
            ref_log = tempfile.TemporaryFile(mode="w+")
            proc = subprocess.Popen(cmd, stdout=ref_log, stderr=subprocess.STDOUT, text=True)

        def progress(i, ep, problem=problem, n_runs=n_runs):
            log(
                f"{problem}: ours run {i + 1}/{n_runs}: return {ep['discounted_return']:.2f}, "
                f"{ep['steps']} steps, {np.mean(ep['trials']):.0f} trials/move"
            )

        ours = run_benchmark(
            problem,
            n_runs,
            time_s,
            seed,
            belief=REFERENCE_BELIEF[problem],
            progress=progress,
            n_scenarios=n_scenarios,
            depth=depth,
            discount=discount,
        )
        ours.pop("returns")
        entry = {"ours": ours, "reference": None}
        if proc is not None:
            proc.wait()
            ref_log.seek(0)
            text = ref_log.read()
            ref_log.close()
            if proc.returncode != 0:
                raise RuntimeError(
                    f"the reference exited with {proc.returncode}: {text.strip().splitlines()[-1:]}"
                )
            ref = entry["reference"] = parse_reference_log(text)
            entry["ratios"] = {
                "trials_per_s": ours["trials_per_s"] / ref["trials_per_s"],
                "expansions_per_s": ours["expansions_per_s"] / ref["expansions_per_s"],
                "reward": ours["mean"] / ref["mean"],
            }
            combined = float(np.hypot(ours["se"], ref["se"]))
            entry["reward_difference"] = {
                "ours_minus_reference": ours["mean"] - ref["mean"],
                "combined_se": combined,
            }
        out["problems"][problem] = entry
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.problems.bench")
    p.add_argument("problem", choices=sorted(PROBLEMS))
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--time", type=float, default=None, help="seconds per move")
    p.add_argument("--trials", type=int, default=None, help="trials per move (reproducible)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--belief",
        choices=["exact", "particle"],
        default="exact",
        help="belief tracker (particle: the reference's RockSample default)",
    )
    a = p.parse_args(argv)
    if (a.time is None) == (a.trials is None):
        a.time = 1.0 if a.trials is None else None

    def progress(i, ep):
        print(
            f"run {i + 1}/{a.runs}: return {ep['discounted_return']:.3f} steps {ep['steps']} "
            f"trials/move {np.mean(ep['trials']):.1f} s/move {np.mean(ep['move_s']):.3f}",
            file=sys.stderr,
            flush=True,
        )

    out = run_benchmark(
        a.problem, a.runs, a.time, a.seed, trials=a.trials, belief=a.belief, progress=progress
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
