"""`bench planner`: the planner's figures, on the kitchen (`Kitchen.bench_planner`); and her own
pace (`Kitchen.her_own_pace`).

  latency   one full CommPlan trial with the wall-clock budget (default 0.3 s, the paper's step):
            per-decision time of search plus belief update (p50, p99, max), search effort;
  quality   paired simulated trials (same participants, same seeds) of Silent, Hand-crafted,
            CommPlan and the Oracle with the reproducible effort budget: mean shared reward, SE,
            messages per trial; and the simulated steps per second of the planner's model;
  pomdp_py  (if the `bench` extra is installed) pomdp_py's POMCP on the same derived POMDP with the
            same time budget: mean shared reward and simulations per second, as ratios.

The paired trials of participant k run with seed `seeds.benchmark_seed(seed, k)`.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

import numpy as np

from commplan_study import seeds
from commplan_study.domains.kitchen import models
from commplan_study.assembly import assemble
from commplan_study.benchmarks.counted import _percentiles, _Steps, _Timed, counted_trial
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.design.protocol import parse_protocol
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import (
    DEFAULT_POPULATION,
    ParticipantParams,
    SimulatedHuman,
)
from commplan_study.domains.kitchen.trial import DEFAULT_MAX_STEPS
from commplan_study.trial.loop import run_trial
from planner.kitchen import comm
from planner.kitchen.policies import Decision
from planner.solver.settings import DespotSettings

CONDITIONS = ("Silent", "Hand-crafted", "CommPlan", "Oracle")


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _models(protocol: tuple | None):
    """(task, comm model, population) of a protocol given as (raw bytes, path), or the package's
    defaults for None."""
    if protocol is None:
        return models.default_task(), models.default_comm(), DEFAULT_POPULATION
    a = assemble(parse_protocol(*protocol))
    return a.task, a.comm, a.protocol.population()


def _quality_trial(name: str, k: int, seed: int, settings: dict, protocol: tuple | None = None):
    """One paired trial (worker side): policy `name` against participant k of the protocol's
    population."""
    task, cm, population = _models(protocol)
    pol = _policy_cache.get(name) or _policy_cache.setdefault(
        name, make_policy(name, task, cm, settings=settings)
    )
    h = SimulatedHuman(task, population.participant(seed, k), cm)
    return counted_trial(task, cm, pol, h, seeds.benchmark_seed(seed, k))


_policy_cache: dict = {}


class _Parked:
    """A robot that never leaves home: with it, the trial measures the participant's own pace."""

    name = "parked"

    def reset(self, obs, rng):
        pass

    def update(self, obs):
        pass

    def act(self, obs):
        return Decision(0)


def her_own_pace(task, cm, params, trial_seed: int, max_steps: int = DEFAULT_MAX_STEPS) -> int:
    """Steps the participant with `params` (her paired trials' seed) takes to make her four
    sandwiches with the robot parked at home: her own pace, which no robot can beat (it can only
    get in her way; common random numbers give her the same dwell times and choices as in the
    paired trials). `params` may also be a HumanSource (the true mirror)."""
    h = SimulatedHuman(task, params, cm) if isinstance(params, ParticipantParams) else params
    steps = _Steps()
    run_trial(task, cm, _Parked(), h, trial_seed, writer=steps, max_steps=max_steps)
    done = task.human_progress.max()
    return next(
        (r["step"] + 1 for r in steps.records if task.human_progress[r["next_state"]] == done),
        len(steps.records),
    )


