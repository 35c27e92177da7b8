"""`robustness`: which of the simulated person's assumptions the study's differences rest on.

    result = run_map(load_protocol("quick"), out, trajectories=4, levels=4, people=3)

The assumption space is every ranged departure of the protocol's population (each
`[population.X] range = [lo, hi]`, `Domain.departures`): each sample point fixes every
one of them to a value in its range (`protocol.with_overrides`; the other parameters keep the
protocol's distributions). At each point the pilot people k = 1..N (the protocol's `[pilot]` seed,
never the study's nor a confirmation's) each do one trial of Silent, Hand-crafted and CommPlan
with one seed (`seeds.benchmark_seed`, `sweep._trial`): common random numbers, the same people and
seeds at every point, so that a difference between two points is the assumptions', not the
people's. A point's outputs are the mean paired differences CommPlan - Silent, CommPlan -
Hand-crafted and Hand-crafted - Silent in shared reward and in task time.

1. Morris screening (SALib; elementary effects on `levels` grid levels, `trajectories` one-at-a-
   time paths): each assumption's mu* (mean absolute effect, with its bootstrap 95 % CI), mu and
   sigma (spread: interaction or non-linearity) for each output.
2. Optionally Sobol (SALib's Saltelli scheme, first and total order, with bootstrap 95 % CIs) on
   the `sobol` assumptions of largest mu* (each output's mu* over its largest, the maximum over
   outputs), the others at the protocol's values.

Beside the indices, each output's sign share: in how many of the sampled points (Morris's and
Sobol's, and the protocol as written, the nominal point) the difference is above 0 and below 0,
and the share that keeps the nominal point's sign.

Every finished trial is stored at once under OUT/trials/ (one JSON per point, condition and
person, written atomically; the point named by a hash of the protocol, the `--set` settings and
its values), so a killed map resumes with what it finished; OUT/plan.json records the protocol,
the settings and the package's source hash, and a map resumed under another refuses.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path

import numpy as np

from commplan_study.benchmarks.sweep import CONDITIONS, CONTRASTS, _trial
from commplan_study.design.protocol import Protocol, with_overrides
from commplan_study.design.sealed import check_unsealed
from commplan_study.errors import BadInput
from commplan_study.files import write_atomic, write_text
from commplan_study.runner.executors import executor, stop_workers
from commplan_study.runner.study import trial_progress

# the two measures of Table 1 the hypotheses are tested on; a better robot has more reward and
# less time
MEASURES = ("shared_reward", "task_time_s")
OUTPUTS = [(f"{a} - {b}", m) for a, b in CONTRASTS for m in MEASURES]
TRIALS_DIR = "trials"
PLAN = "plan.json"


def output_name(contrast: str, measure: str) -> str:
    return f"{contrast} [{measure}]"


def assumptions(protocol: Protocol) -> list[dict]:
    """The assumption space: every departure of the population with a range of some width."""
    rows = protocol.domain.departures(protocol)
    return [
        {"name": r["name"], "bounds": r["range"], "source": r["source"], "touches": r["touches"]}
        for r in rows
        if r["range"] is not None and r["range"][1] > r["range"][0]
    ]


def settings_sha256(protocol: Protocol) -> str:
    """The sha256 of the protocol's settings but its `[confirmation]` (which names people the
    map never draws): a map made before a protocol named its confirmation seed is still a map
    of that protocol (`prereg --predict` accepts it), comments and all else being the same.
    Settings at their defaults are left out, so a setting a later version adds (at a default
    that keeps every trial as it was) leaves a finished map a map of the protocol."""
    doc = protocol.settings.model_dump(mode="json", exclude={"confirmation"}, exclude_defaults=True)
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _problem(space: list[dict]) -> dict:
    return {
        "num_vars": len(space),
        "names": [a["name"] for a in space],
        "bounds": [list(map(float, a["bounds"])) for a in space],
    }


def _point(names: list[str], row) -> dict:
    """A sample row as population overrides (values rounded to 12 digits: a stable file key)."""
    return {f"population.{n}": round(float(v), 12) for n, v in zip(names, row)}


def morris_points(space: list[dict], trajectories: int, levels: int, seed: int) -> np.ndarray:
    from SALib.sample import morris

    return morris.sample(_problem(space), N=trajectories, num_levels=levels, seed=seed)


def sobol_points(space: list[dict], n: int, seed: int) -> np.ndarray:
    from SALib.sample import sobol

    return sobol.sample(_problem(space), n, calc_second_order=False, scramble=True, seed=seed)


def point_key(base_sha: str, sets: dict, point: dict) -> str:
    """The stored trials' folder of a point: the protocol's settings (`settings_sha256`), the
    `--set` settings and the point's values."""
    doc = json.dumps({"protocol": base_sha, "set": sets, "point": point}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:20]


