"""A study directory, opened: validated against its protocol, locked, planned and recovered.

STUDY/
  protocol.toml       the exact protocol bytes (its sha256 is in the manifest)
  study.sqlite        the manifest (runner.manifest)
  logs/P01/01-training.mcap, logs/P01/02-CommPlan-r1.mcap, ...
  logs/P01/.partial/  logs of trials that did not finish (killed, failed), kept, never counted
"""

from __future__ import annotations

import fcntl
import os
import sys
from pathlib import Path

from commplan_study import __version__
from commplan_study.design.protocol import Protocol, parse_protocol, setting_differences
from commplan_study.design.schedule import PlannedTrial, make_schedule
from commplan_study.errors import BadInput
from commplan_study.files import sha256_file, write_atomic
from commplan_study.runner.manifest import MANIFEST, MANIFEST_SCHEMA_VERSION, Manifest, now_utc

PROTOCOL_COPY = "protocol.toml"
PARTIAL_DIR = ".partial"
LOCK = ".lock"  # held by the one driver of a study (runner.integrity reads it too)


def _creation_leftover(root: Path, name: str) -> bool:
    """What a `run` killed while creating the directory can leave behind: the protocol copy (or
    its temporary), the manifest's temporary and its SQLite journal, the lock, an empty logs/."""
    return (
        name in {PROTOCOL_COPY, f"{MANIFEST}.tmp", f"{MANIFEST}.tmp-journal", LOCK}
        or (name.startswith(f".{PROTOCOL_COPY}.") and name.endswith(".tmp"))
        or (name == "logs" and (root / name).is_dir() and not any((root / name).iterdir()))
    )


class Study:
    """An open study directory: validated against the protocol, locked, planned, recovered.

    Use `open_study(...)` as a context manager; one driver per study at a time (a POSIX lock on
    STUDY/.lock, released by the kernel if the driver dies)."""

    def __init__(
        self,
        root: Path,
        protocol: Protocol,
        manifest: Manifest,
        lock_fd: int,
        schedule: list[list[PlannedTrial]],
    ):
        self.root, self.protocol, self.manifest = root, protocol, manifest
        self._lock_fd = lock_fd
        self.schedule = schedule
        self.trials = [t for session in schedule for t in session]
        self.recovered = 0  # in-flight trials of a run that died, reset to planned
        self.damaged = 0  # completed trials whose log was missing or altered, reset
        # the in-flight trials of a run that died, each with where its partial log went (None:
        # it had written none), so that a session can say which trial was interrupted
        self.interrupted: list[tuple[PlannedTrial, Path | None]] = []

    def close(self) -> None:
        self.manifest.close()
        os.close(self._lock_fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # paths
    def log_path(self, t: PlannedTrial) -> Path:
        return self.root / t.log_path

    def tmp_path(self, t: PlannedTrial, attempt: int) -> Path:
        return self.root / "logs" / t.participant / f".{t.log_name}.a{attempt}.tmp"

    def keep_aside(self, t: PlannedTrial, path: Path) -> Path:
        """Move the remains of an attempt to logs/Pxx/.partial/<name>.<n>.mcap (n: next free)."""
        d = self.root / "logs" / t.participant / PARTIAL_DIR
        d.mkdir(parents=True, exist_ok=True)
        stem = t.log_name.removesuffix(".mcap")
        n = 1 + max(
            (
                int(p.name[len(stem) + 1 :].split(".")[0])
                for p in d.glob(f"{stem}.*.mcap")
                if p.name[len(stem) + 1 :].split(".")[0].isdigit()
            ),
            default=0,
        )
        dest = d / f"{stem}.{n}.mcap"
        os.replace(path, dest)
        return dest

    def status(self) -> dict[tuple[str, int], str]:
        return {k: r["status"] for k, r in self.manifest.rows().items()}

    def counts(self) -> dict[str, int]:
        st = self.status()
        mine = [st[(t.participant, t.position)] for t in self.trials]
        return {s: mine.count(s) for s in ("planned", "running", "completed", "failed")}

    def recover(self) -> None:
        """Make the directory agree with the manifest after whatever happened to the last driver."""
        rows = self.manifest.rows()
        leftovers: dict[str, list[Path]] = {}
        for d in (self.root / "logs").glob("P*"):
            for p in d.iterdir() if d.is_dir() else ():
                if p.name.startswith(".") and p.name.endswith(".tmp"):
                    leftovers.setdefault(f"{d.name}/{p.name[1:].rsplit('.a', 1)[0]}", []).append(p)
        reset, damaged = [], []
        for t in self.trials:
            row = rows[(t.participant, t.position)]
            final = self.log_path(t)
            kept = [
                self.keep_aside(t, p)  # in attempt order: the last is the latest
                for p in sorted(leftovers.get(f"{t.participant}/{t.log_name}", []), key=_attempt)
            ]
            if row["status"] == "completed":
                if not final.is_file() or sha256_file(final) != row["sha256"]:
                    if final.exists():
                        kept = self.keep_aside(t, final)
                        why = (
                            f"log altered after completion (kept as {kept.relative_to(self.root)})"
                        )
                    else:
                        why = "log missing after completion"
                    print(
                        f"warning: {t.participant} {t.log_name}: {why}; it will be rerun",
                        file=sys.stderr,
                    )
                    damaged.append(((t.participant, t.position), why))
                continue
            if final.exists():  # renamed into place but completion never recorded
                self.keep_aside(t, final)
            if row["status"] == "running":
                reset.append((t.participant, t.position))
                self.interrupted.append((t, kept[-1] if kept else None))
        self.manifest.reset(reset)
        for key, why in damaged:
            self.manifest.reset([key], note=why)
        self.recovered, self.damaged = len(reset), len(damaged)


def _attempt(tmp: Path) -> int:
    """The attempt number of a trial's temporary log, `.<log name>.a<attempt>.tmp`."""
    n = tmp.name.removesuffix(".tmp").rsplit(".a", 1)[-1]
    return int(n) if n.isdigit() else 0


def _same_settings_or_refuse(root: Path, protocol: Protocol) -> Protocol:
    """`protocol`'s bytes differ from the study's copy. If only comments or layout differ, the
    study goes on with its own copy (its sha256 is what the logs record); if a setting differs,
    BadInput says which."""
    copy = root / PROTOCOL_COPY
    try:
        theirs = parse_protocol(copy.read_bytes(), copy)
    except (OSError, BadInput) as exc:
        raise BadInput(f"{copy}: the study's copy of its protocol cannot be read ({exc})") from None
    changed = setting_differences(theirs, protocol)
    if not changed:
        print(
            f"note: {protocol.path} differs from {copy} only in comments or layout; "
            f"the study goes on with its own copy",
            file=sys.stderr,
        )
        return theirs
    shown = "; ".join(f"{k} = {a!r} there, {b!r} here" for k, a, b in changed[:3])
    more = f" (and {len(changed) - 3} more)" if len(changed) > 3 else ""
    raise BadInput(
        f"{protocol.path}: differs from the protocol {root} was run with ({copy}): "
        f"{shown}{more}; use that protocol or a new study directory"
    )


def _is_study(root: Path) -> bool:
    return (root / MANIFEST).is_file()


def _create(root: Path, protocol: Protocol, participants: int) -> None:
    if root.exists() and not root.is_dir():
        raise BadInput("exists and is not a directory", field="out", value=root)
    if root.is_dir():
        other = sorted(p.name for p in root.iterdir() if not _creation_leftover(root, p.name))
        if other:
            raise BadInput(
                f"exists and is not a study directory (no {MANIFEST}; "
                f"contains {', '.join(other[:3])}{' ...' if len(other) > 3 else ''})",
                field="out",
                value=root,
            )
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / "logs").mkdir(exist_ok=True)
        write_atomic(root / PROTOCOL_COPY, protocol.raw)
        Manifest.create(
            root / MANIFEST,
            {
                "schema_version": MANIFEST_SCHEMA_VERSION,
                "protocol_sha256": protocol.sha256,
                "protocol_name": protocol.study.name,
                "protocol_file": str(protocol.path),
                "study_seed": protocol.study.seed,
                "participants": participants,
                "model_file": str(protocol.model_path() or "embedded"),
                "model_sha256": protocol.domain.model_sha256(protocol.model_path()),
                "package_version": __version__,
                "created_utc": now_utc(),
            },
        )
    except OSError as exc:
        raise BadInput(
            f"cannot create the study directory ({exc.strerror})", field="out", value=root
        ) from None


