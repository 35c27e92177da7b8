"""`sweep`: where CommPlan's advantage holds, and where it vanishes, as settings change.

    result = run_sweep(load_protocol("hri2020"), [("population.listen_slowdown", [0, 0.3, 0.6])],
                       trials=30, workers=2)

At every point of the grid over the `--set` lists (protocol.with_overrides: a population parameter
becomes a fixed value, `population.preset` a preset, `planner.X` a planner setting), the pilot
population's people k = 1..trials (the protocol's `[pilot]` seed, never the study's participants:
settings are tuned here) each do one trial of Silent, Hand-crafted and CommPlan with one seed
(`seeds.benchmark_seed(pilot seed, k)`): paired trials with common random numbers. Per point:
each condition's mean shared reward, SE and messages per trial by type, and the paired differences
CommPlan - Silent and CommPlan - Hand-crafted with 95 % t confidence intervals. `figure` draws the
differences against the first swept setting, one line per combination of the others.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import OrderedDict
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np
from scipy import stats

from commplan_study import seeds
from commplan_study.assembly import assemble
from commplan_study.benchmarks.counted import CONFLICTS, counted_trial
from commplan_study.design.protocol import Protocol, parse_protocol, with_overrides
from commplan_study.design.sealed import check_unsealed
from commplan_study.errors import BadInput
from commplan_study.runner.executors import executor, stop_workers
from commplan_study.runner.study import trial_progress

CONDITIONS = ("Silent", "Hand-crafted", "CommPlan")
# the paired differences of shared reward a sweep reports: H1, H2, and what the rules' messages
# buy over silence (the robustness of H2 rests on it)
CONTRASTS = (("CommPlan", "Silent"), ("CommPlan", "Hand-crafted"), ("Hand-crafted", "Silent"))


def grid(sets: list[tuple[str, list]]) -> list[dict]:
    """Every combination of the swept values, the first setting varying slowest."""
    keys = [k for k, _ in sets]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise BadInput(f"{', '.join(dup)} set twice; give each setting once", field="set")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in sets))]


def mean_ci(x, level: float = 0.95) -> dict:
    """Mean, SE and the t confidence interval of a sample (paired differences)."""
    x = np.asarray(x, dtype=float)
    n = x.size
    m = float(x.mean())
    se = float(x.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan")
    h = float(stats.t.ppf(0.5 + level / 2, n - 1) * se) if n > 1 else float("nan")
    return {"n": int(n), "mean": m, "se": se, "ci95": [m - h, m + h]}


# a worker's protocols and robots of the latest points: a robot is built once per point, not per
# trial, and a long run (tune's candidates) does not keep every one it met
_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 24


def _cached(key, make):
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    value = _CACHE[key] = make()
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


def _trial(raw: bytes, path: str, overrides: dict, condition: str, k: int) -> dict:
    """One paired trial (worker side): pilot person k at one grid point. Condition `pace`: her
    own pace, the robot parked at home (`Domain.her_own_pace`)."""
    key = (raw, json.dumps(overrides, sort_keys=True))
    proto = _cached(key, lambda: with_overrides(parse_protocol(raw, path), overrides))
    a = assemble(proto)
    task, cm = a.task, a.comm
    pilot = proto.settings.pilot.seed
    # the true mirror (the robot's complete model of her, `Domain.mirror_human`), else person k
    human = a.domain.mirror_human(proto, task, cm, a.settings)
    if human is None:
        human = a.simulated_human(a.person(pilot, k))
    if condition == PACE:  # None: the domain's person has no pace of her own
        return {
            "steps": a.domain.her_own_pace(
                task, cm, human, seeds.benchmark_seed(pilot, k), proto.study.max_steps
            )
        }
    policy = _cached((key, condition), lambda: a.robot(condition))
    summary, wall, by_type, conflicts = counted_trial(
        task,
        cm,
        policy,
        human,
        seeds.benchmark_seed(pilot, k),
        proto.study.max_steps,
        make_env=a.domain.env,
        kind_of=a.domain.message_kinds(),
    )
    return {"summary": summary, "wall_s": wall, "by_type": by_type, "conflicts": conflicts}


PACE = "pace"  # the parked robot: her own pace, the floor of every condition's task time


def headroom(rows: dict, pace: dict) -> dict:
    """What is left for a robot to win: her own pace (steps, the robot parked), each condition's
    steps above it (mean, 95 % CI over the paired people) and its conflicts per trial."""
    people = sorted(set(pace).intersection(*(set(r) for r in rows.values())))
    floor = np.array([pace[k]["steps"] for k in people], float)
    out = {
        "n": len(people),
        "pace_steps": float(floor.mean()) if people else float("nan"),
        "conditions": {},
    }
    for c, r in rows.items():
        steps = np.array([r[k]["summary"]["steps"] for k in people], float)
        out["conditions"][c] = {
            "steps": float(steps.mean()),
            "above_pace": mean_ci(steps - floor),
            **{
                name: float(np.mean([r[k]["conflicts"][name] for k in people]))
                for name in CONFLICTS
            },
        }
    return out


def contrasts(conditions) -> list[tuple[str, str]]:
    """The paired differences a sweep of these conditions reports (CONTRASTS whose both sides ran)."""
    return [(a, b) for a, b in CONTRASTS if a in conditions and b in conditions]


def _point_figures(rows: dict) -> dict:
    """rows[condition][k] -> the point's per-condition figures, paired contrasts and headroom
    (rows[PACE]: her own pace)."""
    pace = rows.pop(PACE, None)
    people = sorted(set.intersection(*(set(r) for r in rows.values())))
    reward = {c: np.array([rows[c][k]["summary"]["shared_reward"] for k in people]) for c in rows}
    # each person's reward per condition, in `people`'s order: another run of the same pilot
    # people (their seeds and parameters are the same) pairs with these trial for trial
    out = {
        "conditions": {},
        "contrasts": {},
        "people": people,
        "rewards": {c: reward[c].tolist() for c in rows},
    }
    for c in rows:
        r = [rows[c][k] for k in people]
        out["conditions"][c] = {
            **{k: v for k, v in mean_ci(reward[c]).items() if k != "ci95"},
            "completed": int(sum(x["summary"]["completed"] for x in r)),
            "task_time_s": float(np.mean([x["summary"]["task_time_s"] for x in r])),
            "messages_per_trial": float(np.mean([x["summary"]["n_robot_comm"] for x in r])),
            "messages_by_type": {
                t: float(np.mean([x["by_type"][t] for x in r])) for t in r[0]["by_type"]
            },
        }
    for a, b in contrasts(rows):
        out["contrasts"][f"{a} - {b}"] = mean_ci(reward[a] - reward[b])
    if pace is not None and all(v["steps"] is not None for v in pace.values()):
        out["headroom"] = headroom(rows, pace)
    return out


def run_sweep(
    protocol: Protocol,
    sets: list[tuple[str, list]],
    *,
    trials: int | None = None,
    workers: int = 1,
    conditions=CONDITIONS,
    progress: bool = True,
    pace: bool = True,
    need_contrast: bool = True,
    dask: str | None = None,
) -> dict:
    """The `sweep --json` document (module doc). `conditions`: CommPlan and at least one of the
    others (a sweep of the search effort needs only CommPlan and Silent), or, for `headroom`,
    any of them. `pace`: also her own pace, for every point's headroom."""
    conditions = [c for c in CONDITIONS if c in conditions]
    if need_contrast and ("CommPlan" not in conditions or len(conditions) < 2):
        raise BadInput(
            "expected CommPlan and at least one of Silent, Hand-crafted", field="conditions"
        )
    if not conditions:
        raise BadInput(f"expected some of {', '.join(CONDITIONS)}", field="conditions")
    points = grid(sets)
    for p in points:  # every point validated before any trial runs
        check_unsealed(protocol, with_overrides(protocol, p).settings.pilot.seed, "set")
    n = trials or protocol.settings.pilot.participants
    if n < 2:  # a paired difference's SE and confidence interval need two people
        raise BadInput("expected at least 2 paired trials per point", field="trials", value=n)
    run = conditions + [PACE] * pace
    jobs = [(i, c, k) for i, _ in enumerate(points) for k in range(1, n + 1) for c in run]
    rows = [{c: {} for c in run} for _ in points]
    args = (protocol.raw, str(protocol.path))

    with trial_progress(progress, len(jobs), 0, first_run=protocol.domain.first_run_work()) as bar:

        def record(i, c, k, res):
            rows[i][c][k] = res
            if bar is not None:
                bar.advance(bar.task_ids[0])

        # in process, a process pool or a Dask cluster (runner.executors); each worker builds
        # the task tables once, on its first trial
        with executor(workers, dask) as (ex, _):
            try:
                futs = {ex.submit(_trial, *args, points[i], c, k): (i, c, k) for i, c, k in jobs}
                for f in as_completed(futs):
                    record(*futs[f], f.result())
            except KeyboardInterrupt:
                stop_workers(ex)
                raise
    return {
        "protocol": protocol.study.name,
        "pilot_seed": protocol.settings.pilot.seed,
        "trials": n,
        "settings": [k for k, _ in sets],
        "conditions": conditions,
        "points": [{"set": p, **_point_figures(r)} for p, r in zip(points, rows)],
    }


