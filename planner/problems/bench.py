"""Closed-loop benchmark of :class:`planner.despot.Despot` on Tiger, Tag and RockSample(7,8).

Protocol of the reference evaluator (AdaCompNUS/despot, ``Evaluator``): each run draws a
true start state, then for at most ``sim_len`` = 90 steps samples K particles from the exact
belief, plans, executes in the true world, and updates the belief with the real observation.
A run's score is its total discounted reward; we report the mean and its standard error.

Usage: ``python -m planner.problems.bench tag --runs 120 --time 1.0`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from planner.despot import Despot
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


def run_episode(model, solver: Despot, seed: int, run: int, *, time_s: float | None = None,
                trials: int | None = None, sim_len: int = 90,
                belief_kind: str = "exact") -> dict:
    """One closed-loop episode. World, particle sampling and planning draw from separate
    generators spawned from (seed, run), so a run is reproducible under an effort budget."""
    world_rng, belief_rng, plan_rng = (np.random.default_rng(s) for s in
                                       np.random.SeedSequence([seed, run]).spawn(3))
    state = np.array([model.start_state(world_rng)], dtype=np.int64)
    belief, updater = (model.initial_belief() if belief_kind == "exact"
                       else model.initial_belief(belief_kind, belief_rng))
    total, disc = 0.0, 1.0
    trials_used, expanded, move_s, steps = [], [], [], 0
    for _ in range(sim_len):
        particles = belief.sample(solver.n_scenarios, belief_rng)
        t0 = time.perf_counter()
        action, stats = solver.plan(particles, plan_rng, time_s=time_s, trials=trials)
        move_s.append(time.perf_counter() - t0)
        trials_used.append(stats.trials)
        expanded.append(stats.nodes_expanded)
        state, obs, r, term = model.step(state, action, world_rng.random((1, model.n_random)))
        total += disc * float(r[0])
        disc *= model.discount
        steps += 1
        if term[0]:
            break
        belief = updater.update(belief, action, int(obs[0]))
    return dict(discounted_return=total, steps=steps, trials=trials_used, expanded=expanded,
                move_s=move_s)


def run_benchmark(problem: str, runs: int, time_s: float | None, seed: int = 0, *,
                  trials: int | None = None, belief: str = "exact", progress=None) -> dict:
    """Mean total discounted reward over ``runs`` episodes with a per-move budget of
    ``time_s`` seconds (or ``trials`` trials). ``belief`` is "exact" or, for RockSample,
    "particle" (the reference's default belief). ``progress(i, episode)`` is called per run."""
    if problem not in PROBLEMS:
        raise ValueError(f"unknown problem {problem!r}; choose from {sorted(PROBLEMS)}")
    cls, opts = PROBLEMS[problem]
    model = cls()
    solver = Despot(model, n_scenarios=500, depth=90, xi=0.95, **opts)
    returns, all_trials, all_expanded, all_move_s = [], [], [], []
    for i in range(runs):
        ep = run_episode(model, solver, seed, i, time_s=time_s, trials=trials,
                         belief_kind=belief)
        returns.append(ep["discounted_return"])
        all_trials += ep["trials"]
        all_expanded += ep["expanded"]
        all_move_s += ep["move_s"]
        if progress is not None:
            progress(i, ep)
    r = np.asarray(returns)
    return dict(problem=problem, belief=belief, runs=runs, mean=float(r.mean()),
                se=float(r.std(ddof=1) / np.sqrt(runs)) if runs > 1 else float("nan"),
                mean_trials_per_move=float(np.mean(all_trials)),
                mean_move_s=float(np.mean(all_move_s)),
                # Search speed over all moves: effort per second of planning wall time.
                trials_per_s=float(np.sum(all_trials) / np.sum(all_move_s)),
                expansions_per_s=float(np.sum(all_expanded) / np.sum(all_move_s)),
                max_move_s=float(np.max(all_move_s)),
                returns=[float(x) for x in r])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.problems.bench")
    p.add_argument("problem", choices=sorted(PROBLEMS))
    p.add_argument("--runs", type=int, default=10)
    p.add_argument("--time", type=float, default=None, help="seconds per move")
    p.add_argument("--trials", type=int, default=None, help="trials per move (reproducible)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--belief", choices=["exact", "particle"], default="exact",
                   help="belief tracker (particle: the reference's RockSample default)")
    a = p.parse_args(argv)
    if (a.time is None) == (a.trials is None):
        a.time = 1.0 if a.trials is None else None

    def progress(i, ep):
        print(f"run {i + 1}/{a.runs}: return {ep['discounted_return']:.3f} steps {ep['steps']} "
              f"trials/move {np.mean(ep['trials']):.1f} s/move {np.mean(ep['move_s']):.3f}",
              file=sys.stderr, flush=True)

    out = run_benchmark(a.problem, a.runs, a.time, a.seed, trials=a.trials, belief=a.belief,
                        progress=progress)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
