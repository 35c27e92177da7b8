"""The kitchen's online personalisation's figures (issue 31, item 2; its typed model,
`planner.kitchen.typed_model`): `python -m commplan_study.domains.kitchen.online`.

  latency   one full CommPlan trial with the wall-clock budget (default 0.3 s, the paper's step) at
            the protocol's K and D, with the untyped model and with the typed one
            (`planner.kitchen.typed_model`), against the same pilot person with the same seed:
            per-decision time of search plus belief update (p50, p99, max), as `bench planner`
            times it;
  recovery  n pilot people with known parameters (ParticipantParams p_c1, pref_l1: the
            simulator's ground truth, read here only to score the estimate, never by the robot),
            one CommPlan-online trial each with an effort budget: the posterior over theta at the
            end of the trial, its mean against the true value and whether the central 90 %
            interval covers it; a PNG under docs/. With `--types-from-prior`, person k's p_c1
            and pref_l1 are instead the model's own type (k - 1) mod 9, so that the people are
            the model's uniform prior over its types, each type equally often: a calibration
            check against the simulator. Were the robot's reading of her (its compliance and
            preference model) the simulator's, the posterior averaged over the people would be
            that prior, 1/3 on each grid value of each parameter, whatever little one trial
            tells (E[P(v | D)] = P(v) when theta is drawn from P); the summary gives each value's
            mean posterior minus the share of people whose true value it is, with its 95 % t
            interval (--n a multiple of the 9 types, so that each is as often).

Both use the protocol's pilot population (its `[pilot]` seed): the settings a study tunes are
tried on those people, never on its participants.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from commplan_study import seeds
from commplan_study.domains.kitchen import models
from commplan_study.arguments import add_count
from commplan_study.benchmarks.counted import _percentiles, _Steps, _Timed
from commplan_study.benchmarks.sweep import mean_ci
from commplan_study.domains.kitchen.conditions import make_policy
from commplan_study.design.protocol import load_protocol, resolve
from commplan_study.errors import BadInput
from commplan_study.domains.kitchen.simulated import SimulatedHuman
from commplan_study.trial.loop import run_trial
from planner.kitchen import comm
from planner.solver.settings import Budget
from planner.kitchen.typed_model import (
    THETA_LEVEL,
    TYPE_PARAMETERS,
    histogram_summary,
    load_online_model,
)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _setup(protocol: str, task: str = "protocol"):
    """(protocol, task, comm model, population, the robot's settings) of a protocol name or path;
    `task` "default": the package's default task (TaskParams()) instead of the protocol's, whose
    bound tables a machine may already hold (each type's tables are a solve of their own)."""
    proto = load_protocol(resolve(protocol))
    domain = proto.domain
    task = models.default_task() if task == "default" else domain.task(proto)
    return proto, task, domain.comm(proto), proto.population(), domain.robot_settings(proto)


def _with_budget(cfg, **budget):
    """The robot's settings with the decision's budget replaced (`trials` or `time_s`)."""
    despot = dataclasses.replace(cfg.despot, budget=Budget(**budget))
    return dataclasses.replace(cfg, despot=despot)


class _CpuTimed(_Timed):
    """`_Timed`, and also this thread's CPU seconds of each decision (act + the belief update
    that follows): on a shared machine the wall clock measures the load as much as the robot,
    the CPU time what the decision costs."""

    def __init__(self, policy):
        super().__init__(policy)
        self.cpu_s, self._cpu_pending = [], 0.0

    def act(self, obs):
        t0 = time.thread_time()
        d = super().act(obs)
        self._cpu_pending = time.thread_time() - t0
        return d

    def update(self, obs):
        t0 = time.thread_time()
        super().update(obs)
        self.cpu_s.append(self._cpu_pending + time.thread_time() - t0)


class _Shadowed:
    """The typed robot acts in the trial; the untyped one decides at the same steps too (its
    decision timed and dropped) and updates its belief on the same observations, so both are
    timed under the same load, step by step (the machine is shared: two trials one after the
    other would compare two loads). Which of the two decides first alternates by step."""

    def __init__(self, acting, shadow):
        self.acting, self.shadow, self.name = acting, shadow, acting.name

    def reset(self, obs, rng):
        self.acting.reset(obs, rng)
        # its own stream, spawned from the trial's policy stream (spawning draws nothing from
        # it): the acting robot's draws are the same as without a shadow
        self.shadow.reset(obs, rng.spawn(1)[0])

    def act(self, obs):
        if obs.step % 2:
            self.shadow.act(obs)
            return self.acting.act(obs)
        d = self.acting.act(obs)
        self.shadow.act(obs)
        return d

    def skip(self, obs):
        self.acting.policy.skip(obs)

    def update(self, obs):
        first, second = (self.shadow, self.acting) if obs.step % 2 else (self.acting, self.shadow)
        first.update(obs)
        second.update(obs)


def latency(
    protocol: str = "hri2020",
    time_budget: float = 0.3,
    participant: int = 1,
    max_steps=None,
    task: str = "protocol",
    effort: int | None = None,
) -> dict:
    """Decision latency over one full trial of the typed CommPlan robot, with the untyped one
    timed at the same steps (`_Shadowed`) (module doc)."""
    task_kind = task
    proto, task, cm, population, cfg = _setup(protocol, task_kind)
    # the wall-clock budget of a live step, or (`effort`) the effort budget of a simulated study,
    # whose CPU time per decision is what a decision costs on an unloaded machine
    cfg = _with_budget(cfg, **({"time_s": time_budget} if effort is None else {"trials": effort}))
    pilot = proto.settings.pilot.seed
    params = population.participant(pilot, participant)
    trial_seed = seeds.benchmark_seed(pilot, participant)
    out = {
        "budget": cfg.despot.budget.record(),
        "max_steps": max_steps,
        "load_average": list(os.getloadavg()),
        "cpus": os.cpu_count(),
        "protocol": proto.study.name,
        "K": cfg.despot.K,
        "D": cfg.despot.D,
        "time_budget_s": time_budget,
        "participant": participant,
        "pilot_seed": pilot,
        "task": task_kind,
    }
    typed = _CpuTimed(
        make_policy(
            "CommPlan", task, cm, cfg, human_model=load_online_model(task, cm, cfg.human_model)
        )
    )
    untyped = _CpuTimed(make_policy("CommPlan", task, cm, cfg))
    _log(
        f"latency: one typed CommPlan trial, budget {cfg.despot.budget.record()}, untyped shadowing"
    )
    t0 = time.perf_counter()
    summary = run_trial(
        task,
        cm,
        _Shadowed(typed, untyped),
        SimulatedHuman(task, params, cm),
        trial_seed,
        **({} if max_steps is None else {"max_steps": max_steps}),
    )
    out["trial"] = {**summary, "wall_s": time.perf_counter() - t0}
    for name, timed in (("untyped", untyped), ("typed", typed)):
        out[name] = {
            "latency_s": _percentiles(timed.decision_s),
            "cpu_s": _percentiles(timed.cpu_s),
            "effort_per_decision": _percentiles(timed.effort),
            "over_budget": int(np.sum(np.asarray(timed.decision_s) > time_budget)),
            "cpu_over_budget": int(np.sum(np.asarray(timed.cpu_s) > time_budget)),
            "latent_values": int(len(timed.policy.human_model.b_x0)),
            "decisions_s": [round(float(v), 6) for v in timed.decision_s],
            "decisions_cpu_s": [round(float(v), 6) for v in timed.cpu_s],
        }
        _log(f"  {name}: {out[name]['latency_s']}")
    return out


def recovery(
    protocol: str = "hri2020",
    n: int = 60,
    trials: int = 30,
    condition: str = "CommPlan",
    level: float = THETA_LEVEL,
    rows_path: Path | None = None,
    task: str = "protocol",
    scenarios: int | None = None,
    types_from_prior: bool = False,
) -> dict:
    """The end-of-trial posterior over theta of n pilot people against their true parameters
    (module doc; `types_from_prior`: her type the model's own, balanced over its types). `trials`: DESPOT trials per decision (the protocol's effort budget is 300; fewer
    here to keep 60 trials inside the CPU we have, which changes what the robot says, not how
    the belief is updated)."""
    task_kind = task
    proto, task, cm, population, cfg = _setup(protocol, task_kind)
    cfg = _with_budget(cfg, trials=trials)
    if scenarios is not None:  # fewer scenarios K: cheaper decisions, the same exact belief
        cfg = dataclasses.replace(cfg, despot=dataclasses.replace(cfg.despot, K=scenarios))
    pilot = proto.settings.pilot.seed
    hm = load_online_model(task, cm, cfg.human_model)
    if types_from_prior and not np.allclose(hm.prior, 1 / hm.n_types):
        raise BadInput("needs the typed model's uniform prior over its types", field="types")
    policy = make_policy(condition, task, cm, cfg, human_model=hm)
    people = []
    head = {
        "protocol": proto.study.name,
        "pilot_seed": pilot,
        "condition": condition,
        "trials_per_decision": trials,
        "K": cfg.despot.K,
        "D": cfg.despot.D,
        "task": task_kind,
        "level": level,
        "types": [t.record() for t in hm.types],
        "prior": [float(p) for p in hm.prior],
        "types_from_prior": types_from_prior,
    }
    if rows_path is not None:
        # the head, then one JSON line per person as she finishes: a cut run keeps them
        rows_path.write_text(json.dumps({"head": head}) + "\n")
    for k in range(1, n + 1):
        params = population.participant(pilot, k)
        if types_from_prior:
            own = hm.types[(k - 1) % hm.n_types]
            params = dataclasses.replace(
                params, **{name: getattr(own, name) for name in TYPE_PARAMETERS}
            )
        steps = _Steps()
        t0 = time.perf_counter()
        summary = run_trial(
            task,
            cm,
            policy,
            SimulatedHuman(task, params, cm),
            seeds.benchmark_seed(pilot, k),
            writer=steps,
        )
        said = [r["robot"]["message"] for r in steps.records if r["robot"]["message"]]
        row = {
            "participant": k,
            "steps": summary["steps"],
            "completed": summary["completed"],
            "commands": sum(m in {comm.ROBOT_MESSAGES[c] for c in comm.COMMANDS} for m in said),
            "messages": len(said),
            "theta_p": [float(p) for p in hm.theta_posterior(policy.belief)],
        }
        for name, (grid, probs) in hm.parameter_posterior(policy.belief).items():
            summ = histogram_summary(grid, probs, level)
            true = float(getattr(params, name))
            row[name] = {
                "true": true,
                **summ,
                "covered": bool(summ["lo"] <= true <= summ["hi"]),
                "p": [float(v) for v in probs],
            }
        people.append(row)
        if rows_path is not None:
            with open(rows_path, "a") as f:
                f.write(json.dumps(row) + "\n")
        _log(
            f"recovery {k}/{n}: "
            + ", ".join(
                f"{p} true {row[p]['true']:.2f} mean {row[p]['mean']:.2f} "
                f"[{row[p]['lo']:.2f}, {row[p]['hi']:.2f}]"
                for p in TYPE_PARAMETERS
            )
            + f"; {row['commands']} commands ({time.perf_counter() - t0:.0f} s)"
        )
    return summarise_recovery(head, people)


def summarise_recovery(head: dict, people: list) -> dict:
    """The recovery's figures of the people's rows (`recovery`; or the rows of a cut run)."""
    level = head["level"]
    types, prior_p = head["types"], np.asarray(head["prior"])
    out = {**head, "n": len(people), "people": people, "parameters": {}}
    prior = {
        name: (
            np.unique([t[name] for t in types]),
            np.array(
                [
                    prior_p[[t[name] == g for t in types]].sum()
                    for g in np.unique([t[name] for t in types])
                ]
            ),
        )
        for name in TYPE_PARAMETERS
    }
    for name in TYPE_PARAMETERS:
        true = np.array([p[name]["true"] for p in people])
        mean = np.array([p[name]["mean"] for p in people])
        width = np.array([p[name]["hi"] - p[name]["lo"] for p in people])
        prior_summ = histogram_summary(*prior[name], level)
        out["parameters"][name] = {
            "coverage": float(np.mean([p[name]["covered"] for p in people])),
            "mean_abs_error": float(np.abs(mean - true).mean()),
            # the same error of the prior's mean: what the trial's observations improved on
            "prior_mean_abs_error": float(np.abs(prior_summ["mean"] - true).mean()),
            "corr_mean_true": (
                float(np.corrcoef(mean, true)[0, 1])
                if np.ptp(mean) > 0 and np.ptp(true) > 0
                else None
            ),
            "mean_interval_width": float(width.mean()),
            "prior_interval_width": prior_summ["hi"] - prior_summ["lo"],
            "prior_coverage": float(
                np.mean((prior_summ["lo"] <= true) & (true <= prior_summ["hi"]))
            ),
        }
        if head.get("types_from_prior"):
            out["parameters"][name]["calibration"] = calibration(people, name, prior[name][0])
    return out


def calibration(people: list, name: str, grid) -> list[dict]:
    """For each grid value v of a parameter: the people's mean posterior P(v | D), the share of
    people whose true value is v, and their difference with its 95 % t interval. With the types
    balanced by design (`recovery(types_from_prior=True)`, n a multiple of the types) the share is
    the prior's, fixed, and the mean posterior's expectation is that share when the model is hers
    (the module doc); its interval is the spread of P(v | D) over the people, so an interval away
    from 0 is a model that reads her wrongly."""
    post = np.array([p[name]["p"] for p in people])
    true = np.array([p[name]["true"] for p in people])
    out = []
    for j, v in enumerate(grid):
        share = float(np.isclose(true, v).mean())
        out.append(
            {
                "value": float(v),
                "mean_posterior": float(post[:, j].mean()),
                "share_true": share,
                "difference": mean_ci(post[:, j] - share),
            }
        )
    return out


def plot_recovery(result: dict, path: Path) -> Path:
    """Posterior mean and 90 % interval against the true value, one panel per parameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TYPE_PARAMETERS), figsize=(10, 4.6))
    for ax, name in zip(axes, TYPE_PARAMETERS):
        rows = [p[name] for p in result["people"]]
        true = np.array([r["true"] for r in rows])
        mean = np.array([r["mean"] for r in rows])
        lo, hi = np.array([r["lo"] for r in rows]), np.array([r["hi"] for r in rows])
        cov = np.array([r["covered"] for r in rows])
        for sel, colour in ((cov, "tab:blue"), (~cov, "tab:red")):
            ax.errorbar(
                true[sel],
                mean[sel],
                yerr=[mean[sel] - lo[sel], hi[sel] - mean[sel]],
                fmt="o",
                ms=3,
                lw=0.7,
                color=colour,
                alpha=0.8,
            )
        ax.plot([0, 1], [0, 1], "k--", lw=0.8)
        grid = sorted({t[name] for t in result["types"]})
        for g in grid:
            ax.axhline(g, color="grey", lw=0.4, ls=":")
        s = result["parameters"][name]
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1),
            xlabel=f"true {name}",
            ylabel=f"posterior mean {name} (end of trial)",
            title=f"{name}: {int(result['level'] * 100)} % interval coverage "
            f"{s['coverage']:.2f}\nMAE {s['mean_abs_error']:.3f} (prior {s['prior_mean_abs_error']:.3f}),"
            f" width {s['mean_interval_width']:.2f} (prior {s['prior_interval_width']:.2f})",
        )
        ax.title.set_fontsize(9)
    fig.suptitle(
        f"Online theta posterior, {result['n']} pilot people ({result['protocol']}, seed "
        f"{result['pilot_seed']}; task {result.get('task', 'protocol')}), {result['condition']}, "
        f"K {result.get('K')}, {result['trials_per_decision']} DESPOT trials/decision; "
        "red: interval misses",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m commplan_study.domains.kitchen.online")
    sub = ap.add_subparsers(dest="which", required=True)
    la = sub.add_parser("latency", help="decision latency, untyped vs typed CommPlan")
    la.add_argument("--protocol", default="hri2020")
    la.add_argument("--time-budget", type=float, default=0.3)
    la.add_argument("--participant", type=int, default=1, help="her index k among the pilot people")
    add_count(
        la,
        "--despot-trials",
        old="--effort",
        type=int,
        help="DESPOT trials per decision, a search effort instead of the clock",
    )
    la.add_argument("--max-steps", type=int, help="stop the trial after this many steps")
    re = sub.add_parser("recovery", help="the end-of-trial theta posterior on pilot people")
    re.add_argument("--protocol", default="hri2020")
    add_count(re, "--people", old="--n", type=int, default=60, help="pilot people (default 60)")
    add_count(
        re,
        "--despot-trials",
        old="--trials",
        type=int,
        default=30,
        help="DESPOT trials per decision (default 30)",
    )
    re.add_argument("--condition", default="CommPlan")
    re.add_argument("--figure", type=Path, default=Path("docs/online-recovery.png"))
    re.add_argument(
        "--rows", type=Path, help="write the head and each person's row here (JSON lines)"
    )
    re.add_argument(
        "--summarise",
        action="store_true",
        help="no trials: the figures and the figure of the people in the --rows file",
    )
    re.add_argument("--scenarios", type=int, help="K (default: the protocol's)")
    re.add_argument(
        "--types-from-prior",
        action="store_true",
        help="her p_c1 and pref_l1 the model's own type (k - 1) mod 9: the calibration check",
    )
    for p in (la, re):
        p.add_argument("--json", type=Path, help="write the figures here as JSON")
        p.add_argument(
            "--task",
            choices=("protocol", "default"),
            default="protocol",
            help="the protocol's task, or the package's default one (TaskParams())",
        )
    a = ap.parse_args(argv)
    if a.which == "recovery" and a.types_from_prior and a.people % 9:
        print(
            f"{ap.prog}: --people: expected a multiple of the 9 types with --types-from-prior, "
            f"got {a.people}",
            file=sys.stderr,
        )
        return 2
    if a.which == "latency":
        result = latency(
            a.protocol,
            a.time_budget,
            a.participant,
            a.max_steps,
            task=a.task,
            effort=a.despot_trials,
        )
        for name in ("untyped", "typed"):
            lat = result[name]["latency_s"]
            cpu = result[name]["cpu_s"]
            print(
                f"{name:>8} ({result[name]['latent_values']} latent values): wall p50 "
                f"{lat['p50'] * 1e3:.1f} ms, p99 {lat['p99'] * 1e3:.1f} ms, max "
                f"{lat['max'] * 1e3:.1f} ms; CPU p50 {cpu['p50'] * 1e3:.1f} ms, p99 "
                f"{cpu['p99'] * 1e3:.1f} ms, max {cpu['max'] * 1e3:.1f} ms over {lat['n']} "
                f"decisions; {result[name]['over_budget']} over {a.time_budget} s; effort p50 "
                f"{result[name]['effort_per_decision']['p50']:.0f}"
            )
        print(f"load average {result['load_average']} on {result['cpus']} CPUs")
    else:
        if a.summarise:
            first, *rows = [json.loads(line) for line in a.rows.read_text().splitlines() if line]
            result = summarise_recovery(first["head"], rows)
        else:
            result = recovery(
                a.protocol,
                a.people,
                a.despot_trials,
                a.condition,
                rows_path=a.rows,
                task=a.task,
                scenarios=a.scenarios,
                types_from_prior=a.types_from_prior,
            )
        result["figure"] = str(plot_recovery(result, a.figure))
        for name, s in result["parameters"].items():
            print(f"{name}: {json.dumps({k: v for k, v in s.items() if k != 'calibration'})}")
            for c in s.get("calibration", ()):
                d = c["difference"]
                print(
                    f"  {name} = {c['value']:.3f}: mean posterior {c['mean_posterior']:.3f}, "
                    f"true share {c['share_true']:.3f}, difference {d['mean']:+.3f} "
                    f"[{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]"
                )
        print(f"figure: {result['figure']}")
    if a.json:
        a.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
