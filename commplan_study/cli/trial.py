"""The commands of the walking skeleton: model-info, trial, demo."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from commplan_study.errors import BadInput


def nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def positive_int(text: str) -> int:
    v = nonneg_int(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected a positive integer, got 0")
    return v


def add_parser(sub) -> None:
    p = sub.add_parser("model-info", help="sizes of the task MMDP and the robot's decision model")
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_model_info)

    p = sub.add_parser("trial", help="one trial against a simulated participant, logged to MCAP")
    p.add_argument("--condition", default=None,
                   help="Silent, Hand-crafted, CommPlan (default), Oracle, or greedy (placeholder)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="trial seed (default 0)")
    p.add_argument("--out", required=True, help="the MCAP log to write")
    p.add_argument("--participant", type=positive_int, default=1,
                   help="index k of the simulated participant in the default population (default 1)")
    p.add_argument("--study-seed", type=nonneg_int, default=0,
                   help="seed of the population draw (default 0)")
    p.add_argument("--max-steps", type=positive_int, default=None, help="step limit (default 1500)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the trial at the task timestep (0.3 s per step), as a live session")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    p.set_defaults(func=run_trial_command)

    p = sub.add_parser("inspect", help="read a trial log: metadata, summary, completeness")
    p.add_argument("log", help="an MCAP trial log")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_inspect)

    p = sub.add_parser("demo", help="the embedded default: a small simulated study, its analysis "
                                    "and a replay file")
    p.add_argument("--out", default="demo-out", help="output directory (default ./demo-out)")
    p.set_defaults(func=run_demo)


def emit(args, payload: dict, lines: list[str]) -> None:
    """What every command prints: with --json one JSON document on stdout, else the lines."""
    if getattr(args, "json", False):
        json.dump(payload, sys.stdout, indent=2, sort_keys=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(lines))


def run_model_info(args) -> int:
    from commplan_study import models

    info = models.model_info()
    lines = [f"{k:>16}: {v}" for k, v in info.items()]
    emit(args, info, lines)
    return 0


def check_output_file(out: Path, flag: str, suffix: str) -> None:
    """An output file argument: not a directory, in a directory that exists and is writable."""
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise BadInput(f"{flag} {out}: is a directory, expected a file name ending in {suffix}")
    if not parent.is_dir():
        raise BadInput(f"{flag} {out}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise BadInput(f"{flag} {out}: directory {parent} is not writable")


def one_trial(condition: str | None, seed: int, out: Path, *, participant: int = 1,
              study_seed: int = 0, max_steps: int | None = None, realtime: bool = False) -> dict:
    """Run one logged trial of `condition` against simulated participant k; returns the summary."""
    from commplan_study import models
    from commplan_study.log import TrialLogWriter
    from commplan_study.participants import DEFAULT_POPULATION, SimulatedHuman
    from commplan_study.trial import DEFAULT_MAX_STEPS, make_policy, run_trial, trial_metadata

    condition = condition or "CommPlan"
    if seed < 0:
        raise BadInput(f"--seed: must be a non-negative integer, got {seed}")
    task, comm_model = models.default_task(), models.default_comm()
    policy = make_policy(condition, task, comm_model)
    check_output_file(out, "--out", ".mcap")
    human = SimulatedHuman(task, DEFAULT_POPULATION.participant(study_seed, participant), comm_model)
    meta = trial_metadata(condition=condition, seed=seed, task=task, comm_model=comm_model,
                          human=human, participant=f"P{participant:02d}")
    writer = TrialLogWriter(out, meta)
    summary = run_trial(task, comm_model, policy, human, seed, writer=writer,
                        max_steps=max_steps or DEFAULT_MAX_STEPS,
                        pace_s=task.params.timestep_s if realtime else None)
    return summary


def run_trial_command(args) -> int:
    out = Path(args.out)
    t0 = time.perf_counter()
    summary = one_trial(args.condition, args.seed, out, participant=args.participant,
                        study_seed=args.study_seed, max_steps=args.max_steps,
                        realtime=args.realtime)
    wall = time.perf_counter() - t0
    payload = {**summary, "log": str(out)}
    lines = [f"trial written to {out} ({wall:.2f} s wall)"] + [
        f"{k:>14}: {v}" for k, v in summary.items()]
    emit(args, payload, lines)
    return 0


def run_demo(args) -> int:
    """The embedded default: the `quick` protocol's simulated study (Silent, Hand-crafted and
    CommPlan against simulated participants), its analysis, and a Rerun file of one CommPlan trial.
    Each step is the command a user would run; rerunning the demo resumes the same study."""
    from commplan_study import cli

    out = Path(args.out)
    study = out / "study"
    steps = [
        ["run", "quick", "--out", str(study)],
        ["analyze", str(study)],
    ]
    for argv in steps:
        print(f"\n$ commplan-study {' '.join(argv)}", file=sys.stderr)
        status = cli.main(argv)
        if status != 0:
            return status
    logs = sorted((study / "logs").glob("P01/*CommPlan*.mcap"))
    if logs:
        rrd = out / "P01-CommPlan.rrd"
        argv = ["replay", str(logs[0]), "--save", str(rrd)]
        print(f"\n$ commplan-study {' '.join(argv)}", file=sys.stderr)
        status = cli.main(argv)
        if status != 0:
            return status
    print(f"\ndemo written to {out}/: the study (logs, manifest) in {study}/, Table 1 and the "
          f"statistics in {study}/results/, a replay in {out}/P01-CommPlan.rrd (open it with "
          f"`rerun {out}/P01-CommPlan.rrd`)")
    return 0


def run_inspect(args) -> int:
    from commplan_study.log import read_trial

    log = read_trial(args.log)
    payload = {"log": str(log.path), "complete": log.complete, "steps_read": len(log.records),
               "utterances": len(log.utterances), "summary": log.summary,
               "problems": log.problems, "metadata": log.metadata}
    state = "complete" if log.complete else "INCOMPLETE"
    lines = [f"{log.path}: {state}, {len(log.records)} steps, {len(log.utterances)} utterances"]
    lines += [f"  problem: {p}" for p in log.problems]
    if log.summary:
        lines += [f"{k:>16}: {v}" for k, v in log.summary.items()]
    for k in ("study", "participant", "condition", "repetition", "seed", "human_source"):
        lines.append(f"{k:>16}: {log.metadata.get(k)}")
    emit(args, payload, lines)
    return 0