def _trial_path(out: Path, key: str, condition: str, k: int) -> Path:
    return out / TRIALS_DIR / key / f"{condition}-{k:03d}.json"


def _load(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # absent, or not a finished write (never: written atomically)
        return None


def run_one(raw: bytes, path: str, overrides: dict, condition: str, k: int) -> dict:
    """One pilot trial (worker side): what the map keeps of it."""
    r = _trial(raw, path, overrides, condition, k)
    s = r["summary"]
    return {
        "shared_reward": float(s["shared_reward"]),
        "task_time_s": float(s["task_time_s"]),
        "completed": bool(s["completed"]),
        "messages": int(s["n_robot_comm"]),
        "wall_s": float(r["wall_s"]),
    }


def point_outputs(trials: dict, people: list[int]) -> dict:
    """trials[condition][k] -> each output's mean paired difference over the people."""
    out = {}
    for a, b in CONTRASTS:
        for m in MEASURES:
            d = [trials[a][k][m] - trials[b][k][m] for k in people]
            out[output_name(f"{a} - {b}", m)] = float(np.mean(d))
    return out


class _Runner:
    """Runs (or reads back) the trials of a list of points, storing each as it finishes."""

    def __init__(self, protocol, sets, out, people, workers, dask, progress, trial_s, say):
        self.protocol, self.sets, self.out, self.people = protocol, sets, out, people
        self.workers, self.dask, self.progress, self.trial_s = workers, dask, progress, trial_s
        self.say = say
        self.ran = 0
        self.reused = 0

    def jobs(self, points: list[dict]):
        return [
            (point_key(settings_sha256(self.protocol), self.sets, p), p, c, k)
            for p in points
            for c in CONDITIONS
            for k in range(1, self.people + 1)
        ]

    def stored_wall(self) -> list[float]:
        walls = []
        for f in (self.out / TRIALS_DIR).glob("*/*.json"):
            r = _load(f)
            if r is not None:
                walls.append(r["wall_s"])
        return walls

    def run(self, points: list[dict], label: str) -> list[dict]:
        jobs = self.jobs(points)
        results: dict = {}
        pending = []
        for key, p, c, k in jobs:
            r = _load(_trial_path(self.out, key, c, k))
            if r is None:
                pending.append((key, p, c, k))
            else:
                results[key, c, k] = r
        self.reused += len(jobs) - len(pending)
        args = (self.protocol.raw, str(self.protocol.path))
        per_trial, how = self._per_trial(pending, results, args)
        workers = max(1, min(self.workers, len(pending)))
        self.say(
            f"{label}: {len(points)} points x {len(CONDITIONS)} conditions x {self.people} "
            f"pilot people = {len(jobs)} trials, {len(jobs) - len(pending)} stored; "
            f"{len(pending)} to run at ~{per_trial:.1f} s a trial ({how}): about "
            f"{_duration(len(pending) * per_trial / workers)} on {workers} worker(s)"
        )
        pending = [j for j in pending if (j[0], j[2], j[3]) not in results]
        with trial_progress(
            self.progress,
            len(jobs),
            len(jobs) - len(pending),
            first_run=self.protocol.domain.first_run_work(),
        ) as bar:
            with executor(self.workers, self.dask) as (ex, capacity):
                # a bounded window of trials in flight, each stored as it finishes: an in-process
                # run (one worker) runs a trial at submit, and a kill keeps all before it
                queue, inflight = iter(pending), {}
                try:
                    while True:
                        for key, p, c, k in queue:
                            f = ex.submit(run_one, *args, {**self.sets, **p}, c, k)
                            inflight[f] = (key, c, k)
                            if len(inflight) >= capacity:
                                break
                        if not inflight:
                            break
                        done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                        for f in done:
                            self._store(inflight.pop(f), f.result(), results)
                            if bar is not None:
                                bar.advance(bar.task_ids[0])
                except KeyboardInterrupt:
                    stop_workers(ex)
                    raise KeyboardInterrupt(
                        f"interrupted: {len(results)} of {len(jobs)} trials of {label} are "
                        f"stored in {self.out}; the same command resumes from them"
                    ) from None
        return [
            point_outputs(
                {c: {k: results[key, c, k] for k in range(1, self.people + 1)} for c in CONDITIONS},
                list(range(1, self.people + 1)),
            )
            for key in dict.fromkeys(j[0] for j in jobs)
        ]

    def _store(self, job, r, results) -> None:
        key, c, k = job
        path = _trial_path(self.out, key, c, k)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(path, (json.dumps(r) + "\n").encode())
        results[key, c, k] = r
        self.ran += 1

    def _per_trial(self, pending, results, args) -> tuple[float, str]:
        """A trial's cost: stated (--trial-s), else the mean of the trials stored, else measured
        on a CommPlan trial (the costliest condition) after one that warms up (the first run
        compiles the planner): both run here and kept."""
        if self.trial_s is not None:
            return self.trial_s, "stated"
        walls = self.stored_wall()
        if walls:
            return float(np.mean(walls)), f"the mean of {len(walls)} stored trials"
        if not pending:
            return 0.0, "nothing to run"
        first = [j for j in pending if j[2] == "CommPlan"][:2] or pending[:1]
        for key, p, c, k in first:
            t0 = time.perf_counter()
            self._store((key, c, k), run_one(*args, {**self.sets, **p}, c, k), results)
            took = time.perf_counter() - t0
        warm = "after one to warm up" if len(first) == 2 else "first-run compiling included"
        return took, f"measured on a {first[-1][2]} trial, {warm}"


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


# what a stored trial ran: its simulator (the protocol's settings, the --set settings, the
# package's source) and its people. A trial's file is named by its point's values and its
# person, so the sizes of the sample (trajectories, levels, people, Sobol, sample seed) may
# change between runs of one map (an estimate at one size, the map at another): the trials they
# share are the same trials.
PLAN_IDENTITY = ("protocol", "settings_sha256", "set", "source_sha256", "pilot_seed")


def _check_plan(out: Path, plan: dict) -> None:
    """A map resumes only under the simulator it began with (`PLAN_IDENTITY`); its sizes may
    change. The protocol's bytes may change by its [confirmation] table alone
    (settings_sha256 is the rest of its settings, what the trials ran)."""
    path = out / PLAN
    old = _load(path) or plan
    diff = sorted(k for k in PLAN_IDENTITY if plan.get(k) != old.get(k))
    if diff:
        raise BadInput(
            f"holds a map made under another plan ({', '.join(diff)} differ); give a new "
            "directory, or the same settings and source",
            field="out",
            value=out,
        )
    out.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(plan, indent=2) + "\n")