def figure(result: dict, out: Path) -> None:
    """Each paired difference (CONTRASTS, 95 % CI) against the first swept setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first, rest = result["settings"][0], result["settings"][1:]
    groups: dict = {}
    for p in result["points"]:
        groups.setdefault(tuple(p["set"][k] for k in rest), []).append(p)
    pairs = contrasts(result["conditions"])
    fig, axes = plt.subplots(
        1, len(pairs), figsize=(5.5 * len(pairs), 4), sharey=True, squeeze=False
    )
    for ax, (a, b) in zip(axes[0], pairs):
        name = f"{a} - {b}"
        for j, (others, pts) in enumerate(sorted(groups.items(), key=lambda g: str(g[0]))):
            xs = [p["set"][first] for p in pts]
            numeric = all(isinstance(x, (int, float)) for x in xs)
            pos = np.array(xs, float) if numeric else np.arange(len(xs))
            log = numeric and pos.min() > 0 and pos.max() >= 10 * pos.min()  # e.g. search effort
            shift = (j - (len(groups) - 1) / 2) * 0.01  # side by side, not on top of each other
            pos = (
                pos * np.exp(shift * np.log(pos.max() / pos.min()))
                if log
                else pos + shift * (np.ptp(pos) or 1)
            )
            if log:
                ax.set_xscale("log")
                ax.set_xticks(xs, [str(x) for x in xs])
                ax.minorticks_off()
            c = [p["contrasts"][name] for p in pts]
            m = np.array([x["mean"] for x in c])
            err = np.array(
                [[x["mean"] - x["ci95"][0] for x in c], [x["ci95"][1] - x["mean"] for x in c]]
            )
            label = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in zip(rest, others)) or None
            ax.errorbar(pos, m, yerr=err, marker="o", capsize=3, label=label)
            if not numeric:
                ax.set_xticks(pos, [str(x) for x in xs])
        ax.axhline(0, color="grey", lw=0.8)
        ax.set_title(f"{name} (shared reward, 95 % CI)")
        ax.set_xlabel(first)
        if label:
            ax.legend(fontsize=8)
    axes[0][0].set_ylabel("paired difference in shared reward")
    fig.suptitle(
        f"{result['protocol']}: pilot population (seed {result['pilot_seed']}), "
        f"{result['trials']} paired trials per point\nabove 0: the first robot of a difference "
        "does better",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def format_ci(c: dict) -> str:
    return f"{c['mean']:+.1f} [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}]"


def format_condition(c: dict) -> str:
    kinds = "/".join(f"{v:.1f}" for v in c["messages_by_type"].values())
    return f"{c['mean']:.1f} ± {c['se']:.1f}; {c['messages_per_trial']:.1f} msg ({kinds})"


def render(result: dict, figure_href: str) -> str:
    """A sweep's result as Markdown: one row per point, the figure below (`sweep --update-readme`)."""
    cs = result["conditions"]
    pairs = [f"{a} - {b}" for a, b in contrasts(cs)]
    lines = [
        f"Generated by `{result['command']}`: protocol {result['protocol']}, pilot population "
        f"(seed {result['pilot_seed']}, not the study's participants), {result['trials']} "
        f"paired trials per point (one person, one seed, every condition). Shared reward mean "
        f"± SE and robot messages per trial (command/inform/ask); paired differences with "
        f"95 % t confidence intervals (above 0: the first robot of a difference does better).",
        "",
        "| " + " | ".join(["setting", *cs, *pairs]) + " |",
        "|" + "---|" * (1 + len(cs) + len(pairs)),
    ]
    for p in result["points"]:
        where = ", ".join(f"{k.split('.', 1)[1]} = {v}" for k, v in p["set"].items())
        lines.append(
            "| "
            + " | ".join(
                [
                    where,
                    *(format_condition(p["conditions"][c]) for c in cs),
                    *(format_ci(p["contrasts"][n]) for n in pairs),
                ]
            )
            + " |"
        )
    for p in result["points"]:
        if "headroom" in p:
            where = ", ".join(f"{k.split('.', 1)[1]} = {v}" for k, v in p["set"].items())
            lines += [
                "",
                f"**{where or 'the protocol as written'}**: " + render_headroom(p["headroom"])[0],
                *render_headroom(p["headroom"])[1:],
            ]
    lines += ["", f"![{', '.join(result['settings'])}: paired differences]({figure_href})", ""]
    return "\n".join(lines)


