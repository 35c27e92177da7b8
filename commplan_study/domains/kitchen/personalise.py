"""`personalise` on the kitchen (`Kitchen.personalise_benchmark`): does the probe find who she is,
and does a robot that plans with it do better?

    result = run_personalise(load_protocol("hri2020-personal"), recovery=60, people=30)

Pilot people k = 1..max(recovery, people) of the protocol's `[pilot]` seed (never the study's
participants: ARCHITECTURE "Who the simulated people are") each do the probe: the training
condition's robot with `[robot.probe]`'s script (domains.kitchen.learning.personalise.ProbePolicy), logged to an
MCAP file, on their own seed (`seeds.trial_seed(pilot seed, k, PROBE)`). Her estimate is read
from that log alone (`domains.kitchen.learning.personalise.estimate`).

- Recovery: on the `recovery` people, the posterior mean and 90 % interval of p_c1, p_c2 and her
  preference against her true values (which only this report reads), and the share of intervals
  that hold the truth (coverage), with its Monte Carlo 95 % range (binomial) around 0.90.
- Comparison: the first `people` of them each do one trial of every robot with one seed
  (`seeds.benchmark_seed(pilot seed, k)`): paired trials with common random numbers. Silent and
  CommPlan plan with the protocol's model (the paper's robot), CommPlan-probe with her probe
  posterior, CommPlan-online with the typed model (planner.kitchen.typed_model: a person type in
  the belief, uniform prior), CommPlan-probe+online with the typed model whose prior is her
  probe's posterior over the types, Oracle-params with her true p_c1, p_c2, p_r, p_t, p_a and
  preference. Per robot its mean shared reward and messages per trial by kind, and the paired
  differences against Silent and against CommPlan, with 95 % t confidence intervals.
- Online recovery: a typed robot's posterior over her type at the end of its trial against her
  true p_c1 and preference; CommPlan-online also runs on the rest of the recovery's people, so
  its recovery has as many people as the probe's.

A personal model's parameters are rounded to `personalise.MODEL_STEP` (domains.kitchen.learning.personalise
`rounded`), as a study's are, so that people with the same rounded model share bound tables.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import as_completed
from pathlib import Path

import numpy as np
from scipy import stats

from commplan_study import seeds
from commplan_study.assembly import assemble
from commplan_study.benchmarks.counted import counted_trial
from commplan_study.benchmarks.sweep import mean_ci
from commplan_study.domains.kitchen.conditions import make_probe_policy
from commplan_study.design.protocol import Protocol, parse_protocol, with_overrides
from commplan_study.errors import BadInput
from commplan_study.files import write_text
from commplan_study.domains.kitchen.learning import personalise as P
from commplan_study.log import TrialLogWriter, read_trial
from commplan_study.runner.executors import executor, stop_workers
from commplan_study.runner.study import trial_progress
from commplan_study.trial.loop import run_trial, trial_metadata
from commplan_study.vocabulary import PERSONALISE_ROBOTS as ROBOTS
from commplan_study.vocabulary import PROBE
from planner.kitchen import comm
from planner.kitchen.typed_model import (
    TYPE_PARAMETERS,
    TypedHumanModel,
    histogram_summary,
    parameter_marginals,
)

# the robots whose model is hers alone, so its DESPOT bound tables are solved for her (about a
# minute each on this 2-core machine); the others share the protocol's or the nine types' tables
OWN_TABLES = ("CommPlan-probe", "Oracle-params")
# CommPlan with a personalised model: each the condition CommPlan, with the model of its kind
PERSONAL_COMMPLAN = {
    "CommPlan-probe": "probe",
    "CommPlan-online": "online",
    "CommPlan-probe+online": "probe+online",
}
CONTRASTS = (
    ("CommPlan", "Silent"),
    ("CommPlan-probe", "Silent"),
    ("CommPlan-online", "Silent"),
    ("CommPlan-probe+online", "Silent"),
    ("Oracle-params", "Silent"),
    ("CommPlan-probe", "CommPlan"),
    ("CommPlan-online", "CommPlan"),
    ("CommPlan-probe+online", "CommPlan"),
    ("Oracle-params", "CommPlan"),
    ("Oracle-params", "CommPlan-probe"),
    ("Oracle-params", "CommPlan-online"),
)
RECOVERED = ("p_c1", "p_c2", "pref_l1")


def probe_seed(pilot_seed: int, k: int) -> int:
    return seeds.trial_seed(pilot_seed, k, PROBE)


_PROTOCOLS: dict = {}  # a worker's protocol of the latest run (parsed once, not per trial)


def _protocol(raw: bytes, path: str, overrides: dict) -> Protocol:
    key = (raw, tuple(sorted(overrides.items())))
    if key not in _PROTOCOLS:
        _PROTOCOLS.clear()
        _PROTOCOLS[key] = with_overrides(parse_protocol(raw, path), overrides)
    return _PROTOCOLS[key]


def _pilot_person(raw: bytes, path: str, overrides: dict, k: int):
    """(protocol, task, comm model, pilot seed, pilot person k's parameters, her simulated
    human) of a worker's trial."""
    proto = _protocol(raw, path, overrides)
    a = assemble(proto)
    pilot = proto.settings.pilot.seed
    person = a.person(pilot, k)
    return proto, a.task, a.comm, pilot, person, a.simulated_human(person)