def bench_planner(
    *,
    trials: int,
    time_budget: float,
    effort: int | None,
    seed: int,
    latency_steps: int | None,
    scenarios: int | None = None,
    workers: int = 2,
    skip_latency: bool = False,
    pomdp_py_trials: int = 3,
    protocol=None,
) -> dict:
    """The figures (module doc). `protocol`: whose task, communication and population the trials
    use (a design.protocol.Protocol; None: the package's defaults)."""
    if time_budget <= 0:
        raise BadInput(f"expected seconds > 0, got {time_budget}", field="time_budget")
    spec = None if protocol is None else (protocol.raw, str(protocol.path))
    task, cm, population = _models(spec)
    out: dict = {
        "time_budget_s": time_budget,
        "protocol": None if protocol is None else protocol.study.name,
    }

    # latency: one full CommPlan trial with the wall-clock budget
    live_settings = {"budget": {"time_s": time_budget}}
    if scenarios:
        live_settings["scenarios"] = scenarios
    live = make_policy("CommPlan", task, cm, settings=live_settings)
    if not skip_latency:
        timed = _Timed(live)
        human = SimulatedHuman(task, population.participant(seed, 1), cm)
        _log(f"latency: one CommPlan trial at {time_budget} s per decision ...")
        t0 = time.perf_counter()
        summary = run_trial(
            task, cm, timed, human, seed, max_steps=latency_steps or DEFAULT_MAX_STEPS
        )
        out["latency_s"] = _percentiles(timed.decision_s)
        out["latency_trial"] = {
            **summary,
            "wall_s": time.perf_counter() - t0,
            "effort_per_decision": _percentiles(timed.effort),
        }

    # model speed: simulated POMDP steps per second on batches of particles
    pomdp = live.pomdp
    rng = np.random.default_rng(seed)
    particles = pomdp.particles(task.start, cm.initial, live.human_model.b_x0, 100, rng)
    u = rng.random((100, pomdp.n_random))
    pomdp.step(particles, 0, u)
    n_calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < 1.0:
        pomdp.step(particles, n_calls % pomdp.n_actions, u)
        n_calls += 1
    out["steps_per_s"] = n_calls * len(particles) / (time.perf_counter() - t0)
    out["step_call_us"] = 1e6 * (time.perf_counter() - t0) / n_calls

    # quality: paired trials, same participants and seeds for every policy, on a process pool
    settings = {"budget": {"trials": effort or DespotSettings().trials}}
    if scenarios:
        settings["scenarios"] = scenarios
    out["quality_settings"] = settings
    # participant-major order: whatever has finished is a set of complete pairs
    jobs = [(name, k) for k in range(1, trials + 1) for name in CONDITIONS]
    results = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {
            pool.submit(_quality_trial, name, k, seed, settings, spec): (name, k)
            for name, k in jobs
        }
        for fut in as_completed(futures):
            name, k = futures[fut]
            s, wall, _, _ = results[name, k] = fut.result()
            _log(
                f"quality: {name:<12} trial {k}/{trials}: reward {s['shared_reward']:.1f}, "
                f"{s['steps']} steps, {s['n_robot_comm']} messages ({wall:.1f} s)"
            )
    policies = {}
    for name in CONDITIONS:
        runs = [results[name, k] for k in range(1, trials + 1)]
        rewards = [s["shared_reward"] for s, _, _, _ in runs]
        comms = [s["n_robot_comm"] for s, _, _, _ in runs]
        wall = [w for _, w, _, _ in runs]
        r = np.asarray(rewards)
        policies[name] = {
            "n": trials,
            "mean_shared_reward": float(r.mean()),
            "se": float(r.std(ddof=1) / np.sqrt(trials)) if trials > 1 else 0.0,
            "mean_robot_comm": float(np.mean(comms)),
            "rewards": rewards,
            "mean_robot_comm_by_type": {
                kind: float(np.mean([b[kind] for _, _, b, _ in runs]))
                for kind in comm.MESSAGE_KINDS
            },
            "mean_trial_wall_s": float(np.mean(wall)),
        }
    out["policies"] = policies
    gaps = {}
    for a, b in (("CommPlan", "Silent"), ("CommPlan", "Hand-crafted"), ("Oracle", "CommPlan")):
        d = np.asarray(policies[a]["rewards"]) - np.asarray(policies[b]["rewards"])
        gaps[f"{a} - {b}"] = {
            "mean": float(d.mean()),
            "se": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0,
        }
    out["paired_differences"] = gaps
    # the room that communication has: how far Silent's team time is above her own pace
    pace = np.array(
        [
            her_own_pace(task, cm, population.participant(seed, k), seeds.benchmark_seed(seed, k))
            for k in range(1, trials + 1)
        ],
        dtype=float,
    )
    silent_steps = np.array([results["Silent", k][0]["steps"] for k in range(1, trials + 1)], float)
    d = silent_steps - pace
    out["her_own_pace"] = {
        "mean_steps": float(pace.mean()),
        "silent_minus_pace_steps": float(d.mean()),
        "se": float(d.std(ddof=1) / np.sqrt(trials)) if trials > 1 else 0.0,
        "silent_within_2_steps": int((d <= 2).sum()),
    }
    out["pomdp_py"] = (
        _pomdp_py_side_by_side(task, cm, time_budget, pomdp_py_trials, seed)
        if pomdp_py_trials
        else None
    )
    return out


def _pomdp_py_side_by_side(task, cm, time_budget, trials, seed) -> dict | None:
    """pomdp_py's POMCP on the same derived POMDP and budget (the `bench` extra)."""
    from commplan_study.domains.kitchen import pomdp_py  # the optional extra: imported when asked

    return pomdp_py.compare(task, cm, time_budget=time_budget, trials=trials, seed=seed, log=_log)
