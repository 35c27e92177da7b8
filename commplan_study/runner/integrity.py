"""What a study directory holds, checked: `verify` (every completed trial's log present, complete
and with the sha256 the driver recorded at completion) and `status` (done, running or
interrupted, to do, and the command that resumes). Both only read: the manifest is opened
read-only, so they can be run while a study runs; `analyze` runs both before it reports.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
from dataclasses import dataclass
from pathlib import Path

from commplan_study.errors import BadInput
from commplan_study.files import sha256_file
from commplan_study.runner.directory import LOCK, PROTOCOL_COPY
from commplan_study.runner.manifest import (
    MANIFEST,
    read_assigned,
    read_returned,
    read_meta,
    read_trials,
    stored_forms,
)
from commplan_study.runner.phases import forms_owed
from commplan_study.vocabulary import DEMO_PROTOCOL, STAGES_DIR


@dataclass
class LogProblem:
    participant: str
    position: int
    log: Path
    problem: str

    def line(self) -> str:
        return f"{self.log}: {self.problem}"

    def to_json(self) -> dict:
        return {
            "participant": self.participant,
            "position": self.position,
            "log": str(self.log),
            "problem": self.problem,
        }


def _rows(study: Path):
    manifest = study / MANIFEST
    if not manifest.is_file():
        hint = _inner_study_hint(study)
        raise BadInput(f"{study}: not a study directory (no {MANIFEST}){hint}")
    rows = read_trials(manifest)
    if "sha256" not in rows.columns:  # a manifest made before sha256 was recorded
        rows["sha256"] = None
    return rows


def _inner_study_hint(path: Path) -> str:
    """'; the study is PATH/study' when `path` is a `replicate`/`demo` output folder."""
    inner = path / "study"
    return (
        f"; the study is {inner} (this is a replicate/demo output)"
        if (inner / MANIFEST).is_file()
        else ""
    )


def _describe_damage(path: Path) -> str:
    """Why a log whose sha256 changed is bad: truncated/damaged (it reads incomplete) or altered."""
    from commplan_study.log import read_trial

    try:
        log = read_trial(path, verify=False)
    except BadInput as exc:
        return f"unreadable ({str(exc).removeprefix(f'{path}: ')})"
    if not log.complete:
        return (
            f"truncated or damaged: sha256 differs from the one recorded at completion; "
            f"{len(log.records)} steps readable, {'; '.join(log.problems)}"
        )
    return "altered: sha256 differs from the one recorded at completion (it still reads complete)"


def verify(study: str | os.PathLike) -> dict:
    """Every completed trial's log checked against the manifest: `bad` (missing, truncated,
    altered: LogProblem each), `unverified` (completed rows with no sha256 recorded, an older
    study: their logs are read instead and must be complete with the stored summary)."""
    study = Path(study)
    rows = _rows(study)
    bad, unverified, ok = [], [], 0
    for r in rows[rows["status"] == "completed"].itertuples(index=False):
        path = study / str(r.log_path)
        key = (str(r.participant), int(r.position))
        if not path.is_file():
            bad.append(LogProblem(*key, path, "missing: completed in the manifest, no file"))
            continue
        if isinstance(r.sha256, str) and r.sha256:
            if sha256_file(path) == r.sha256:
                ok += 1
            else:
                bad.append(LogProblem(*key, path, _describe_damage(path)))
            continue
        # no sha256 recorded: the best check left is that the log reads complete and agrees with
        # the manifest's summary
        unverified.append(str(path))
        from commplan_study.log import read_trial, summaries_agree  # only for these: slow

        try:
            log = read_trial(path)
        except BadInput as exc:
            bad.append(LogProblem(*key, path, f"unreadable ({exc})"))
            continue
        stored = json.loads(r.summary_json) if isinstance(r.summary_json, str) else {}
        if not log.complete:
            bad.append(LogProblem(*key, path, f"truncated: {'; '.join(log.problems)}"))
        elif summaries_agree(stored, log.summary):
            bad.append(
                LogProblem(
                    *key,
                    path,
                    "altered: its summary differs from the manifest's "
                    f"in {', '.join(summaries_agree(stored, log.summary))}",
                )
            )
        else:
            ok += 1
    return {
        "study": str(study),
        "completed": ok + len(bad),
        "ok": ok,
        "bad": bad,
        "unverified": unverified,
        "forms_missing": forms_missing(study, rows),
    }


def forms_missing(study: Path, rows) -> dict[str, list[str]]:
    """The forms not stored of each participant of a live study whose every trial is done (what
    a crash after her last trial leaves): `analyze` would leave her out of the scales."""
    owed = _owed(study, rows)
    done = rows.groupby(rows["participant"].astype(str))["status"].agg(
        lambda s: bool((s == "completed").all())
    )
    return {p: f for p, f in owed.items() if done.get(p, False)}


def _owed(study: Path, rows) -> dict[str, list[str]]:
    """`phases.forms_owed`, but of those who returned: they owe nothing."""
    returned = read_returned(study / MANIFEST)
    owed = forms_owed(rows, stored_forms(study / MANIFEST))
    return {p: f for p, f in owed.items() if p not in returned}


def driver_running(study: Path) -> bool | None:
    """Whether a `run` or `session` holds the study's lock now (None: cannot tell). A shared lock
    is taken and dropped at once: a driver starting in that microsecond would be refused."""
    try:
        fd = os.open(study / LOCK, os.O_RDONLY)
    except FileNotFoundError:
        return False
    except OSError:
        return None
    try:
        fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    else:
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def resume_commands(study: Path, rows, meta: dict, owed: dict | None = None) -> list[str]:
    """The command that finishes the study: the pipeline's (`demo`, `replicate`) for a study
    inside its output, `session` for the first unfinished participant of a study with people
    (recorded or live; `owed`: forms not stored, per participant), named with how many more,
    else `run` on the study's own protocol copy."""
    from commplan_study.design.protocol import load_protocol

    parent = study.resolve().parent
    if study.name == "study" and (parent / STAGES_DIR).is_dir():
        out = str(study.parent) if str(study.parent) not in ("", ".") else "."
        if meta.get("protocol_name") == DEMO_PROTOCOL:
            return [shlex.join(["commplan-study", "demo", "--out", out])]
        return [
            shlex.join(["commplan-study", "replicate", "--protocol", "PROTOCOL", "--out", out])
            + "   (PROTOCOL: the one the replication was made with, "
            f"{meta.get('protocol_name', '?')})"
        ]
    copy = study / PROTOCOL_COPY
    todo = rows[rows["status"] != "completed"]
    sources = set(rows["human_source"].dropna().astype(str)) if "human_source" in rows else set()
    if read_assigned(study / MANIFEST):  # an online study: its one server continues it all
        return [shlex.join(["commplan-study", "serve", str(copy), "--study", str(study)])]
    if sources & {"live", "recorded"}:
        # one command: the first unfinished participant's session; the others are the same
        # command with their id (a line each for 14 people was a screenful)
        human = "browser" if "live" in sources else "recorded:PATH"
        people = sorted(set(todo["participant"].astype(str)) | set(owed or ()))
        if not people:
            return []
        line = shlex.join(
            [
                "commplan-study",
                "session",
                str(copy),
                "--study",
                str(study),
                "--participant",
                people[0],
                "--human",
                human,
            ]
        )
        rest = people[1:]
        if rest:
            others = rest[0] if len(rest) == 1 else f"{rest[0]}..{rest[-1]}"
            line += f"   (then {others}, {len(rest)} more, each with its own --participant)"
        return [line]
    argv = ["commplan-study", "run", str(copy), "--out", str(study)]
    try:
        planned = load_protocol(copy).study.participants
    except BadInput:
        planned = None
    n = meta.get("participants")
    if n is not None and planned is not None and int(n) != planned:
        argv += ["--participants", str(n)]
    return [shlex.join(argv)]