def _lock(root: Path) -> int:
    fd = os.open(root / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        # a POSIX record lock: per process (pool workers do not inherit it), dropped on death
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise BadInput(f"{root}: another run or session is using this study right now") from None
    return fd


def open_study(
    protocol: Protocol,
    out: str | os.PathLike,
    *,
    participants: int | None = None,
    create: bool = True,
) -> Study:
    """Open (or create) STUDY for `protocol`, lock it, plan every trial and recover from a
    previous driver's death. A different protocol is refused; `participants` above the study's
    count extends it (earlier participants' rows unchanged)."""
    root = Path(out)
    model = protocol.require_model()
    # before anything is created: the model must exist, and must not have learned from these people
    protocol.domain.check_not_demonstrators(
        model,
        protocol.study.seed,
        range(1, (participants or protocol.study.participants) + 1),
        str(protocol.path),
    )
    if not _is_study(root):
        if not create:
            raise BadInput(f"{root}: not a study directory (no {MANIFEST})")
        _create(root, protocol, participants or protocol.study.participants)
    fd = _lock(root)
    try:
        manifest = Manifest(root / MANIFEST)
        stored = manifest.meta.get("protocol_sha256")
        if stored != protocol.sha256:
            protocol = _same_settings_or_refuse(root, protocol)
        n_stored = int(manifest.meta["participants"])
        if participants is not None and participants < n_stored:
            raise BadInput(
                f"{root} already has {n_stored} participants planned; a study can grow, not shrink",
                field="participants",
                value=participants,
            )
        n = participants or n_stored
        protocol.domain.check_not_demonstrators(
            model, protocol.study.seed, range(1, n + 1), str(protocol.path)
        )
        stored_model = manifest.meta.get("model_sha256")
        if stored_model is not None and stored_model != protocol.domain.model_sha256(model):
            raise BadInput(
                f"{protocol.path}: field human_model.model: the model file differs from "
                f"the one {root} was run with (sha256 {stored_model[:12]}...); use that "
                "model or a new study directory"
            )
        manifest.upgrade()  # an older study's manifest, held by this driver alone (the lock)
        schedule = make_schedule(protocol.study, n)
        manifest.plan([t for s in schedule for t in s])
        if n != n_stored:
            manifest.set_meta("participants", n)
        study = Study(root, protocol, manifest, fd, schedule)
        study.recover()
        return study
    except BaseException:
        os.close(fd)
        raise
