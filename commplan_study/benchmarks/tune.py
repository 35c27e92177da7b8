"""`tune PROTOCOL --space FILE --trials N --out DIR`: CommPlan's price of a message, searched on the
pilot population and validated on fresh pilot people (issue 32).

    space = load_space("space.toml")
    result = tune(protocol, space, out=Path("T"), trials=12, people=12, workers=2,
                  sets={"planner.budget.trials": 40})
    check = validate(protocol, result, out=Path("T"), seed=7118, people=12, workers=2)

What is searched is what the planner believes communication costs: fields of `[planner.cost]`
(Eq. 1's rho_a, rho_b per message kind, h_RC, the commitment bonus and penalty) and the speech
time it prices, `human_model.listen_slowdown`; never the reward the study reports, which stays
Eq. 1 with `[communication]` (conditions.make_policy). The space file names each with a range:

    [parameters."planner.cost.inform.rho_a"]
    low = 0.1
    high = 10.0
    log = true

Objective: the mean over pilot people k = 1..P of R(CommPlan with the candidate, k) - R(Silent,
k), shared rewards of one trial each with the same person and seed (common random numbers,
`sweep._trial`). Silent does not read the planner's cost, so its trials run once and are kept in
OUT/silent-SEED.json. The search is Optuna's TPE; its first trial is the paper's cost (the
protocol's own values, which must lie in the space), so the search reports what it gained over
it on the same people.

Successive halving over people: a candidate's people run in rungs (r, r eta, r eta^2, ..., P).
After each rung its running mean is reported, and it stops there (pruned) unless it is among the
best 1/eta of the finished candidates that reached the rung (while fewer than eta have, it goes
on). A pruned candidate's mean over its first people is what TPE learns from.

Deterministic and resumable: the trials are stored in Optuna's SQLite storage OUT/tune.sqlite3;
the candidate of the i-th finished trial is drawn by TPESampler(seed = sampler seed + i) from the
i trials finished before it, so a search killed and resumed proposes exactly what an unbroken one
would have. A trial a kill left running is marked failed on resume and its place is run again
(same candidate: same i); finished trials are never rerun. OUT/search.json holds the search's
settings, and a resumed search must have the same ones (`--trials` may grow).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from commplan_study import __version__
from commplan_study.benchmarks.sweep import _trial as sweep_trial, format_ci, mean_ci
from commplan_study.design.protocol import Protocol, with_overrides
from commplan_study.design.sealed import check_unsealed
from commplan_study.errors import BadInput, read_input
from commplan_study.files import write_text
from commplan_study.runner.executors import executor, stop_workers
from commplan_study.vocabulary import DEMONSTRATOR_SEED
from planner.communication import MESSAGE_KINDS

# the fields a space may search: the planner's price of communication, nothing the study reports
COST_FIELDS = (
    *(f"planner.cost.{kind}.{rho}" for kind in MESSAGE_KINDS for rho in ("rho_a", "rho_b")),
    "planner.cost.h_rc_s",
    "planner.cost.commitment_bonus",
    "planner.cost.commitment_penalty",
    "human_model.listen_slowdown",
)
OBJECTIVE = (
    "mean paired CommPlan - Silent shared reward over the pilot people (one trial each, "
    "same person and seed: common random numbers)"
)
STORAGE = "tune.sqlite3"
STUDY_NAME = "cost"


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --- the space ------------------------------------------------------------------------------------


def load_space(path: str | Path) -> dict:
    """{field: {"low", "high", "log"}} of a space file; BadInput naming the file and field."""
    path = Path(path)
    raw = read_input(path, "a tune space TOML file")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise BadInput(f"{path}: not a TOML file ({exc})", field="space") from None
    extra = sorted(set(data) - {"parameters"})
    params = data.get("parameters")
    if extra or not isinstance(params, dict) or not params:
        raise BadInput(
            f'{path}: expected one table [parameters."FIELD"] per searched field '
            f"(low, high, log){'; unknown ' + ', '.join(extra) if extra else ''}",
            field="space",
        )
    space = {}
    for name, spec in params.items():
        where = f"{path}: parameters.{name}"
        if name not in COST_FIELDS:
            raise BadInput(
                f"{where}: not a field of the planner's cost; expected one of "
                f"{', '.join(COST_FIELDS)}",
                field="space",
            )
        if (
            not isinstance(spec, dict)
            or set(spec) - {"low", "high", "log"}
            or not {"low", "high"} <= set(spec)
        ):
            raise BadInput(f"{where}: expected low, high and optionally log", field="space")
        low, high, log = spec["low"], spec["high"], spec.get("log", False)
        if (
            not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in (low, high)
            )
            or not low < high
        ):
            raise BadInput(
                f"{where}: expected numbers low < high, got {low!r}, {high!r}", field="space"
            )
        if not isinstance(log, bool) or (log and low <= 0):
            raise BadInput(
                f"{where}: log must be true or false, and a log range needs low > 0", field="space"
            )
        space[name] = {"low": float(low), "high": float(high), "log": log}
    return space


def paper_value(protocol: Protocol, name: str) -> float:
    """The value the protocol's own robot has for a searched field: `[communication]`'s for the
    planner's cost (which the protocol does not set), the human model's for listen_slowdown."""
    s = protocol.settings
    if name == "human_model.listen_slowdown":
        return float(s.human_model.listen_slowdown)
    return float(getattr(s.communication, name.rsplit(".", 1)[1]))


def rungs(people: int, first: int, eta: int) -> list[int]:
    """The people after which a candidate may stop: first, first eta, ..., and all of them."""
    out, r = [], first
    while r < people:
        out.append(r)
        r *= eta
    return out + [people]


def _check_seed(protocol: Protocol, seed: int, field: str) -> None:
    check_unsealed(protocol, seed, field)
    if seed == protocol.study.seed:
        raise BadInput(
            f"{seed} is the study's seed (study.seed): the cost is tuned and validated "
            f"on pilot people, never on the study's participants",
            field=field,
        )
    if seed == DEMONSTRATOR_SEED:
        raise BadInput(f"{seed} is the model's demonstrators' seed", field=field)


# --- paired trials ----------------------------------------------------------------------------------


def _person(res: dict) -> dict:
    s = res["summary"]
    return {
        "reward": float(s["shared_reward"]),
        "completed": bool(s["completed"]),
        "steps": int(s["steps"]),
        "by_type": {k: int(v) for k, v in res["by_type"].items()},
    }


def _run_people(ex, protocol: Protocol, overrides: dict, condition: str, people) -> dict:
    """{k: person figures} of one trial per pilot person k (sweep._trial, on the executor)."""
    futs = {
        k: ex.submit(sweep_trial, protocol.raw, str(protocol.path), overrides, condition, k)
        for k in people
    }
    return {k: _person(f.result()) for k, f in futs.items()}


def _cached_people(path: Path, key: dict, run, people) -> dict:
    """{k: figures} of the people in `path` (a JSON cache of one condition's trials, valid for
    `key`), running the missing ones with run(people) and writing them back."""
    data = json.loads(path.read_text()) if path.exists() else None
    if data is None or data.get("key") != key:
        data = {"key": key, "people": {}}
    have = {int(k): v for k, v in data["people"].items()}
    missing = [k for k in people if k not in have]
    if missing:
        have.update(run(missing))
        data["people"] = {str(k): have[k] for k in sorted(have)}
        write_text(path, json.dumps(data, indent=1) + "\n")
    return {k: have[k] for k in people}


def condition_figures(rows: dict, people) -> dict:
    """Shared reward mean ± SE, completion and messages per trial by kind of one condition."""
    r = np.array([rows[k]["reward"] for k in people])
    m = mean_ci(r)
    return {
        "mean": m["mean"],
        "se": m["se"],
        "n": m["n"],
        "completed": int(sum(rows[k]["completed"] for k in people)),
        "messages_by_type": {
            t: float(np.mean([rows[k]["by_type"][t] for k in people])) for t in MESSAGE_KINDS
        },
    }


def paired(a: dict, b: dict, people) -> dict:
    return mean_ci([a[k]["reward"] - b[k]["reward"] for k in people])


# --- the search -------------------------------------------------------------------------------------


def _pruner(optuna, steps: list[int], eta: int):
    class Halving(optuna.pruners.BasePruner):
        """Successive halving over people (module doc), counting finished trials only: a trial
        a kill left behind never competes."""

        def prune(self, study, trial) -> bool:
            step = trial.last_step
            if step is None or step not in steps[:-1]:
                return False
            value = trial.intermediate_values[step]
            done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
            others = [
                t.intermediate_values[step]
                for t in study.get_trials(deepcopy=False, states=done)
                if step in t.intermediate_values
            ]
            if len(others) < eta:
                return False
            better = sum(v > value for v in others)
            return better >= math.ceil((len(others) + 1) / eta)

    return Halving()


@contextlib.contextmanager
def _locked(out: Path):
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise BadInput(
                "another tune is running in this directory", field="out", value=str(out)
            ) from None
        yield


def tune(
    protocol: Protocol,
    space: dict,
    *,
    out: Path,
    trials: int,
    people: int | None = None,
    first: int | None = None,
    eta: int = 3,
    sets: dict | None = None,
    pilot_seed: int | None = None,
    sampler_seed: int = 0,
    startup: int = 3,
    workers: int = 1,
    dask: str | None = None,
    log=_log,
    command: str = "",
) -> dict:
    """The search (module doc); returns its result (also written to OUT/search-result.json)."""
    import optuna

    if protocol.settings.planner.cost is not None:
        raise BadInput(
            f"{protocol.path}: has a [planner.cost] table already; tune starts from the "
            f"paper's robot (the protocol's [communication] prices its messages)",
            field="protocol",
        )
    seed = protocol.settings.pilot.seed if pilot_seed is None else int(pilot_seed)
    _check_seed(protocol, seed, "pilot_seed")
    n = people or protocol.settings.pilot.participants
    if n < 2:
        raise BadInput(
            "expected at least 2 pilot people (a paired CI needs two)", field="people", value=n
        )
    first = first or max(2, n // eta**2)
    if not 1 <= first <= n:
        raise BadInput(
            f"expected 1..{n} (the people of the first rung)", field="min_people", value=first
        )
    base = {**(sets or {}), "pilot.seed": seed}
    paper = {name: paper_value(protocol, name) for name in space}
    for name, v in paper.items():
        r = space[name]
        if not r["low"] <= v <= r["high"]:
            raise BadInput(
                f"parameters.{name}: the range [{r['low']}, {r['high']}] does not hold "
                f"the paper's value {v}; the search starts from the paper's cost",
                field="space",
            )
    for corner in (
        {k: r["low"] for k, r in space.items()},
        {k: r["high"] for k, r in space.items()},
    ):
        with_overrides(protocol, {**base, **corner})  # every setting validated before any trial
    steps = rungs(n, first, eta)
    settings = {
        "protocol": protocol.study.name,
        "protocol_sha256": protocol.sha256,
        "space": space,
        "sets": sets or {},
        "pilot_seed": seed,
        "people": n,
        "rungs": steps,
        "eta": eta,
        "sampler_seed": sampler_seed,
        "startup": startup,
    }
    with _locked(out):
        saved = out / "search.json"
        if saved.exists():
            old = json.loads(saved.read_text())
            diff = sorted(k for k in settings if old.get(k) != settings[k])
            if diff:
                raise BadInput(
                    f"holds a search with other settings ({', '.join(diff)}); resume it "
                    f"with the same ones or use another directory",
                    field="out",
                    value=str(out),
                )
        else:
            write_text(saved, json.dumps(settings, indent=1) + "\n")
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        storage = optuna.storages.RDBStorage(f"sqlite:///{(out / STORAGE).resolve()}")
        study = optuna.create_study(
            storage=storage,
            study_name=STUDY_NAME,
            direction="maximize",
            load_if_exists=True,
            pruner=_pruner(optuna, steps, eta),
        )
        TS = optuna.trial.TrialState
        for t in study.get_trials(deepcopy=False, states=(TS.RUNNING,)):
            # left running by a kill (the lock says no other tune is here): its place is rerun
            storage.set_trial_user_attr(t._trial_id, "interrupted", True)
            storage.set_trial_state_values(t._trial_id, TS.FAIL)
            log(f"tune: trial {t.number} was interrupted: marked failed, its candidate runs again")

        def finished():
            return study.get_trials(deepcopy=False, states=(TS.COMPLETE, TS.PRUNED))

        t_start = time.perf_counter()
        with executor(workers, dask) as (ex, _):
            try:
                silent_key = {"protocol_sha256": protocol.sha256, "sets": base}
                silent = _cached_people(
                    out / f"silent-{seed}.json",
                    silent_key,
                    lambda ks: _run_people(ex, protocol, base, "Silent", ks),
                    range(1, n + 1),
                )
                log(
                    f"tune: Silent on pilot people 1..{n} (seed {seed}): "
                    f"{np.mean([silent[k]['reward'] for k in silent]):.1f} mean shared reward "
                    f"({time.perf_counter() - t_start:.0f} s)"
                )

                def objective(trial):
                    cand = {
                        name: trial.suggest_float(name, r["low"], r["high"], log=r["log"])
                        for name, r in space.items()
                    }
                    over = {**base, **cand}
                    rows: dict = {}
                    lo = 0
                    for step in steps:
                        rows.update(
                            _run_people(ex, protocol, over, "CommPlan", range(lo + 1, step + 1))
                        )
                        lo = step
                        trial.set_user_attr("people", {str(k): v for k, v in rows.items()})
                        gain = float(
                            np.mean([rows[k]["reward"] - silent[k]["reward"] for k in rows])
                        )
                        trial.report(gain, step)
                        if step < n:
                            log(
                                f"tune: trial {len(finished()) + 1}/{trials}: CommPlan - Silent "
                                f"{gain:+.1f} on its first {step} people"
                            )
                        if trial.should_prune():
                            raise optuna.TrialPruned()
                    return gain

                while len(finished()) < trials:
                    i = len(finished())
                    if i == 0 and not study.get_trials(deepcopy=False, states=(TS.WAITING,)):
                        study.enqueue_trial(paper, user_attrs={"paper": True})
                    study.sampler = optuna.samplers.TPESampler(
                        seed=sampler_seed + i, n_startup_trials=startup
                    )
                    t0 = time.perf_counter()
                    study.optimize(objective, n_trials=1)
                    t = study.trials[-1]
                    best = (
                        study.best_trial
                        if any(x.state == TS.COMPLETE for x in finished())
                        else None
                    )
                    shown = ", ".join(
                        f"{k.removeprefix('planner.cost.')}={v:.3g}" for k, v in t.params.items()
                    )
                    what = (
                        f"{t.value:+.1f}"
                        if t.state == TS.COMPLETE
                        else f"pruned at {t.last_step} people ({t.intermediate_values[t.last_step]:+.1f})"
                    )
                    log(
                        f"tune: trial {i + 1}/{trials} [{shown}] CommPlan - Silent {what} "
                        f"({time.perf_counter() - t0:.0f} s); best "
                        f"{'n/a' if best is None else f'{best.value:+.1f} (trial {best.number})'}; "
                        f"{(time.perf_counter() - t_start) / 60:.1f} min"
                    )
            except KeyboardInterrupt:
                stop_workers(ex)
                raise KeyboardInterrupt(
                    f"interrupted; rerun the same command to resume the search in {out}"
                ) from None
        result = _search_result(study, protocol, settings, silent, paper, command)
        result["wall_s"] = time.perf_counter() - t_start
        figures(result, out)
        write_text(out / "search-result.json", json.dumps(result, indent=1) + "\n")
        return result


def _search_result(
    study, protocol: Protocol, settings: dict, silent: dict, paper: dict, command: str
) -> dict:
    import optuna

    TS = optuna.trial.TrialState
    done = [t for t in study.get_trials(deepcopy=False) if t.state in (TS.COMPLETE, TS.PRUNED)]
    complete = [t for t in done if t.state == TS.COMPLETE]
    best = max(complete, key=lambda t: (t.value, -t.number))
    base = next(t for t in done if t.user_attrs.get("paper"))
    ks = range(1, settings["people"] + 1)
    rows = {
        name: {int(k): v for k, v in t.user_attrs["people"].items()}
        for name, t in (("paper", base), ("tuned", best))
    }
    history = [
        {
            "number": t.number,
            "state": t.state.name.lower(),
            "params": t.params,
            "value": t.value if t.state == TS.COMPLETE else t.intermediate_values[t.last_step],
            "people": t.last_step,
            "paper": bool(t.user_attrs.get("paper")),
        }
        for t in done
    ]
    return {
        **settings,
        "command": command,
        "objective": OBJECTIVE,
        "package_version": __version__,
        "trials": len(done),
        "completed": len(complete),
        "pruned": len(done) - len(complete),
        "interrupted": sum(
            bool(t.user_attrs.get("interrupted")) for t in study.get_trials(deepcopy=False)
        ),
        "paper_cost": paper,
        "best": {"number": best.number, "params": best.params, "value": best.value},
        "history": history,
        "figures": side(silent, rows["paper"], rows["tuned"], ks),
    }


def side(silent: dict, paper: dict, tuned: dict, people) -> dict:
    """The three robots on one set of people: each condition's figures and the paired
    differences (95 % t CIs)."""
    return {
        "people": len(list(people)),
        "conditions": {
            "Silent": condition_figures(silent, people),
            "CommPlan (paper cost)": condition_figures(paper, people),
            "CommPlan (tuned)": condition_figures(tuned, people),
        },
        "contrasts": {
            "paper - Silent": paired(paper, silent, people),
            "tuned - Silent": paired(tuned, silent, people),
            "tuned - paper": paired(tuned, paper, people),
        },
    }


# --- validation -------------------------------------------------------------------------------------


def validate(
    protocol: Protocol,
    result: dict,
    *,
    out: Path,
    seed: int,
    people: int,
    workers: int = 1,
    dask: str | None = None,
    log=_log,
) -> dict:
    """The search's best cost and the paper's against Silent on fresh pilot people (population
    seed `seed`, neither the search's nor the study's), each trial kept in OUT/validation-SEED-*.json
    so a killed validation resumes."""
    _check_seed(protocol, seed, "validate_seed")
    if seed == result["pilot_seed"]:
        raise BadInput(
            f"{seed} is the search's pilot seed: validation needs people the search did not see",
            field="validate_seed",
        )
    if people < 2:
        raise BadInput(
            "expected at least 2 people (a paired CI needs two)",
            field="validate_people",
            value=people,
        )
    base = {**result["sets"], "pilot.seed": seed}
    ks = range(1, people + 1)
    rows = {}
    t0 = time.perf_counter()
    with executor(workers, dask) as (ex, _):
        try:
            for name, condition, over in (
                ("silent", "Silent", base),
                ("paper", "CommPlan", base),
                ("tuned", "CommPlan", {**base, **result["best"]["params"]}),
            ):
                key = {"protocol_sha256": protocol.sha256, "sets": over}
                rows[name] = _cached_people(
                    out / f"validation-{seed}-{name}.json",
                    key,
                    lambda ks_, c=condition, o=over: _run_people(ex, protocol, o, c, ks_),
                    ks,
                )
                log(
                    f"tune: validation, {name} on {people} fresh pilot people (seed {seed}): "
                    f"{np.mean([r['reward'] for r in rows[name].values()]):.1f} "
                    f"({(time.perf_counter() - t0) / 60:.1f} min)"
                )
        except KeyboardInterrupt:
            stop_workers(ex)
            raise KeyboardInterrupt(
                f"interrupted; rerun the same command to resume the validation in {out}"
            ) from None
    check = {
        "seed": seed,
        "people": people,
        "wall_s": time.perf_counter() - t0,
        "figures": side(rows["silent"], rows["paper"], rows["tuned"], ks),
    }
    write_text(out / f"validation-{seed}.json", json.dumps(check, indent=1) + "\n")
    return check


# --- figures, the tuned protocol, the report --------------------------------------------------------


def figures(result: dict, out: Path) -> dict:
    """OUT/history.png (the objective of each trial and the best so far) and OUT/parameters.png
    (the objective against each searched parameter)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = result["history"]
    full = result["people"]
    paths = {"history": out / "history.png", "parameters": out / "parameters.png"}
    fig, ax = plt.subplots(figsize=(7, 4))
    for state, marker, label in (
        ("complete", "o", f"all {full} people"),
        ("pruned", "x", "pruned (mean over its first people)"),
    ):
        h = [x for x in hist if x["state"] == state]
        ax.scatter([x["number"] for x in h], [x["value"] for x in h], marker=marker, label=label)
    best, xs, ys = -math.inf, [], []
    for x in sorted(hist, key=lambda x: x["number"]):
        if x["state"] == "complete":
            best = max(best, x["value"])
        if best > -math.inf:
            xs.append(x["number"])
            ys.append(best)
    ax.step(xs, ys, where="post", color="k", lw=1, label="best so far")
    p = next(x for x in hist if x["paper"])
    ax.axhline(p["value"], color="grey", ls="--", lw=0.8, label="the paper's cost (trial 0)")
    ax.axhline(0, color="grey", lw=0.5)
    ax.set_xlabel("trial")
    ax.set_ylabel("CommPlan - Silent, shared reward")
    ax.set_title(
        f"{result['protocol']}: TPE over the planner's cost, pilot seed "
        f"{result['pilot_seed']}, {full} people",
        fontsize=10,
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(paths["history"], dpi=110)
    plt.close(fig)

    names = list(result["space"])
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False, sharey=True
    )
    for ax, name in zip(axes.flat, names):
        for state, marker in (("complete", "o"), ("pruned", "x")):
            h = [x for x in hist if x["state"] == state]
            ax.scatter(
                [x["params"][name] for x in h], [x["value"] for x in h], marker=marker, label=state
            )
        if result["space"][name]["log"]:
            ax.set_xscale("log")
        ax.axvline(result["paper_cost"][name], color="grey", ls="--", lw=0.8, label="paper")
        ax.axvline(result["best"]["params"][name], color="k", lw=0.8, label="best")
        ax.set_xlabel(name.removeprefix("planner.cost."), fontsize=9)
    for ax in axes.flat[len(names) :]:
        ax.set_visible(False)
    axes[0][0].set_ylabel("CommPlan - Silent")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(
        "objective against each parameter (x: pruned, its mean over its first people)", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(paths["parameters"], dpi=110)
    plt.close(fig)
    result["figure_files"] = {k: str(v) for k, v in paths.items()}
    return paths


def _round(v: float) -> float:
    return float(f"{v:.4g}")


def tuned_protocol_text(
    protocol: Protocol, base_name: str, name: str, result: dict, check: dict
) -> str:
    """A protocol extending `base_name` whose CommPlan plans with the best cost, its provenance
    in `[tuning]` (space, seeds, trials, objective, search and validation figures)."""
    best = result["best"]["params"]
    cost = {
        k.removeprefix("planner.cost."): _round(v)
        for k, v in best.items()
        if k.startswith("planner.cost.")
    }
    flat = {k: v for k, v in cost.items() if "." not in k}
    kinds = {
        kind: {k.split(".")[1]: v for k, v in cost.items() if k.startswith(kind + ".")}
        for kind in MESSAGE_KINDS
    }
    sf, vf = result["figures"]["contrasts"], check["figures"]["contrasts"]
    lines = [
        f"# {protocol.study.name} with CommPlan's price of a message tuned on the pilot "
        f"population (issue 32),",
        "# written by `commplan-study tune` (docs/cost_shaping.md). Only the planner reads "
        "[planner.cost]:",
        "# the shared reward the study reports stays Eq. 1 with [communication]'s values.",
        f'extends = "{base_name}"',
        "",
        "[study]",
        f'name = "{name}"',
        f'description = "{protocol.study.description}; CommPlan with the tuned cost"',
        "",
        "[planner.cost]                  # fields not given: [communication]'s",
    ]
    lines += [f"{k} = {v!r}" for k, v in flat.items()]
    for kind, vals in kinds.items():
        if vals:
            lines += ["", f"[planner.cost.{kind}]", *(f"{k} = {v!r}" for k, v in vals.items())]
    if "human_model.listen_slowdown" in best:
        lines += [
            "",
            "[human_model]                   # the speech time the planner prices",
            f"listen_slowdown = {_round(best['human_model.listen_slowdown'])!r}",
        ]
    space = [
        f"{k} in [{r['low']}, {r['high']}]{' log' if r['log'] else ''}"
        for k, r in result["space"].items()
    ]
    prov = {
        "command": result["command"],
        "objective": result["objective"],
        "space": space,
        "sets": [f"{k}={v}" for k, v in result["sets"].items()],
        "search_seed": result["pilot_seed"],
        "search_people": result["people"],
        "rungs": result["rungs"],
        "sampler_seed": result["sampler_seed"],
        "trials": result["trials"],
        "completed": result["completed"],
        "pruned": result["pruned"],
        "best_trial": result["best"]["number"],
        "search_gain": _round(sf["tuned - Silent"]["mean"]),
        "search_gain_ci95": [_round(x) for x in sf["tuned - Silent"]["ci95"]],
        "search_paper_gain": _round(sf["paper - Silent"]["mean"]),
        "search_paper_gain_ci95": [_round(x) for x in sf["paper - Silent"]["ci95"]],
        "validation_seed": check["seed"],
        "validation_people": check["people"],
        "validation_gain": _round(vf["tuned - Silent"]["mean"]),
        "validation_gain_ci95": [_round(x) for x in vf["tuned - Silent"]["ci95"]],
        "validation_paper_gain": _round(vf["paper - Silent"]["mean"]),
        "validation_paper_gain_ci95": [_round(x) for x in vf["paper - Silent"]["ci95"]],
        "validation_tuned_vs_paper": _round(vf["tuned - paper"]["mean"]),
        "validation_tuned_vs_paper_ci95": [_round(x) for x in vf["tuned - paper"]["ci95"]],
        "package_version": result["package_version"],
    }
    lines += ["", "[tuning]                        # where [planner.cost] comes from (`tune`)"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in prov.items()]
    return "\n".join(lines) + "\n"


def _table(figs: dict) -> list[str]:
    lines = [
        "| robot | shared reward (mean ± SE) | completed | messages per trial "
        "(command / inform / ask) |",
        "|---|---|---|---|",
    ]
    for c, f in figs["conditions"].items():
        kinds = " / ".join(f"{v:.1f}" for v in f["messages_by_type"].values())
        lines.append(
            f"| {c} | {f['mean']:.1f} ± {f['se']:.1f} | {f['completed']}/{f['n']} | {kinds} |"
        )
    return lines


def report(result: dict, check: dict, protocol_file: str, figure_dir: str) -> str:
    """docs/cost_shaping.md: the search and the validation side by side."""
    sf, vf = result["figures"], check["figures"]
    best = ", ".join(
        f"`{k}` = {_round(v)} (paper {_round(result['paper_cost'][k])})"
        for k, v in result["best"]["params"].items()
    )
    sets = ", ".join(f"`{k}={v}`" for k, v in result["sets"].items()) or "none"
    space = "; ".join(
        f"`{k}` in [{r['low']}, {r['high']}]" + (" (log)" if r["log"] else "")
        for k, r in result["space"].items()
    )
    rows = [
        "| paired difference (95 % t CI) | search (seed "
        f"{result['pilot_seed']}, {sf['people']} people) | validation (seed {check['seed']}, "
        f"{vf['people']} fresh people) |",
        "|---|---|---|",
    ]
    for name in sf["contrasts"]:
        rows.append(
            f"| CommPlan {name.replace('paper', '(paper cost)').replace('tuned', '(tuned)')}"
            f" | {format_ci(sf['contrasts'][name])} | {format_ci(vf['contrasts'][name])} |"
        )
    return "\n".join(
        [
            "# Shaping CommPlan's cost model (issue 32)",
            "",
            f"Generated by `{result['command']}` (package {result['package_version']}); do not edit "
            "by hand.",
            "",
            'The paper: "specifying the cost model can be challenging ... algorithmic approaches that '
            "can shape the cost model will be particularly useful.\" Here the planner's price of a "
            "message (`[planner.cost]`, read by CommPlan's planner alone) is searched apart from the "
            "shared reward the study reports, which stays Eq. 1 with `[communication]`'s values "
            "(`tests/test_cost.py`, the separation test).",
            "",
            "## How",
            "",
            f"- Objective: {result['objective']}. Silent does not read the planner's cost, so its "
            "trials ran once.",
            f"- Space: {space}.",
            f"- Optuna TPE (sampler seed {result['sampler_seed']}, trial i drawn with seed + i; the "
            f"first {result['startup']} trials include the paper's cost, trial 0), successive halving "
            f"over people at {result['rungs']} (eta {result['eta']}): {result['trials']} trials, "
            f"{result['completed']} on all {result['people']} people, {result['pruned']} pruned. "
            f"Settings: {sets}.",
            f"- Best: {best} (trial {result['best']['number']}).",
            f"- Validation: the best cost and the paper's, against Silent, on {vf['people']} fresh "
            f"pilot people (population seed {check['seed']}; the search's was {result['pilot_seed']}, "
            "the study's participants were never used).",
            f'- Written into `{protocol_file}` (`extends = "hri2020"`) with its provenance in '
            "`[tuning]`.",
            "",
            "## Search and validation side by side",
            "",
            *rows,
            "",
            "A gain on the search's people that shrinks on the fresh ones is what the search fitted to "
            "its own people (the winner's curse of picking the best of many noisy candidates).",
            "",
            f"**Search** (seed {result['pilot_seed']}):",
            "",
            *_table(sf),
            "",
            f"**Validation** (seed {check['seed']}):",
            "",
            *_table(vf),
            "",
            f"![optimisation history]({figure_dir}cost_shaping-history.png)",
            "",
            f"![objective against each parameter]({figure_dir}cost_shaping-parameters.png)",
            "",
            "## Using it",
            "",
            "A protocol's `[planner.cost]` (every field optional; left out: `[communication]`'s):",
            "",
            "```toml",
            "[planner.cost]",
            "h_rc_s = 1.5                # at most [communication]'s: "
            "s_RC remembers t_RC that long",
            "commitment_bonus = 0.5",
            "commitment_penalty = -5.0",
            "",
            "[planner.cost.inform]        # also [planner.cost.command], [planner.cost.ask]",
            "rho_a = 0.4",
            "rho_b = 15.0",
            "```",
            "",
            "Only CommPlan's planner reads it (Silent and Hand-crafted plan with no messages and keep "
            "the study's tables); a log's `planner_settings` records it as `cost`. The speech time a "
            "message takes is priced by the robot's model of her, `[human_model] listen_slowdown`, "
            "and is searched as that field. Without the table the robot is the paper's, byte for "
            "byte.",
            "",
            "A space file names each searched field with a range (`low`, `high`, optionally "
            "`log = true`), e.g. `docs/cost_shaping-space.toml`. `tune` keeps everything in `--out`: "
            "`tune.sqlite3` (Optuna's storage), `silent-SEED.json` (the Silent trials, run once), "
            "`search.json` (the settings; a resumed search must have the same ones, `--trials` may "
            "grow), `history.png`, `parameters.png`, `search-result.json`, and the validation's "
            "`validation-SEED*.json`. Rerun the same command after a kill: finished trials are kept, "
            "a trial the kill interrupted is marked failed and its candidate run again (trial i is "
            "drawn by TPE seeded with sampler seed + i, so the resumed search proposes what an "
            "unbroken one would). `--dask ADDRESS` runs the trials on a Dask scheduler, as "
            "`sweep`, `headroom` and `calibrate` now also do.",
            "",
            "## Not done here",
            "",
            "The replication with the tuned cost (issue 32's last Must-show item) takes hours of "
            f"trials; it is run by `commplan-study replicate --protocol {Path(protocol_file).stem} --out DIR` "
            "(the protocol's own planner budget, 300 DESPOT trials a decision: more than the search's, "
            "and more search exploits a mispriced model more).",
            "",
        ]
    )