def _probe_trial(raw: bytes, path: str, overrides: dict, k: int, log_path: str) -> dict:
    """Pilot person k's probe (worker side), logged to `log_path`; her estimate read back from
    the log alone, and (for the report only) her true parameters."""
    proto, task, cm, pilot, person, human = _pilot_person(raw, path, overrides, k)
    policy = make_probe_policy(
        proto.study.training_condition,
        task,
        cm,
        proto.domain.robot_settings(proto),
        P.protocol_probe(proto),
        model_path=proto.model_path(),
    )
    meta = trial_metadata(
        condition=proto.study.training_condition,
        seed=probe_seed(pilot, k),
        task=task,
        comm_model=cm,
        human=human,
        study=f"{proto.study.name}-pilot",
        participant=f"P{k:02d}",
        training=True,
        protocol_sha256=proto.sha256,
        planner_settings=proto.domain.robot_settings(proto).record(),
    )
    writer = TrialLogWriter(log_path, meta)
    summary = run_trial(
        task,
        cm,
        policy,
        human,
        probe_seed(pilot, k),
        writer=writer,
        max_steps=proto.study.max_steps,
    )
    est = P.estimate(
        read_trial(log_path).records, task, P.protocol_priors(proto), P.protocol_probe(proto)
    )
    true = {n: float(getattr(person, n)) for n in (*P.ESTIMATED, "p_a")}
    return {
        "k": k,
        "log": log_path,
        "summary": summary,
        "estimate": est.record(),
        "chosen": list(est.chosen),
        "true": true,
    }


def _robot_trial(raw: bytes, path: str, overrides: dict, robot: str, k: int, personal) -> dict:
    """One paired trial of `robot` with pilot person k (worker side); `personal`: the model
    record (domains.kitchen.learning.personalise.personal_record, online_record) of CommPlan-probe,
    CommPlan-probe+online and Oracle-params. A typed model's robot also reports its posterior
    over her type at the trial's end, against her true p_c1 and preference."""
    proto, task, cm, pilot, person, human = _pilot_person(raw, path, overrides, k)
    settings = proto.domain.robot_settings(proto)
    kind = PERSONAL_COMMPLAN.get(robot, "none")
    model = P.robot_human_model(kind, task, cm, settings.human_model, personal, proto.model_path())
    policy = assemble(proto).robot(
        "CommPlan" if robot in PERSONAL_COMMPLAN else robot, human_model=model
    )
    summary, wall, by_type, conflicts = counted_trial(
        task, cm, policy, human, seeds.benchmark_seed(pilot, k), proto.study.max_steps
    )
    out = {"summary": summary, "wall_s": wall, "by_type": by_type, "conflicts": conflicts}
    if isinstance(model, TypedHumanModel):
        prior = parameter_marginals(model.theta_record(model.b_x0)["types"], model.prior)
        out["theta"] = {
            "k": k,
            "prior": [float(v) for v in model.prior],
            "p": [float(v) for v in model.theta_posterior(policy.belief)],
            **{
                name: {
                    "true": float(getattr(person, name)),
                    **histogram_summary(grid, probs),
                    "prior_mean": histogram_summary(*prior[name])["mean"],
                }
                for name, (grid, probs) in model.parameter_posterior(policy.belief).items()
            },
        }
    return out


