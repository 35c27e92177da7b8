"""`calibrate PROTOCOL`: fit the conflict channel on the paper's Silent row, on the pilot people.

    result = calibrate(load_protocol("hri2020"), workers=2)
    text = calibrated_text(protocol, result)     # the protocol with the fit written into it

The protocol's `[calibration]` names one population parameter (hri2020: `hesitation`); a
candidate m gives everyone that value (one row of means cannot tell a spread from a mean). At each
candidate the pilot people k = 1..n (`[pilot]` seed, never the study's participants nor the model's
demonstrators) each do one Silent trial with seed `seeds.benchmark_seed(pilot seed, k)`: the same
people, seeds and draws at every candidate (common random numbers), so the objective is a smooth
function of m and not a resampled one. Objective: the sum of squared standardised errors

    J(m) = ((mean task time - T) / SE_T)^2 + ((mean shared reward - R) / SE_R)^2

against Table 1's Silent row (T = 95.4 ± 4.0 s, R = -292.2 ± 24.4), minimised over the bounds by
scipy.optimize.minimize_scalar(method="bounded") (Brent's method: deterministic, so one protocol
and pilot seed give one fit).

Table 1's two Silent targets cannot both be met under Eq. 1: a silent robot's shared reward is
-1 per step minus 10 per collision, so 95.4 s (318 steps of 0.3 s) means a reward of -318 or less,
not -292.2 (which is 292 steps, 87.7 s). J weighs each miss by its SE, so task time (SE 13.3
steps) pulls harder than reward (SE 24.4): without collisions J is least at about 312 steps
(93.6 s, reward -312), within one SE of both.
"""

from __future__ import annotations

import math
import re
import sys
import time

import numpy as np
from scipy import optimize

from commplan_study import __version__
from commplan_study.benchmarks.sweep import _trial as sweep_trial
from commplan_study.design.protocol import Protocol, with_overrides
from commplan_study.design.sealed import check_unsealed
from commplan_study.errors import BadInput
from commplan_study.runner.executors import executor, stop_workers
from commplan_study.runner.study import trial_progress
from commplan_study.vocabulary import DEMONSTRATOR_SEED


def _se(x) -> float:
    return float(x.std(ddof=1) / math.sqrt(x.size))


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def candidate(m: float) -> dict:
    """The population distribution of a candidate value m: m for everyone (Table 1 gives one
    mean and its SE, which cannot tell a spread of the parameter from its mean)."""
    return {"kind": "fixed", "value": round(float(m), 6)}


def _pilot_protocol(protocol: Protocol, pilot_seed: int) -> Protocol:
    """The protocol whose pilot seed is `pilot_seed` (refused if it is the study's or the
    demonstrators')."""
    check_unsealed(protocol, pilot_seed, "pilot_seed")
    if pilot_seed == protocol.study.seed:
        raise BadInput(
            f"{pilot_seed} is the study's seed (study.seed): calibration runs on "
            f"pilot people, never on the study's participants",
            field="pilot_seed",
        )
    if pilot_seed == DEMONSTRATOR_SEED:
        raise BadInput(f"{pilot_seed} is the model's demonstrators' seed", field="pilot_seed")
    return protocol


def _silent_trial(raw: bytes, path: str, overrides: dict, k: int) -> dict:
    return sweep_trial(raw, path, overrides, "Silent", k)