def status(study: str | os.PathLike) -> dict:
    """The state of every planned trial: `done`, `running` (a driver holds the study now) or
    `interrupted` (a row left running by a driver that died), `failed`, `to_do` (planned),
    `withdrawn` (not done by a participant who returned), each participant's counts, and
    `resume` (the commands that finish the study; [] when complete)."""
    study = Path(study)
    rows = _rows(study)
    meta = read_meta(study)
    live = driver_running(study)
    state = (
        rows["status"]
        .astype(str)
        .map(
            {
                "completed": "done",
                "planned": "to_do",
                "failed": "failed",
                "running": "running" if live else "interrupted",
            }
        )
    )
    # a participant who returned (quit an online study): what she did not finish is withdrawn,
    # not to do: nothing resumes it (her slot's order of conditions went to another)
    returned = set(read_returned(study / MANIFEST))
    gone = rows["participant"].astype(str).isin(returned) & (state != "done")
    state = state.where(~gone.to_numpy(), "withdrawn")
    counts = {
        k: int((state == k).sum())
        for k in ("done", "running", "interrupted", "failed", "to_do", "withdrawn")
    }
    participants = {}
    for p, s in zip(rows["participant"].astype(str), state):
        participants.setdefault(p, dict.fromkeys(counts, 0))[s] += 1
    # a live study's forms: a participant whose trials are done is not, until her forms are
    owed = _owed(study, rows)
    for p, forms in owed.items():
        participants.setdefault(p, dict.fromkeys(counts, 0))["forms_to_do"] = len(forms)
    n_forms = sum(len(f) for f in owed.values())
    not_done = len(rows) - counts["done"] - counts["withdrawn"] + n_forms
    return {
        "study": str(study),
        "planned": len(rows),
        **counts,
        "forms_to_do": n_forms,
        "forms": owed,
        "not_done": not_done,
        "driver_running": live,
        "participants": participants,
        "resume": resume_commands(study, rows, meta, owed) if not_done else [],
    }


def not_done_text(st: dict) -> str:
    """'4 of 12 trials not done (2 interrupted, 2 to do)', and the forms not stored of a live
    study ('2 forms not stored: P05 questionnaire CommPlan, open-ended')."""
    parts = [
        f"{st[k]} {k.replace('_', ' ')}"
        for k in ("running", "interrupted", "failed", "to_do")
        if st[k]
    ]
    trials = st["not_done"] - st.get("forms_to_do", 0)
    text = [f"{trials} of {st['planned']} trials not done ({', '.join(parts)})"] if trials else []
    if st.get("forms_to_do"):
        which = "; ".join(f"{p} {', '.join(f)}" for p, f in st["forms"].items())
        n = st["forms_to_do"]
        text.append(f"{n} form{'s' if n != 1 else ''} not stored ({which})")
    return "; ".join(text)