def coverage(hits: int, n: int, level: float = P.LEVEL) -> dict:
    """The share of intervals that hold the truth and the range a calibrated posterior gives it
    in 95 % of such recoveries (binomial(n, level))."""
    lo, hi = stats.binom.ppf([0.025, 0.975], n, level) / n if n else (math.nan, math.nan)
    return {"n": n, "hits": hits, "coverage": hits / n if n else math.nan, "mc95": [lo, hi]}


def recovery(probes: list[dict]) -> dict:
    """Estimated against true, per parameter: coverage of the 90 % intervals, the mean absolute
    error of the posterior mean and of the prior mean (what the robot knew before the probe)."""
    out = {}
    for name in (*RECOVERED, "p_r", "p_t"):
        t = np.array([p["true"][name] for p in probes])
        post = [p["estimate"]["posterior"][name] for p in probes]
        m = np.array([x["mean"] for x in post])
        hits = int(sum(x["low"] <= v <= x["high"] for x, v in zip(post, t)))
        prior = probes[0]["estimate"]["priors"][name]
        out[name] = {
            **coverage(hits, len(t)),
            "mae_posterior": float(np.abs(m - t).mean()),
            "mae_prior": float(np.abs(prior[0] / sum(prior) - t).mean()),
            "corr": (
                float(np.corrcoef(m, t)[0, 1])
                if len(t) > 2 and np.ptp(m) > 0 and np.ptp(t) > 0
                else math.nan
            ),
            "mean_width": float(np.mean([x["high"] - x["low"] for x in post])),
        }
    return out


def online_recovery(thetas: list[dict]) -> dict:
    """The typed model's posterior over her type at the end of a trial (`_robot_trial`'s
    `theta`), per type parameter, against her truth: the coverage of its 90 % interval (the grid
    read as a histogram, planner.kitchen.typed_model.histogram_summary) and the mean absolute
    error of its mean and of the prior's."""
    out = {}
    for name in TYPE_PARAMETERS:
        t = np.array([x[name]["true"] for x in thetas])
        m = np.array([x[name]["mean"] for x in thetas])
        hits = int(sum(x[name]["lo"] <= x[name]["true"] <= x[name]["hi"] for x in thetas))
        prior = np.array([x[name]["prior_mean"] for x in thetas])
        out[name] = {
            **coverage(hits, len(t)),
            "mae_posterior": float(np.abs(m - t).mean()),
            "mae_prior": float(np.abs(prior - t).mean()),
            "corr": (
                float(np.corrcoef(m, t)[0, 1])
                if len(t) > 2 and np.ptp(m) > 0 and np.ptp(t) > 0
                else math.nan
            ),
            "mean_width": float(np.mean([x[name]["hi"] - x[name]["lo"] for x in thetas])),
        }
    return {"people": len(thetas), "parameters": out, "rows": thetas}


def personal_models(probe: dict, base, step: float = P.MODEL_STEP) -> dict:
    """Her personal model records: from her probe's posterior means ("probe", rounded as in a
    study: domains.kitchen.learning.personalise.rounded), from her probe's posterior over the online model's
    types ("probe+online") and from her true parameters ("oracle", rounded)."""
    est = probe["estimate"]
    means = P.rounded({k: v["mean"] for k, v in est["posterior"].items()}, step)
    true = P.rounded(probe["true"], step)
    priors = P.Priors.from_record(est["priors"])
    return {
        "CommPlan-probe": P.personal_record("probe", means, base, estimate=est),
        "CommPlan-probe+online": P.online_record(probe["chosen"], priors, base, estimate=est),
        "Oracle-params": P.personal_record("oracle", true, base),
    }