def calibrate(
    protocol: Protocol,
    *,
    workers: int = 1,
    pilot_seed: int | None = None,
    participants: int | None = None,
    trials: int | None = None,
    log=_log,
    progress: bool = True,
    dask: str | None = None,
) -> dict:
    """The fit (module doc): `fitted`, `objective`, `evaluations` (every candidate's figures),
    the targets and the pilot people. `participants`, `trials` override the protocol's."""
    cal = protocol.settings.calibration
    if cal is None:
        raise BadInput(f"{protocol.path}: no [calibration] table", field="protocol")
    seed = protocol.settings.pilot.seed if pilot_seed is None else int(pilot_seed)
    _pilot_protocol(protocol, seed)
    n = participants or cal.participants
    effort = trials or cal.trials
    if n < 2:
        raise BadInput("expected at least 2 pilot people", field="participants", value=n)
    key = f"population.{cal.parameter}"
    raw = protocol.raw + f"\n# calibrate: pilot seed {seed}\n".encode()
    base = {"planner.budget.trials": effort}
    if seed != protocol.settings.pilot.seed:
        raw = re.sub(
            rb"(?m)^(\[pilot\][^\[]*?\nseed = )\d+",
            lambda mt: mt.group(1) + str(seed).encode(),
            raw,
        )
    with_overrides(protocol, {**base, key: candidate(cal.bounds[1])})  # validated before running
    evaluations: list[dict] = []
    cache: dict[float, float] = {}
    t_start = time.perf_counter()

    # at most maxiter + 1 candidates (scipy's bounded Brent), n trials each: the bar's total
    # in process, a process pool or a Dask cluster (runner.executors)
    with (
        executor(workers, dask) as (pool, _),
        trial_progress(
            progress,
            (cal.maxiter + 1) * n,
            0,
            first_run=protocol.domain.first_run_work(),
        ) as bar,
    ):

        def objective(m: float) -> float:
            m = float(m)
            if m in cache:
                return cache[m]
            t0 = time.perf_counter()
            over = {**base, key: candidate(m)}
            futs = [
                pool.submit(_silent_trial, raw, str(protocol.path), over, k)
                for k in range(1, n + 1)
            ]
            rows = []
            for f in futs:
                rows.append(f.result())
                if bar is not None:
                    bar.advance(bar.task_ids[0])
            time_s = np.array([r["summary"]["task_time_s"] for r in rows])
            reward = np.array([r["summary"]["shared_reward"] for r in rows])
            z_t = (time_s.mean() - cal.task_time_s) / cal.task_time_se
            z_r = (reward.mean() - cal.shared_reward) / cal.shared_reward_se
            j = float(z_t**2 + z_r**2)
            evaluations.append(
                {
                    "mean": m,
                    "distribution": candidate(m),
                    "objective": j,
                    "task_time_s": float(time_s.mean()),
                    "task_time_se": _se(time_s),
                    "shared_reward": float(reward.mean()),
                    "shared_reward_se": _se(reward),
                    "z_task_time": float(z_t),
                    "z_shared_reward": float(z_r),
                    "completed": int(sum(r["summary"]["completed"] for r in rows)),
                    "collisions": float(np.mean([r["conflicts"]["collisions"] for r in rows])),
                    "occlusion_stops": float(
                        np.mean([r["conflicts"]["occlusion_stops"] for r in rows])
                    ),
                    "wall_s": time.perf_counter() - t0,
                }
            )
            log(
                f"calibrate: evaluation {len(evaluations)} (<= {cal.maxiter + 1}): {cal.parameter} "
                f"{m:.4f} -> Silent {time_s.mean():.1f} s ± {_se(time_s):.1f}, reward "
                f"{reward.mean():.1f} ± {_se(reward):.1f}; objective {j:.3f} "
                f"({time.perf_counter() - t0:.0f} s; {(time.perf_counter() - t_start) / 60:.1f} "
                f"min in all)"
            )
            cache[m] = j
            return j

        try:
            res = optimize.minimize_scalar(
                objective,
                bounds=tuple(cal.bounds),
                method="bounded",
                options={"xatol": cal.xatol, "maxiter": cal.maxiter},
            )
        except KeyboardInterrupt:
            stop_workers(pool)
            raise
        best = min(evaluations, key=lambda e: e["objective"])
    return {
        "protocol": protocol.study.name,
        "parameter": cal.parameter,
        "fitted": best["mean"],
        "distribution": best["distribution"],
        "objective": best["objective"],
        "pilot_seed": seed,
        "participants": n,
        "trials": effort,
        "optimizer": {
            "method": "scipy.optimize.minimize_scalar(bounded)",
            "bounds": list(cal.bounds),
            "xatol": cal.xatol,
            "maxiter": cal.maxiter,
            "converged": bool(res.success),
            "nfev": int(res.nfev),
        },
        "targets": {
            "task_time_s": cal.task_time_s,
            "task_time_se": cal.task_time_se,
            "shared_reward": cal.shared_reward,
            "shared_reward_se": cal.shared_reward_se,
        },
        "best": best,
        "evaluations": evaluations,
        "wall_s": time.perf_counter() - t_start,
        "package_version": __version__,
    }


def calibrated_text(protocol: Protocol, result: dict) -> str:
    """The protocol's text with the fitted distribution in its `[population.PARAMETER]` table and
    the fit in `[calibration.result]` (replaced if there)."""
    text = protocol.raw.decode("utf-8")
    name = result["parameter"]
    d = result["distribution"]
    head = f"[population.{name}]"
    if head not in text:
        raise BadInput(f"{protocol.path}: no {head} table to write the fit into", field="protocol")
    start = text.index(head)
    end = text.find("\n[", start + len(head))
    end = len(text) if end < 0 else end + 1
    block = text[start:end].splitlines()
    # keep each line's comment; set kind, low and high
    values = [f'kind = "{d["kind"]}"'] + [f"{k} = {v}" for k, v in d.items() if k != "kind"]
    out, i = [block[0]], 0
    for line in block[1:]:
        body, sep, comment = line.partition("#")
        if re.match(r"\s*(kind|low|high|value|a|b|mean|sd)\s*=", body):
            if i < len(values):
                # the comment stays in its column (or one space after a longer value)
                pad = max(len(values[i]) + 1, len(body)) if sep else 0
                out.append(values[i].ljust(pad) + (sep + comment if sep else ""))
                i += 1
            elif sep:
                out.append(" " * len(body) + sep + comment)
            continue
        out.append(line)
    out[1:1] = values[i:] if i < len(values) else []
    text = text[:start] + "\n".join(out) + "\n" + text[end:]
    b = result["best"]
    table = (
        "[calibration.result]           # written by `commplan-study calibrate`\n"
        f"fitted = {result['fitted']:.6f}        # population.{name}\n"
        f"objective = {result['objective']:.4f}\n"
        f"pilot_seed = {result['pilot_seed']}\n"
        f"participants = {result['participants']}\n"
        f"trials = {result['trials']}\n"
        f"evaluations = {len(result['evaluations'])}\n"
        f"silent_task_time_s = {b['task_time_s']:.2f}\n"
        f"silent_task_time_se = {b['task_time_se']:.2f}\n"
        f"silent_shared_reward = {b['shared_reward']:.2f}\n"
        f"silent_shared_reward_se = {b['shared_reward_se']:.2f}\n"
        f"z_task_time = {b['z_task_time']:.3f}\n"
        f"z_shared_reward = {b['z_shared_reward']:.3f}\n"
        f'package_version = "{result["package_version"]}"\n'
    )
    if "[calibration.result]" in text:
        s0 = text.index("[calibration.result]")
        e0 = text.find("\n[", s0 + 1)
        text = text[:s0] + table + ("" if e0 < 0 else text[e0 + 1 :])
    else:
        text = text.rstrip("\n") + "\n\n" + table
    return text
