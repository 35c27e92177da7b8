"""The commands of one trial: model-info, trial, inspect."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from commplan_study.cli.args import nonneg_int, participant_number, positive_int
from commplan_study.cli.output import emit
from commplan_study.design import BUILTIN

# the library is imported by each command when it runs, so that a command pays only for its own


def add_parser(sub) -> None:
    p = sub.add_parser("model-info", help="sizes of the task MMDP and the robot's decision model")
    p.add_argument(
        "--protocol",
        default="hri2020",
        help=f"whose task and communication model: a file or a built-in name "
        f"({', '.join(BUILTIN)}; default hri2020)",
    )
    p.add_argument("--json", action="store_true", help="one JSON document on stdout")
    p.set_defaults(func=run_model_info)

    p = sub.add_parser("trial", help="one trial against a simulated participant, logged to MCAP")
    p.add_argument(
        "--condition",
        default=None,
        help="Silent, Hand-crafted, CommPlan (default), Oracle, Oracle-params (told the "
        "simulated person's own parameters), or greedy",
    )
    p.add_argument("--seed", type=nonneg_int, default=0, help="trial seed (default 0)")
    p.add_argument("--out", required=True, help="the MCAP log to write (a new file)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument(
        "--protocol",
        default="hri2020",
        help=f"whose population, task, communication and planner settings: a file or "
        f"a built-in name ({', '.join(BUILTIN)}; default hri2020)",
    )
    p.add_argument(
        "--participant",
        type=participant_number,
        default=1,
        help="which simulated person: the study's participant N (3 or P03), drawn as "
        "`run` draws her (default 1)",
    )
    p.add_argument(
        "--study-seed",
        type=nonneg_int,
        default=None,
        help="draw the participant from the population with this seed instead "
        "(default: the protocol's [study] seed)",
    )
    p.add_argument(
        "--model",
        default=None,
        help="the interim model file (from `learn`) the robot uses (default: the embedded one)",
    )
    p.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help="step limit (default: the protocol's [study] max_steps; hri2020: 1500)",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="pace the trial at the task timestep (0.3 s per step), as a live session",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    p.set_defaults(func=run_trial_command)

    p = sub.add_parser(
        "inspect",
        help="read a trial log: metadata, summary, completeness "
        "(exit status 0 complete, 1 incomplete, 2 not a trial log)",
    )
    p.add_argument("log", help="an MCAP trial log")
    p.add_argument(
        "--dialogue",
        action="store_true",
        help="also print every utterance: step, time, speaker and message",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="one JSON document on stdout (full precision; with --dialogue, `dialogue`)",
    )
    p.set_defaults(func=run_inspect)


def run_model_info(args) -> int:
    from commplan_study.design.protocol import load_protocol

    proto = load_protocol(args.protocol)
    domain = proto.domain
    info = domain.model_info(domain.task(proto), domain.comm(proto))
    emit(args, info, [f"{k:>16}: {v}" for k, v in info.items()])
    return 0


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class _StepProgress:
    """`run_trial`'s progress(n), after each step: on a terminal one line rewritten every step
    (step, limit, seconds); in a log file or pipe the first step and then a line every `every_s`
    seconds, so an hri2020 trial's minute or two is never silent and a log stays short."""

    def __init__(self, limit: int, every_s: float = 5.0):
        self.limit, self.every_s = limit, every_s
        self.t0 = self.said_at = time.monotonic()
        self.tty = sys.stderr.isatty()

    def __call__(self, n: int) -> None:
        now = time.monotonic()
        said = f"trial: step {n} of at most {self.limit}, {now - self.t0:.0f} s"
        if self.tty:
            print(f"\r{said}", end="", file=sys.stderr, flush=True)
        elif n == 1 or now - self.said_at >= self.every_s:
            self.said_at = now
            _say(said)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr, flush=True)


def one_trial(
    condition: str | None,
    seed: int,
    out: Path,
    *,
    participant: int = 1,
    study_seed: int | None = None,
    max_steps: int | None = None,
    realtime: bool = False,
    overwrite: bool = False,
    model: Path | None = None,
    protocol: str = "hri2020",
    progress: bool = False,
) -> dict:
    """Run one logged trial of `condition` against simulated participant k of the protocol's
    population, drawn with `study_seed` (default: the protocol's, so she is the study's
    participant k), with its task, communication and planner settings; returns the summary.
    `progress`: lines on stderr as it goes (preparing the robot, then the steps)."""
    from commplan_study.assembly import assemble
    from commplan_study.design.protocol import load_protocol
    from commplan_study.design.schedule import PlannedTrial
    from commplan_study.design.sealed import check_unsealed
    from commplan_study.errors import BadInput
    from commplan_study.files import check_output_file
    from commplan_study.log import TrialLogWriter
    from commplan_study.seeds import check_seed

    condition = condition or "CommPlan"
    check_seed(seed)
    proto = load_protocol(protocol)
    if condition not in proto.domain.conditions:
        raise BadInput(
            f"unknown condition {condition!r} of the {proto.domain.name} domain; expected one "
            f"of {', '.join(proto.domain.conditions)}",
            field="condition",
        )
    check_output_file(out, ".mcap", field="out", overwrite=overwrite)
    if study_seed is None:
        study_seed = proto.study.seed
    check_unsealed(proto, study_seed, "study_seed")
    model = model if model is not None else proto.require_model()
    proto.domain.check_not_demonstrators(
        model, study_seed, [participant], "--study-seed/--participant"
    )
    if progress:  # after the quick checks: a bad argument is the one line said
        _say(f"trial: {condition}, seed {seed}, {who(participant, proto, study_seed)}")
        _say("trial: preparing the robot (compiling it; a first run also builds its tables)")
    a = assemble(proto)
    human = a.simulated_human(a.person(study_seed, participant))
    # the robot a study's trial of this condition has (Oracle-params: told her own parameters)
    trial = PlannedTrial(
        participant=f"P{participant:02d}",
        participant_index=participant,
        position=1,
        condition=condition,
        repetition=1,
        training=False,
        seed=seed,
    )
    policy, personal = a.study_robot(trial, human, model_path=model)
    meta = a.metadata(
        condition=condition,
        seed=seed,
        human=human,
        study="",
        # her label is the study's only when she is the study's participant
        participant=f"P{participant:02d}"
        if study_seed == proto.study.seed
        else f"seed{study_seed}-P{participant:02d}",
        personal=personal,
    )
    writer = TrialLogWriter(out, meta)
    limit = max_steps or proto.study.max_steps
    steps = _StepProgress(limit) if progress else None
    if progress:
        _say(f"trial: running, logging to {out}")
    try:
        return a.run(
            policy,
            human,
            seed,
            writer=writer,
            max_steps=limit,
            pace_s=a.task.params.timestep_s if realtime else None,
            progress=steps,
        )
    finally:
        if steps is not None:
            steps.close()