def run_personalise(
    protocol: Protocol,
    *,
    recovery_people: int = 60,
    people: int = 30,
    overrides: dict | None = None,
    robots=ROBOTS,
    own_tables_people: int | None = None,
    workers: int = 1,
    logs: Path,
    progress: bool = True,
) -> dict:
    """The `personalise --json` document (module doc); probe logs are written under `logs`."""
    overrides = dict(overrides or {})
    proto = with_overrides(protocol, overrides) if overrides else protocol
    if people == 0:
        robots = []
    if robots and people < 2:
        raise BadInput("expected at least 2 paired people", field="people", value=people)
    robots = [r for r in ROBOTS if r in robots]
    n_probe = max(recovery_people, people if robots else 0)
    logs = Path(logs)
    logs.mkdir(parents=True, exist_ok=True)
    args = (protocol.raw, str(protocol.path), overrides)
    pilot = proto.settings.pilot.seed
    probes: dict[int, dict] = {}
    rows: dict[str, dict[int, dict]] = {r: {} for r in robots}
    base = proto.domain.robot_settings(proto).human_model
    done = _Done(logs.parent / "trials", proto.sha256)
    for k in range(1, n_probe + 1):  # a probe logged by an earlier run is read, not rerun
        found = _logged_probe(proto, k, logs / f"probe-P{k:02d}.mcap")
        if found is not None:
            probes[k] = found
    with executor(workers, None) as (ex, _):
        try:
            todo = [k for k in range(1, n_probe + 1) if k not in probes]
            with trial_progress(
                progress and bool(todo), len(todo), 0, first_run=proto.domain.first_run_work()
            ) as bar:

                def probed(f, k):
                    # kept as it ends (in process: at submit), so the bar moves with one worker
                    if f.exception() is None:
                        probes[k] = f.result()
                        if bar is not None:
                            bar.advance(bar.task_ids[0])

                futs = []
                for k in todo:
                    f = ex.submit(_probe_trial, *args, k, str(logs / f"probe-P{k:02d}.mcap"))
                    f.add_done_callback(lambda f, k=k: probed(f, k))
                    futs.append(f)
                for f in as_completed(futs):
                    f.result()  # a probe's error, raised here
            # the paired trials person by person (a part run keeps whole people), then the
            # online robot on the rest of the recovery's people (its end-of-trial posterior)
            # the robots that share their bound tables first, person by person (a part run
            # keeps whole people of them); then those whose model needs tables of its own (a
            # minute or more each), on the first `own_tables_people`; then the online robot on
            # the rest of the recovery's people (its end-of-trial posterior)
            shared = [r for r in robots if r not in OWN_TABLES]
            own = [r for r in robots if r in OWN_TABLES]
            n_own = people if own_tables_people is None else min(own_tables_people, people)
            paired = [(k, r) for k in range(1, people + 1) for r in shared]
            paired += [(k, r) for k in range(1, n_own + 1) for r in own]
            online = [
                (k, "CommPlan-online")
                for k in range(people + 1, recovery_people + 1)
                if "CommPlan-online" in robots
            ]
            jobs = []
            for k, r in paired + online:
                pm = personal_models(probes[k], base).get(r)
                res = done.get(r, k, pm)
                if res is None:
                    jobs.append((r, k, pm))
                else:
                    rows[r][k] = res
            with trial_progress(progress and bool(jobs), len(jobs), 0) as bar:

                def keep(f, r, k, pm):
                    # each trial kept as it ends (in process: at once), so that a run
                    # stopped part way keeps what it finished
                    if f.exception() is None:
                        rows[r][k] = done.put(r, k, pm, f.result())
                        if bar is not None:
                            bar.advance(bar.task_ids[0])

                futs = []
                for r, k, pm in jobs:
                    f = ex.submit(_robot_trial, *args, r, k, pm)
                    f.add_done_callback(lambda f, r=r, k=k, pm=pm: keep(f, r, k, pm))
                    futs.append(f)
                for f in as_completed(futs):
                    f.result()  # a trial's error, raised here
        except KeyboardInterrupt:
            stop_workers(ex)
            raise
    ordered = [probes[k] for k in sorted(probes)]
    rec = recovery(ordered[:recovery_people]) if recovery_people else {}
    compare = _compare({r: {k: v for k, v in rows[r].items() if k <= people} for r in rows})
    typed = {
        r: [rows[r][k]["theta"] for k in sorted(rows[r]) if "theta" in rows[r][k]] for r in rows
    }
    budget = proto.settings.planner
    return {
        "protocol": protocol.study.name,
        "overrides": overrides,
        "pilot_seed": pilot,
        "planner": {
            "K": budget.scenarios,
            "D": budget.depth,
            "trials": budget.budget.trials,
            "time_s": budget.budget.time_s,
        },
        "probe": {
            "script": P.protocol_probe(proto).record(),
            "priors": P.protocol_priors(proto).record(),
            "condition": proto.study.training_condition,
        },
        "model_step": P.MODEL_STEP,
        "recovery": {"people": recovery_people, "parameters": rec},
        "people": [
            {
                "k": p["k"],
                "true": p["true"],
                "posterior": p["estimate"]["posterior"],
                "counts": p["estimate"]["counts"],
                "probe_steps": p["summary"]["steps"],
            }
            for p in ordered
        ],
        "comparison": {
            "people": people if robots else 0,
            "own_tables_people": n_own if robots else 0,
            **compare,
        },
        "online_recovery": {r: online_recovery(t) for r, t in typed.items() if t},
    }


