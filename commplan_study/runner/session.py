"""One participant's session, trial by trial, the way an experimenter runs a person."""

from __future__ import annotations

import json
import os
import sys

from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.schedule import PlannedTrial, participant_id, participant_index
from commplan_study.errors import BadInput
from commplan_study.runner.directory import open_study
from commplan_study.runner.executors import InlineExecutor
from commplan_study.runner.study import pending, refuse_sealed, run_trials
from commplan_study.vocabulary import NEEDS_TRUE_PARAMS


def parse_participant(participant: str) -> int:
    """k of a participant id like P03 (or 3); BadInput (field `participant`) otherwise."""
    k = participant_index(participant)
    if k is None:
        raise BadInput(
            "expected an id like P03 (or 3)", field="participant", value=repr(participant)
        )
    return k


def participant_session(study, k: int) -> list[PlannedTrial]:
    """Participant k's planned trials, in order; BadInput if the study does not plan k."""
    if k > len(study.schedule):
        raise BadInput(
            f"{study.root} plans P01..P{len(study.schedule):02d}; extend the study "
            f"to {k} participants first",
            field="participant",
            value=participant_id(k),
        )
    return study.schedule[k - 1]


def check_human_for_conditions(protocol: Protocol, kind: str) -> None:
    """BadInput (one line naming the protocol and the field) if a condition needs a simulated
    person's own parameters (Oracle-params) and the human is not simulated."""
    told = [c for c in NEEDS_TRUE_PARAMS if c in protocol.study.conditions]
    if told and kind != "simulated":
        raise BadInput(
            f"{protocol.path}: field study.conditions: {told[0]} is told a simulated person's "
            f"own parameters; a {kind} human has none (simulated humans only)"
        )


def run_session(
    protocol: Protocol | str | os.PathLike,
    out: str | os.PathLike,
    participant: str,
    human: tuple[str, str | None] = ("simulated", None),
    *,
    wait: bool = True,
    participants: int | None = None,
    stdin=None,
    stderr=None,
) -> dict:
    """One participant's session, in order, the way an experimenter runs a person: each trial
    starts on Enter (unless `wait` is False). Completed trials are skipped; stopping (EOF,
    Ctrl-C) loses nothing, the same command continues where it stopped."""
    stdin, stderr = stdin or sys.stdin, stderr or sys.stderr
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    k = parse_participant(participant)
    pid = participant_id(k)
    check_human_for_conditions(protocol, human[0])  # before the study directory is made
    refuse_sealed(protocol)  # a confirmation's people: `replicate --confirm` alone
    with open_study(protocol, out, participants=participants) as study:
        session = participant_session(study, k)
        todo = pending(study, session)
        n = len(session)
        if human[0] == "recorded":  # before the first trial: her recordings fit this study
            for warning in _recording_warnings(study.protocol, todo, human[1]):
                print(f"WARNING: {warning}", file=stderr)

        def before(t: PlannedTrial) -> bool:
            what = f"{t.condition}" + (
                " (training)" if t.training else f", repetition {t.repetition}"
            )
            print(f"{pid} trial {t.position}/{n}: {what}", file=stderr)
            if not wait:
                return True
            print("  press Enter to start (Ctrl-D to stop here) ", end="", file=stderr, flush=True)
            if not stdin.readline():
                print(
                    f"\n{pid}: session stopped before trial {t.position}; the same command "
                    "continues it",
                    file=stderr,
                )
                return False
            return True

        def after(t: PlannedTrial, result: dict | None) -> None:
            if result is not None:
                s = result["summary"]
                task = "task done" if s["completed"] else "task NOT done (step limit)"
                print(
                    f"  trial logged: {task}, shared reward "
                    f"{s['shared_reward']:.1f}, {s['task_time_s']:.1f} s, {s['n_robot_comm']} "
                    f"robot messages -> {t.log_path}",
                    file=stderr,
                )

        if not todo:
            print(f"{pid}: every trial of the session is completed already", file=stderr)
            stats = {"ran_now": 0}
        else:
            stats = run_trials(
                study, todo, InlineExecutor(), 1, human=human, before=before, after=after
            )
        status = study.status()
        mine = [status[(t.participant, t.position)] for t in session]
    return {
        "participant": pid,
        "planned": n,
        "completed": mine.count("completed"),
        "ran_now": stats["ran_now"],
        "skipped": n - len(todo),
        "failed": mine.count("failed"),
        "study": str(study.root),
    }


def _recording_warnings(protocol: Protocol, todo: list[PlannedTrial], path: str) -> list[str]:
    """`log.check_recording` of every trial's recording: BadInput (before anything
    runs) where her task differs from the study's, else the warnings of other protocols."""
    from commplan_study.assembly import assemble
    from commplan_study.files import recording_for
    from commplan_study.log import check_recording
    from commplan_study.trial.loop import comm_record

    a = assemble(protocol)
    task, comm_params = a.task, comm_record(a.comm)
    # as the log's metadata records them (JSON: tuples become lists)
    task_info, comm_params = (
        json.loads(json.dumps(task.info())),
        json.loads(json.dumps(comm_params)),
    )
    out = []
    for t in todo:
        warning = check_recording(
            recording_for(path, t.log_name), protocol.sha256, task_info, comm_params
        )
        if warning:
            out.append(warning)
    return out