def who(participant: int, proto, study_seed: int) -> str:
    """Which simulated person a trial has, and the seed that drew her."""
    k, name = f"P{participant:02d}", proto.study.name
    if study_seed == proto.study.seed:
        return f"{k} of {name}, drawn with its study seed {study_seed}"
    return f"participant {participant} of study seed {study_seed}, not {name}'s {k} (seed {proto.study.seed})"


def run_trial_command(args) -> int:
    out = Path(args.out)
    t0 = time.perf_counter()
    summary = one_trial(
        args.condition,
        args.seed,
        out,
        participant=args.participant,
        study_seed=args.study_seed,
        max_steps=args.max_steps,
        realtime=args.realtime,
        overwrite=args.overwrite,
        model=Path(args.model) if args.model else None,
        protocol=args.protocol,
        progress=True,
    )
    wall = time.perf_counter() - t0
    from commplan_study.design.protocol import load_protocol

    proto = load_protocol(args.protocol)  # read and checked once already: no numba here
    seed = proto.study.seed if args.study_seed is None else args.study_seed
    payload = {**summary, "log": str(out), "participant": args.participant, "study_seed": seed}
    lines = [
        f"trial written to {out} ({wall:.2f} s wall)",
        f"{'participant':>14}: {who(args.participant, proto, seed)}",
    ] + [f"{k:>14}: {_summary_value(k, v)}" for k, v in summary.items()]
    emit(args, payload, lines)
    return 0


def run_inspect(args) -> int:
    from commplan_study.log import read_trial

    log = read_trial(args.log)
    payload = {
        "log": str(log.path),
        "complete": log.complete,
        "steps_read": len(log.records),
        "utterances": len(log.utterances),
        "summary": log.summary,
        "problems": log.problems,
        "metadata": log.metadata,
    }
    # the log's completeness (its writer finished it) is not the task's (all meals done)
    state = "a whole log" if log.complete else "an INCOMPLETE log (its writer never finished it)"
    lines = [f"{log.path}: {state}, {len(log.records)} steps, {len(log.utterances)} utterances"]
    lines += [f"  problem: {p}" for p in log.problems]
    if log.summary:
        lines += [f"{k:>16}: {_summary_value(k, v)}" for k, v in log.summary.items()]
    if log.events:  # a live trial's pauses and reloads
        lines.append(
            f"{'events':>16}: " + ", ".join(f"{e['kind']} at step {e['step']}" for e in log.events)
        )
    for k in ("study", "participant", "condition", "repetition", "seed", "human_source"):
        value = log.metadata.get(k)
        if k == "study" and not value:
            value = "none (a standalone `trial`, not a study's)"
        lines.append(f"{k:>16}: {value}")
    if args.dialogue:
        dialogue = dialogue_rows(log)
        payload["dialogue"] = dialogue
        lines.append(f"{'dialogue':>16}: {len(dialogue)} utterance(s)")
        lines += [
            f"  step {d['step']:>4}  {d['t_s']:7.1f} s  {d['speaker']:<6} {d['message']}"
            for d in dialogue
        ]
    emit(args, payload, lines)
    return 0 if log.complete else 1  # scripts can tell a complete log from a partial one


def _summary_value(key: str, value) -> str:
    from commplan_study.log import timing_text

    if key == "timing":
        return timing_text(value)
    if key == "completed":  # the task's end, not the log's
        return f"{value} ({'the task done' if value else 'the step limit came first'})"
    return _shown(value)


def _shown(value):
    """A summary value as the text lines show it: a float to 2 decimals (--json has it whole)."""
    return f"{value:.2f}" if isinstance(value, float) else value


def dialogue_rows(log) -> list[dict]:
    """Every utterance of a log (`/commplan/comm`, foxglove.Log): its step (from its time and the
    timestep), time, speaker and message, in order."""
    out = []
    for u in log.utterances:
        t_s = u["timestamp"]["sec"] + u["timestamp"]["nsec"] / 1e9
        out.append(
            {
                "step": int(round(t_s / log.timestep_s)),
                "t_s": round(t_s, 3),
                "speaker": u.get("name", ""),
                "message": u.get("message", ""),
            }
        )
    return out