class _Done:
    """The paired trials an earlier run of the same protocol finished (`OUT/trials/`, one JSON
    each, keyed by the protocol's sha256 with its overrides, the robot, the person and her
    model's sha256): a long comparison is run in parts, each part's trials kept."""

    def __init__(self, folder: Path, protocol_sha256: str):
        self.folder, self.sha = Path(folder), protocol_sha256

    def _path(self, robot: str, k: int, personal) -> Path:
        model = "shared" if personal is None else personal["sha256"][:16]
        return self.folder / f"{self.sha[:16]}-{robot}-P{k:02d}-{model}.json"

    def get(self, robot: str, k: int, personal):
        path = self._path(robot, k, personal)
        return json.loads(path.read_text()) if path.is_file() else None

    def put(self, robot: str, k: int, personal, result: dict) -> dict:
        self.folder.mkdir(parents=True, exist_ok=True)
        write_text(self._path(robot, k, personal), json.dumps(result) + "\n")
        return result


def _logged_probe(proto: Protocol, k: int, path: Path) -> dict | None:
    """Pilot person k's probe from its log, if an earlier run wrote it complete with this
    protocol and seed; her estimate read from the log again."""
    if not path.is_file():
        return None
    try:
        log = read_trial(path)
    except BadInput:
        return None
    meta = log.metadata
    pilot = proto.settings.pilot.seed
    if not (
        log.complete
        and meta.get("seed") == probe_seed(pilot, k)
        and meta.get("protocol_sha256") == proto.sha256
    ):
        return None
    a = assemble(proto)
    task, person = a.task, a.person(pilot, k)
    est = P.estimate(log.records, task, P.protocol_priors(proto), P.protocol_probe(proto))
    true = {n: float(getattr(person, n)) for n in (*P.ESTIMATED, "p_a")}
    return {
        "k": k,
        "log": str(path),
        "summary": log.summary,
        "estimate": est.record(),
        "chosen": list(est.chosen),
        "true": true,
    }


def _compare(rows: dict) -> dict:
    """Each robot over the people it ran; each paired difference over the people both ran."""
    if not rows:
        return {}
    out = {"robots": {}, "contrasts": {}}
    for r in rows:
        xs = [rows[r][k] for k in sorted(rows[r])]
        out["robots"][r] = {
            **{
                k: v
                for k, v in mean_ci([x["summary"]["shared_reward"] for x in xs]).items()
                if k != "ci95"
            },
            "completed": int(sum(x["summary"]["completed"] for x in xs)),
            "task_time_s": float(np.mean([x["summary"]["task_time_s"] for x in xs])),
            "messages_per_trial": float(np.mean([x["summary"]["n_robot_comm"] for x in xs])),
            "messages_by_type": {
                t: float(np.mean([x["by_type"][t] for x in xs])) for t in comm.MESSAGE_KINDS
            },
            "wall_s_per_trial": float(np.mean([x["wall_s"] for x in xs])),
        }
    for a, b in CONTRASTS:
        if a in rows and b in rows:
            ks = sorted(set(rows[a]) & set(rows[b]))
            out["contrasts"][f"{a} - {b}"] = mean_ci(
                [
                    rows[a][k]["summary"]["shared_reward"] - rows[b][k]["summary"]["shared_reward"]
                    for k in ks
                ]
            )
    return out