def _sign_shares(values: list[float], nominal: float) -> dict:
    v = np.asarray(values, float)
    nominal_sign = int(np.sign(nominal))
    return {
        "points": int(v.size),
        "above_0": float(np.mean(v > 0)),
        "below_0": float(np.mean(v < 0)),
        "nominal": float(nominal),
        "keeps_nominal_sign": float(np.mean(np.sign(v) == nominal_sign)),
    }


def top_assumptions(morris: dict, k: int) -> list[str]:
    """The k assumptions of largest mu*, each output's mu* scaled by its largest (the outputs
    are in different units), the maximum over outputs."""
    names = list(next(iter(morris.values())).keys())
    score = {n: 0.0 for n in names}
    for per in morris.values():
        top = max((per[n]["mu_star"] for n in names), default=0.0) or 1.0
        for n in names:
            score[n] = max(score[n], per[n]["mu_star"] / top)
    return sorted(names, key=lambda n: (-score[n], n))[:k]


def _clean(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _setup(protocol, out, trajectories, levels, people, sobol, sobol_n, sets, sample_seed,
           workers, dask, progress, trial_s, source_sha256, say):  # fmt: skip
    """Validate, record the plan, and say the size of the map: (plan, X, points, runner)."""
    out = Path(out)
    sets = dict(sets or {})
    space = assumptions(protocol)
    if len(space) < 2:
        raise BadInput(
            f"{protocol.path}: field population: {len(space)} ranged assumption(s); a map needs "
            "at least 2 departures with a range = [low, high], low < high",
        )
    swept = sorted(k for k in sets if k.removeprefix("population.") in {a["name"] for a in space})
    if swept:
        raise BadInput(f"{', '.join(swept)}: the map sweeps it; leave it out", field="set")
    n = people or protocol.settings.pilot.participants
    if n < 2:  # a paired difference needs people to pair; one person is one draw of noise
        raise BadInput("expected at least 2 pilot people", field="people", value=n)
    if levels < 2 or levels % 2:
        raise BadInput("expected an even number of levels (SALib's Morris)", field="levels")
    if sobol and sobol > len(space):
        raise BadInput(f"at most {len(space)} (the assumptions)", field="sobol", value=sobol)
    if sobol and (sobol_n < 2 or sobol_n & (sobol_n - 1)):
        raise BadInput("expected a power of 2 (Sobol's sequence)", field="sobol_n", value=sobol_n)
    # the settings validated before any trial; the pilot never a sealed population
    check_unsealed(protocol, with_overrides(protocol, sets).settings.pilot.seed, "set")
    plan = {
        "protocol": protocol.study.name,
        "protocol_sha256": protocol.sha256,
        "settings_sha256": settings_sha256(protocol),
        "set": sets,
        "source_sha256": source_sha256,
        "pilot_seed": protocol.settings.pilot.seed,
        "people": n,
        "trajectories": trajectories,
        "levels": levels,
        "sample_seed": sample_seed,
        "assumptions": space,
    }
    _check_plan(out, plan)
    X = morris_points(space, trajectories, levels, sample_seed)
    points = [{}] + [_point(_problem(space)["names"], row) for row in X]  # the protocol's, Morris's
    runner = _Runner(protocol, sets, out, n, workers, dask, progress, trial_s, say)
    total = len(points) * len(CONDITIONS) * n
    if sobol:
        total += sobol_n * (sobol + 2) * len(CONDITIONS) * n
    plan["total_trials"] = total
    say(
        f"{protocol.study.name}: {len(space)} assumptions, Morris {trajectories} "
        f"trajectories on {levels} levels ({len(X)} points and the protocol's own)"
        + (f", then Sobol on {sobol} of them ({sobol_n * (sobol + 2)} points)" if sobol else "")
        + f"; {n} pilot people (seed {protocol.settings.pilot.seed}) x {len(CONDITIONS)} "
        f"conditions: {total} trials in all"
    )
    return plan, X, points, runner


def estimate(protocol: Protocol, out, **kwargs) -> dict:
    """The map's size and time, nothing run but (at most) the one trial that measures a trial's
    cost (stored, so the map reuses it)."""
    plan, X, points, runner = _setup(protocol, out, **_defaults(kwargs))
    jobs = runner.jobs(points)
    done = [_load(_trial_path(runner.out, key, c, k)) is not None for key, _, c, k in jobs]
    stored = [j for j, d in zip(jobs, done) if d]
    pending = [j for j, d in zip(jobs, done) if not d]
    per, how = runner._per_trial(pending, {}, (protocol.raw, str(protocol.path)))
    left = plan["total_trials"] - len(stored)
    w = max(1, runner.workers)
    line = (
        f"{plan['total_trials']} trials ({len(stored)} stored), ~{per:.1f} s a trial ({how}): "
        f"about {_duration(left * per / w)} on {w} worker(s), "
        f"{_duration(left * per)} of CPU"
    )
    return {**plan, "stored": len(stored), "trial_s": per, "trial_s_from": how,
            "estimate_s": left * per / w, "line": line}  # fmt: skip


_DEFAULTS = dict(
    trajectories=10, levels=4, people=None, sobol=0, sobol_n=16, sets=None, sample_seed=0,
    workers=1, dask=None, progress=True, trial_s=None, source_sha256="", say=print,
)  # fmt: skip


def _defaults(kwargs: dict) -> dict:
    bad = sorted(set(kwargs) - set(_DEFAULTS))
    if bad:
        raise TypeError(f"unexpected arguments {bad}")
    return {**_DEFAULTS, **kwargs}


def run_map(protocol: Protocol, out: str | Path, **kwargs) -> dict:
    """The map's JSON document (module doc), its trials under `out`. Keyword arguments (and
    defaults): trajectories=10, levels=4, people (pilot.participants), sobol=0 (K), sobol_n=16,
    sets ({"planner.budget.trials": 40}), sample_seed=0, workers=1, dask, progress, trial_s
    (a trial's stated cost), source_sha256 (recorded in the plan), say (the lines said)."""
    from SALib.analyze import morris as morris_analyze
    from SALib.analyze import sobol as sobol_analyze

    kw = _defaults(kwargs)
    plan, X, points, runner = _setup(protocol, out, **kw)
    levels, sobol, sobol_n, sample_seed = (
        kw["levels"],
        kw["sobol"],
        kw["sobol_n"],
        kw["sample_seed"],
    )
    space = plan["assumptions"]
    problem = _problem(space)
    names = problem["names"]
    total = plan["total_trials"]
    t0 = time.perf_counter()
    ys = runner.run(points, "Morris")
    nominal, ys = ys[0], ys[1:]
    morris = {}
    for a, b in CONTRASTS:
        for m in MEASURES:
            o = output_name(f"{a} - {b}", m)
            Y = np.array([y[o] for y in ys])
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                # one trajectory has no sigma (nan, reported as none), no warning said
                warnings.simplefilter("ignore", RuntimeWarning)
                r = morris_analyze.analyze(
                    problem, X, Y, conf_level=0.95, num_resamples=1000, num_levels=levels,
                    seed=sample_seed,
                )  # fmt: skip
            morris[o] = {
                nm: {
                    "mu_star": _clean(r["mu_star"][i]),
                    "mu_star_ci95": _clean(r["mu_star_conf"][i]),
                    "mu": _clean(r["mu"][i]),
                    "sigma": _clean(r["sigma"][i]),
                }
                for i, nm in enumerate(names)
            }
    all_y = list(ys)
    sobol_doc = None
    if sobol:
        chosen = top_assumptions(morris, sobol)
        sub = [a for a in space if a["name"] in chosen]
        S = sobol_points(sub, sobol_n, sample_seed)
        sy = runner.run([_point([a["name"] for a in sub], row) for row in S], "Sobol")
        all_y += sy
        sobol_doc = {"assumptions": [a["name"] for a in sub], "n": sobol_n, "outputs": {}}
        for o in morris:
            r = sobol_analyze.analyze(
                _problem(sub), np.array([y[o] for y in sy]), calc_second_order=False,
                num_resamples=1000, conf_level=0.95, seed=sample_seed,
            )  # fmt: skip
            sobol_doc["outputs"][o] = {
                a["name"]: {
                    "S1": _clean(r["S1"][i]),
                    "S1_ci95": _clean(r["S1_conf"][i]),
                    "ST": _clean(r["ST"][i]),
                    "ST_ci95": _clean(r["ST_conf"][i]),
                }
                for i, a in enumerate(sub)
            }
    return {
        **plan,
        "conditions": list(CONDITIONS),
        "outputs": [output_name(c, m) for c, m in OUTPUTS],
        "nominal": nominal,
        "morris": morris,
        "sobol": sobol_doc,
        "sign_shares": {
            o: _sign_shares([y[o] for y in all_y + [nominal]], nominal[o]) for o in nominal
        },
        "points": {"morris": [dict(zip(names, map(float, row))) for row in X], "outputs": ys},
        "trials": {"total": total, "ran_now": runner.ran, "reused": runner.reused},
        "wall_s": time.perf_counter() - t0,
    }


def rests_on(result: dict, output: str, k: int = 3) -> list[str]:
    """The assumptions an output rests on: its k of largest mu*."""
    per = result["morris"][output]
    return sorted(per, key=lambda n: -(per[n]["mu_star"] or 0.0))[:k]


def _ci(x, h) -> str:
    return "—" if x is None else (f"{x:.2f}" if h is None else f"{x:.2f} ± {h:.2f}")


def render(result: dict, figure_href: str) -> str:
    """The map as Markdown: sign shares, then each output's indices, the figure."""
    r = result
    lines = [
        f"Robustness map of {r['protocol']} (protocol sha256 {r['protocol_sha256'][:12]}): "
        f"{len(r['assumptions'])} assumptions over their ranges, Morris {r['trajectories']} "
        f"trajectories on {r['levels']} levels, {r['people']} pilot people (seed "
        f"{r['pilot_seed']}) with common random numbers at every point, "
        f"{r['trials']['total']} trials"
        + (f", settings {', '.join(f'{k}={v}' for k, v in r['set'].items())}" if r["set"] else "")
        + ". A point's output is the mean paired difference over the people (above 0: the "
        "first robot has more of it; in task time, less is better).",
        "",
        "| difference | at the protocol's values | points | above 0 | below 0 | keeps that sign "
        "| rests on (largest mu*) |",
        "|---|---|---|---|---|---|---|",
    ]
    for o, s in r["sign_shares"].items():
        lines.append(
            f"| {o} | {s['nominal']:+.2f} | {s['points']} | {s['above_0']:.0%} | "
            f"{s['below_0']:.0%} | {s['keeps_nominal_sign']:.0%} | "
            f"{', '.join(rests_on(r, o))} |"
        )
    for o, per in r["morris"].items():
        so = (r["sobol"] or {}).get("outputs", {}).get(o, {})
        lines += [
            "",
            f"**{o}**: Morris mu* (± its 95 % CI), mu, sigma"
            + ("; Sobol S1, ST (± 95 % CI)" if so else ""),
            "",
            "| assumption | mu* | mu | sigma |" + (" S1 | ST |" if so else ""),
            "|---|---|---|---|" + ("---|---|" if so else ""),
        ]
        for nm in sorted(per, key=lambda n: -(per[n]["mu_star"] or 0.0)):
            v = per[nm]
            row = (
                f"| {nm} | {_ci(v['mu_star'], v['mu_star_ci95'])} | {_ci(v['mu'], None)} | "
                f"{_ci(v['sigma'], None)} |"
            )
            if so:
                s = so.get(nm)
                row += (
                    f" {_ci(s['S1'], s['S1_ci95'])} | {_ci(s['ST'], s['ST_ci95'])} |"
                    if s
                    else " — | — |"
                )
            lines.append(row)
    lines += ["", f"![robustness map: mu* against sigma, and sign shares]({figure_href})", ""]
    return "\n".join(lines)


def figure(result: dict, out: Path) -> None:
    """mu* against sigma per output (each assumption a labelled point), and a bar per output of
    the share of points above and below 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outs = result["outputs"]
    fig = plt.figure(figsize=(15, 11))
    grid = fig.add_gridspec(3, 3, height_ratios=[1, 1, 0.8])
    for i, o in enumerate(outs):
        contrast, measure = divmod(i, 2)
        ax = fig.add_subplot(grid[measure, contrast])
        per = result["morris"][o]
        mu = np.array([per[n]["mu_star"] or 0.0 for n in per])
        sd = np.array([per[n]["sigma"] or 0.0 for n in per])
        err = np.array([per[n]["mu_star_ci95"] or 0.0 for n in per])
        ax.errorbar(mu, sd, xerr=err, fmt="o", ms=4, capsize=2, color="tab:blue", ecolor="0.7")
        lim = max(mu.max(), sd.max(), 1e-9) * 1.15
        ax.plot([0, lim], [0, lim], color="0.8", lw=0.8, ls="--")  # sigma = mu*
        for nm, x, y in zip(per, mu, sd):
            if x >= 0.15 * mu.max():  # the ones that matter, named
                ax.annotate(nm, (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlim(0, lim)
        ax.set_ylim(0, lim)
        unit = "reward" if measure == 0 else "s"
        ax.set_title(o, fontsize=9)
        ax.set_xlabel(f"mu* ({unit})", fontsize=8)
        ax.set_ylabel(f"sigma ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    ax = fig.add_subplot(grid[2, :])
    shares = result["sign_shares"]
    ys = np.arange(len(outs))[::-1]
    # coloured by what the sign means: more reward is better for the first robot, more time worse
    time_ = np.array([o.endswith("[task_time_s]") for o in outs])
    above = np.array([shares[o]["above_0"] for o in outs])
    below = np.array([shares[o]["below_0"] for o in outs])
    better, worse = np.where(time_, below, above), np.where(time_, above, below)
    ax.barh(ys, better, color="tab:green", label="the first robot better")
    ax.barh(ys, worse, left=better, color="tab:red", label="the first robot worse")
    ax.barh(ys, 1 - better - worse, left=better + worse, color="0.85", label="no difference")
    for y, o, b in zip(ys, outs, better):
        ax.text(0.005, y, f"{b:.0%}", va="center", fontsize=8, color="w")
        ax.text(1.01, y, f"at the protocol's values: {shares[o]['nominal']:+.1f}", va="center",
                fontsize=8)  # fmt: skip
    ax.set_yticks(ys, outs, fontsize=8)
    ax.set_xlim(0, 1)
    ax.set_xlabel(
        f"share of the {shares[outs[0]]['points']} sampled points of the assumption space "
        "(Morris's, Sobol's and the protocol's own)",
        fontsize=8,
    )
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=3)
    fig.suptitle(
        f"{result['protocol']}: what each difference rests on (Morris, {result['people']} pilot "
        f"people, {result['trials']['total']} trials). Top: mu* (importance) against sigma "
        "(interaction); bottom: in how much of the assumption space each difference keeps its "
        "sign",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def write(result: dict, out: Path) -> dict[str, Path]:
    """OUT/robustness.json, .md and .png."""
    out = Path(out)
    paths = {k: out / f"robustness.{k}" for k in ("json", "md", "png")}
    figure(result, paths["png"])
    write_text(paths["json"], json.dumps(result, indent=2) + "\n")
    write_text(paths["md"], render(result, paths["png"].name))
    return paths