def render_headroom(h: dict) -> list[str]:
    """The headroom table (sweep.headroom) as Markdown lines."""
    lines = [
        f"Headroom on {h['n']} paired people: her own pace (the robot parked at home) "
        f"{h['pace_steps']:.1f} steps ({h['pace_steps'] * 0.3:.1f} s at 0.3 s a step); each "
        f"condition's steps above it (mean [95 % t CI]) and conflicts per trial.",
        "",
        *headroom_rows(h["conditions"]),
    ]
    return lines


def headroom_rows(conditions: dict) -> list[str]:
    """The headroom table's header and one row per condition (a sweep point's and the results
    page's): steps, steps above her pace with the 95 % CI (n/a where none), conflicts a trial."""
    lines = [
        "| condition | steps | above her pace | collisions | safety stops | occlusion stops "
        "| commitment penalties |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, r in conditions.items():
        a = r["above_pace"]
        above = (
            "n/a" if a is None else f"{a['mean']:+.1f} [{a['ci95'][0]:+.1f}, {a['ci95'][1]:+.1f}]"
        )
        lines.append(
            f"| {c} | {r['steps']:.1f} | {above} | {r['collisions']:.2f} | "
            f"{r['safety_stops']:.1f} | {r['occlusion_stops']:.1f} | "
            f"{r['commitment_penalties']:.2f} |"
        )
    return lines


def readme_markers(name: str) -> tuple[str, str]:
    """The README lines between which `sweep --figure NAME.png --update-readme` writes its table."""
    return (
        f"<!-- sweep {name}: begin (written by `commplan-study sweep --update-readme`) -->",
        f"<!-- sweep {name}: end -->",
    )