def figures(result: dict, recovery_png: Path, compare_png: Path | None) -> None:
    """The recovery plot (posterior mean and 90 % interval against the truth, per parameter) and
    the comparison's paired differences (95 % CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    people = result["people"][: result["recovery"]["people"]]
    if not people:
        recovery_png = None
    if recovery_png is None:
        return _compare_figure(result, compare_png)
    online = result.get("online_recovery", {}).get("CommPlan-online")
    n_rows = 2 if online else 1
    fig, axes = plt.subplots(
        n_rows, len(RECOVERED), figsize=(4.2 * len(RECOVERED), 4.2 * n_rows), squeeze=False
    )
    for ax, name in zip(axes[0], RECOVERED):
        post = [p["posterior"][name] for p in people]
        _recovery_panel(
            ax,
            name,
            np.array([p["true"][name] for p in people]),
            np.array([x["mean"] for x in post]),
            np.array([x["low"] for x in post]),
            np.array([x["high"] for x in post]),
            result["recovery"]["parameters"][name],
        )
    axes[0, 0].set_ylabel("probe posterior mean (90 % interval)")
    axes[0, 0].legend(fontsize=8, loc="upper left")
    if online:
        for ax, name in zip(axes[1], RECOVERED):
            if name not in online["parameters"]:
                ax.axis("off")
                ax.text(0.5, 0.5, f"the online model's types\ndo not vary {name}", ha="center")
                continue
            rows = online["rows"]
            _recovery_panel(
                ax,
                name,
                np.array([x[name]["true"] for x in rows]),
                np.array([x[name]["mean"] for x in rows]),
                np.array([x[name]["lo"] for x in rows]),
                np.array([x[name]["hi"] for x in rows]),
                online["parameters"][name],
            )
        axes[1, 0].set_ylabel("CommPlan-online: posterior at the trial's end")
    fig.suptitle(
        f"{result['protocol']}: the probe's estimate on {len(people)} pilot people "
        f"(seed {result['pilot_seed']})"
        + (f"; the online posterior on {online['people']}" if online else ""),
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(recovery_png, dpi=110)
    plt.close(fig)
    _compare_figure(result, compare_png)


def _recovery_panel(ax, name, t, m, lo, hi, c) -> None:
    """Estimate (mean, interval) against the truth, those that hold it apart."""
    err = np.array([m - lo, hi - m])
    hit = (lo <= t) & (t <= hi)
    for sel, colour, label in ((hit, "tab:blue", "holds the truth"), (~hit, "tab:red", "misses")):
        ax.errorbar(
            t[sel], m[sel], yerr=err[:, sel], fmt="o", ms=3, lw=0.7, color=colour, label=label
        )
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
    ax.set_title(f"{name}: 90 % coverage {c['coverage']:.2f} (n {c['n']})", fontsize=10)
    ax.set_xlabel(f"true {name}")
    ax.set_xlim(-0.03, 1.03)  # a true 0 or 1 is drawn whole
    ax.set_ylim(0, 1)


def _compare_figure(result: dict, compare_png: Path | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if compare_png is None or not result["comparison"].get("contrasts"):
        return
    cs = result["comparison"]["contrasts"]
    names = list(cs)
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(names) + 1.8))
    y = np.arange(len(names))[::-1]
    m = np.array([cs[n]["mean"] for n in names])
    lo = np.array([cs[n]["ci95"][0] for n in names])
    hi = np.array([cs[n]["ci95"][1] for n in names])
    ax.errorbar(m, y, xerr=[m - lo, hi - m], fmt="o", capsize=3)
    ax.axvline(0, color="grey", lw=0.8)
    ax.set_yticks(y, [f"{n} (n {cs[n]['n']})" for n in names])
    ax.set_xlabel(
        "paired difference in shared reward (95 % t CI); right of 0: the first does better",
        fontsize=9,
    )
    ax.set_title(
        f"{result['protocol']}: {result['comparison']['people']} pilot people, one seed each,\n"
        f"K {result['planner']['K']}, D {result['planner']['D']}, "
        f"{result['planner']['trials']} DESPOT trials a decision",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(compare_png, dpi=110)
    plt.close(fig)


README_MARKERS = (
    "<!-- personalise: begin (written by `commplan-study personalise --update-readme`) -->",
    "<!-- personalise: end -->",
)


def _ci(c: dict) -> str:
    return f"{c['mean']:+.1f} [{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}]"


def render(result: dict, recovery_href: str, compare_href: str | None = None) -> str:
    """The result as Markdown (`personalise --update-readme`)."""
    rec = result["recovery"]
    pl = result["planner"]
    sc = result["probe"]["script"]
    lines = [
        f"Generated by `{result.get('command', 'commplan-study personalise')}`: protocol "
        f"{result['protocol']}, pilot population (seed {result['pilot_seed']}, not the study's "
        f"participants). The probe: the {result['probe']['condition']} robot with commands at "
        f"the pantry of meals {sc['commands']}, informs at meals {sc['informs']}, asks in meals "
        f"{sc['asks']}; priors (Beta a, b) {result['probe']['priors']}. Planner: K {pl['K']}, "
        f"D {pl['D']}, {pl['trials']} DESPOT trials a decision (a modest budget: the paper's "
        "robot at hri2020 searches 300).",
        "",
        f"**Recovery** on {rec['people']} people: the posterior's 90 % intervals against her "
        "true values (coverage, and the range a calibrated posterior gives it in 95 % of such "
        "samples), the mean absolute error of the posterior mean and of the prior mean.",
        "",
        "| parameter | coverage | MC 95 % range | mean width | MAE posterior | MAE prior | corr |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c in rec["parameters"].items():
        lines.append(
            f"| {name} | {c['coverage']:.2f} ({c['hits']}/{c['n']}) | "
            f"{c['mc95'][0]:.2f}-{c['mc95'][1]:.2f} | {c['mean_width']:.2f} | "
            f"{c['mae_posterior']:.3f} | {c['mae_prior']:.3f} | {c['corr']:.2f} |"
        )
    for robot, o in result.get("online_recovery", {}).items():
        lines += [
            "",
            f"**Online recovery**, {robot}: its posterior over her type at the end of one trial "
            f"on {o['people']} people (the 3 x 3 grid read as a histogram; the prior's mean "
            "for the MAE prior).",
            "",
            "| parameter | coverage | MC 95 % range | mean width | MAE posterior | MAE prior | corr |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, c in o["parameters"].items():
            lines.append(
                f"| {name} | {c['coverage']:.2f} ({c['hits']}/{c['n']}) | "
                f"{c['mc95'][0]:.2f}-{c['mc95'][1]:.2f} | {c['mean_width']:.2f} | "
                f"{c['mae_posterior']:.3f} | {c['mae_prior']:.3f} | {c['corr']:.2f} |"
            )
    lines += ["", f"![probe recovery]({recovery_href})", ""]
    cmp = result["comparison"]
    if cmp.get("robots"):
        own = cmp.get("own_tables_people", cmp["people"])
        part = (
            ""
            if own == cmp["people"]
            else f"; {', '.join(OWN_TABLES)} (a model of her own, so bound tables of her own) "
            f"on the first {own}, and each difference over the people both robots ran (its n)"
        )
        lines += [
            f"**Paired comparison** on {cmp['people']} people (one seed each, every robot: "
            f"common random numbers{part}). Shared reward mean ± SE; messages per trial "
            "(command/inform/ask).",
            "",
            "| robot | shared reward | task time (s) | completed | messages (command/inform/ask) |",
            "|---|---|---|---|---|",
        ]
        for r, c in cmp["robots"].items():
            kinds = "/".join(f"{v:.2f}" for v in c["messages_by_type"].values())
            lines.append(
                f"| {r} | {c['mean']:.1f} ± {c['se']:.1f} | {c['task_time_s']:.1f} | "
                f"{c['completed']}/{c['n']} | {c['messages_per_trial']:.2f} ({kinds}) |"
            )
        lines += [
            "",
            "| paired difference | mean [95 % t CI] | n |",
            "|---|---|---|",
            *(f"| {n} | {_ci(c)} | {c['n']} |" for n, c in cmp["contrasts"].items()),
            "",
        ]
        if compare_href:
            lines += [f"![paired differences]({compare_href})", ""]
    return "\n".join(lines)


def personal_summary(record: dict) -> str:
    hm = record["human_model"]
    return ", ".join(f"{k} {hm[k]:.2f}" for k in ("p_c1", "p_c2", "p_r", "p_t")) + (
        f", pref_l1 {record['pref_l1']:.2f}"
    )
