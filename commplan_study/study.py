"""The study runner: a study directory, its manifest, and running, resuming and sessions.

    STUDY/
      protocol.toml       the exact protocol bytes (its sha256 is in the manifest)
      study.sqlite        the manifest: table `trials` (one row per planned trial) and `study`
      logs/P01/01-training.mcap, logs/P01/02-CommPlan-r1.mcap, ...
      logs/P01/.partial/  logs of trials that did not finish (killed, failed), kept, never counted

No data loss (DESIGN.md, PsychoPy's lesson). Only the driver writes the manifest; workers only
write their trial's log, under a temporary name unique to the attempt. When a trial has finished
(the log writer fsyncs it), the driver hashes the file, renames it into place and then records
completion, sha256 and summary in one transaction. So at every instant

- a row `completed` has its log in place with that sha256: it is never rerun or overwritten;
- anything else on disk for a trial is the remains of an attempt that did not complete: on the
  next `run` or `session` (after the process died at any point) it is moved to `.partial/` and the
  trial is rerun from scratch.

Trials are independent and deterministic (seed from the schedule), so they run in any order on
any executor: in-process (1 worker), a process pool, or a Dask cluster (`Client.get_executor()` is
a `concurrent.futures` executor), and give the same summaries.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import fcntl
import hashlib
import json
import os
import sqlite3
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from commplan_study import __version__
from commplan_study.errors import BadInput, require_extra
from commplan_study.protocol import Protocol, load_protocol, parse_protocol
from commplan_study.schedule import PlannedTrial, make_schedule, participant_id

MANIFEST = "study.sqlite"
PROTOCOL_COPY = "protocol.toml"
MANIFEST_SCHEMA_VERSION = "1"
PARTIAL_DIR = ".partial"
_LOCK = ".lock"
# what a `run` killed while creating the directory can leave behind
_CREATION_LEFTOVERS = {PROTOCOL_COPY, f".{PROTOCOL_COPY}.tmp", f"{MANIFEST}.tmp", _LOCK}

_TRIALS_DDL = """
CREATE TABLE trials (
    participant       TEXT    NOT NULL,
    position          INTEGER NOT NULL,
    condition         TEXT    NOT NULL,
    repetition        INTEGER NOT NULL,
    training          INTEGER NOT NULL CHECK (training IN (0, 1)),
    seed              INTEGER NOT NULL,
    log_path          TEXT    NOT NULL,            -- relative to the study directory
    status            TEXT    NOT NULL DEFAULT 'planned'
                      CHECK (status IN ('planned', 'running', 'completed', 'failed')),
    sha256            TEXT,                        -- of the log file, once completed
    summary_json      TEXT,                        -- the trial summary, once completed
    participant_index INTEGER NOT NULL,            -- k: population draw, counterbalancing row
    human_source      TEXT,                        -- simulated | recorded
    attempts          INTEGER NOT NULL DEFAULT 0,  -- times the trial was started
    completions       INTEGER NOT NULL DEFAULT 0,  -- times it completed: 1 at most, by design
    trial_s           REAL,                        -- in-trial wall time of the completed attempt
    started_utc       TEXT,
    finished_utc      TEXT,
    error             TEXT,                        -- why the latest attempt failed
    PRIMARY KEY (participant, position)
)"""
_STUDY_DDL = "CREATE TABLE study (key TEXT PRIMARY KEY, value TEXT NOT NULL)"
_PLAN_FIELDS = ("condition", "repetition", "training", "seed", "log_path", "participant_index")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def sha256_file(path: str | os.PathLike) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


# --- the manifest -------------------------------------------------------------------------------

class Manifest:
    """`study.sqlite`, in WAL mode so that readers (analysis, opening it read-only while a study
    runs) never block the driver.

    synchronous=NORMAL: a commit survives the death of the process (SIGKILL, crash) at once, and
    only a power loss can undo the latest commits. That costs nothing but a rerun: a trial whose
    completion is undone has its log moved aside and runs again, so nothing is lost. FULL would
    add an fsync per commit, two per trial."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.conn = sqlite3.connect(path, isolation_level=None, timeout=30)
            self.conn.row_factory = sqlite3.Row
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA synchronous=NORMAL")
            self.meta = dict(self.conn.execute("SELECT key, value FROM study").fetchall())
        except sqlite3.DatabaseError as exc:
            raise BadInput(f"{path}: not a study manifest ({exc})") from None

    @staticmethod
    def create(path: Path, meta: dict) -> None:
        """A new manifest, built under a temporary name and renamed: never half-created."""
        tmp = path.with_name(f"{path.name}.tmp")
        tmp.unlink(missing_ok=True)
        conn = sqlite3.connect(tmp)
        with conn:
            conn.execute(_STUDY_DDL)
            conn.execute(_TRIALS_DDL)
            conn.executemany("INSERT INTO study VALUES (?, ?)", [(k, str(v)) for k, v in meta.items()])
        conn.close()
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)

    @contextlib.contextmanager
    def transaction(self):
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        self.conn.execute("COMMIT")

    def set_meta(self, key: str, value) -> None:
        with self.transaction() as c:
            c.execute("INSERT OR REPLACE INTO study VALUES (?, ?)", (key, str(value)))
        self.meta[key] = str(value)

    def rows(self) -> dict[tuple[str, int], sqlite3.Row]:
        return {(r["participant"], r["position"]): r
                for r in self.conn.execute("SELECT * FROM trials ORDER BY participant_index, position")}

    def plan(self, trials: list[PlannedTrial]) -> None:
        """Insert the rows of trials not yet planned; refuse if a planned row differs (the
        schedule of a participant already planned must never change)."""
        existing = self.rows()
        new = []
        for t in trials:
            row = existing.get((t.participant, t.position))
            want = {"condition": t.condition, "repetition": t.repetition,
                    "training": int(t.training), "seed": t.seed, "log_path": t.log_path,
                    "participant_index": t.participant_index}
            if row is None:
                new.append(want | {"participant": t.participant, "position": t.position})
                continue
            diff = [k for k in _PLAN_FIELDS if row[k] != want[k]]
            if diff:
                raise BadInput(f"{self.path}: {t.participant} position {t.position} was planned "
                               f"with a different {', '.join(diff)} than this protocol's schedule "
                               "gives now; refusing to change a running study")
        if new:
            cols = ("participant", "position") + _PLAN_FIELDS
            with self.transaction() as c:
                c.executemany(f"INSERT INTO trials ({', '.join(cols)}) VALUES "
                              f"({', '.join('?' * len(cols))})", [tuple(r[k] for k in cols) for r in new])

    def start(self, t: PlannedTrial, human_source: str) -> int:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='running', attempts=attempts+1, started_utc=?, "
                      "human_source=?, error=NULL WHERE participant=? AND position=?",
                      (_now(), human_source, t.participant, t.position))
            return c.execute("SELECT attempts FROM trials WHERE participant=? AND position=?",
                             (t.participant, t.position)).fetchone()[0]

    def complete(self, t: PlannedTrial, sha256: str, summary: dict, trial_s: float,
                 human_source: str) -> None:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='completed', sha256=?, summary_json=?, "
                      "trial_s=?, human_source=?, finished_utc=?, completions=completions+1, "
                      "error=NULL WHERE participant=? AND position=?",
                      (sha256, json.dumps(summary, sort_keys=True), trial_s, human_source, _now(),
                       t.participant, t.position))

    def fail(self, t: PlannedTrial, error: str) -> None:
        with self.transaction() as c:
            c.execute("UPDATE trials SET status='failed', error=?, finished_utc=? "
                      "WHERE participant=? AND position=?",
                      (error, _now(), t.participant, t.position))

    def reset(self, keys: list[tuple[str, int]], note: str | None = None) -> None:
        if keys:
            with self.transaction() as c:
                c.executemany("UPDATE trials SET status='planned', sha256=NULL, summary_json=NULL, "
                              "error=? WHERE participant=? AND position=?",
                              [(note, p, pos) for p, pos in keys])

    def close(self) -> None:
        self.conn.close()


# --- the study directory -------------------------------------------------------------------------

class Study:
    """An open study directory: validated against the protocol, locked, planned, recovered.

    Use `open_study(...)` as a context manager; one driver per study at a time (a POSIX lock on
    STUDY/.lock, released by the kernel if the driver dies)."""

    def __init__(self, root: Path, protocol: Protocol, manifest: Manifest, lock_fd: int,
                 schedule: list[list[PlannedTrial]]):
        self.root, self.protocol, self.manifest = root, protocol, manifest
        self._lock_fd = lock_fd
        self.schedule = schedule
        self.trials = [t for session in schedule for t in session]
        self.recovered = 0   # in-flight trials of a run that died, reset to planned
        self.damaged = 0     # completed trials whose log was missing or altered, reset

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
        n = 1 + max((int(p.name[len(stem) + 1:].split(".")[0]) for p in d.glob(f"{stem}.*.mcap")
                     if p.name[len(stem) + 1:].split(".")[0].isdigit()), default=0)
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
            for p in leftovers.get(f"{t.participant}/{t.log_name}", []):
                self.keep_aside(t, p)
            if row["status"] == "completed":
                if not final.is_file() or sha256_file(final) != row["sha256"]:
                    if final.exists():
                        kept = self.keep_aside(t, final)
                        why = f"log altered after completion (kept as {kept.relative_to(self.root)})"
                    else:
                        why = "log missing after completion"
                    print(f"warning: {t.participant} {t.log_name}: {why}; it will be rerun",
                          file=sys.stderr)
                    damaged.append(((t.participant, t.position), why))
                continue
            if final.exists():  # renamed into place but completion never recorded
                self.keep_aside(t, final)
            if row["status"] == "running":
                reset.append((t.participant, t.position))
        self.manifest.reset(reset)
        for key, why in damaged:
            self.manifest.reset([key], note=why)
        self.recovered, self.damaged = len(reset), len(damaged)


def _is_study(root: Path) -> bool:
    return (root / MANIFEST).is_file()


def _create(root: Path, protocol: Protocol, participants: int) -> None:
    if root.exists() and not root.is_dir():
        raise BadInput(f"--out {root}: exists and is not a directory")
    if root.is_dir():
        other = sorted(p.name for p in root.iterdir() if p.name not in _CREATION_LEFTOVERS)
        if other:
            raise BadInput(f"--out {root}: exists and is not a study directory (no {MANIFEST}; "
                           f"contains {', '.join(other[:3])}{' ...' if len(other) > 3 else ''})")
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / "logs").mkdir(exist_ok=True)
        _write_atomic(root / PROTOCOL_COPY, protocol.raw)
        Manifest.create(root / MANIFEST, {
            "schema_version": MANIFEST_SCHEMA_VERSION, "protocol_sha256": protocol.sha256,
            "protocol_name": protocol.study.name, "protocol_file": str(protocol.path),
            "study_seed": protocol.study.seed, "participants": participants,
            "package_version": __version__, "created_utc": _now()})
    except OSError as exc:
        raise BadInput(f"--out {root}: cannot create the study directory ({exc.strerror})") from None


def _lock(root: Path) -> int:
    fd = os.open(root / _LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        # a POSIX record lock: per process (pool workers do not inherit it), dropped on death
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise BadInput(f"{root}: another run or session is using this study right now") from None
    return fd


def open_study(protocol: Protocol, out: str | os.PathLike, *, participants: int | None = None,
               create: bool = True) -> Study:
    """Open (or create) STUDY for `protocol`, lock it, plan every trial and recover from a
    previous driver's death. A different protocol is refused; `participants` above the study's
    count extends it (earlier participants' rows unchanged)."""
    root = Path(out)
    if not _is_study(root):
        if not create:
            raise BadInput(f"{root}: not a study directory (no {MANIFEST})")
        _create(root, protocol, participants or protocol.study.participants)
    fd = _lock(root)
    try:
        manifest = Manifest(root / MANIFEST)
        stored = manifest.meta.get("protocol_sha256")
        if stored != protocol.sha256:
            raise BadInput(f"{protocol.path}: differs from the protocol {root} was run with "
                           f"(sha256 {str(stored)[:12]}... of {root / PROTOCOL_COPY}, this file "
                           f"{protocol.sha256[:12]}...); use that protocol or a new --out")
        n_stored = int(manifest.meta["participants"])
        if participants is not None and participants < n_stored:
            raise BadInput(f"--participants {participants}: {root} already has {n_stored} "
                           "participants planned; a study can grow, not shrink")
        n = participants or n_stored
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


# --- one trial, on whatever worker ---------------------------------------------------------------

@dataclass(frozen=True)
class TrialJob:
    """Everything a worker needs, picklable: the protocol travels as its bytes."""

    protocol_raw: bytes
    protocol_file: str
    trial: PlannedTrial
    tmp_path: str
    human_kind: str = "simulated"
    human_path: str | None = None


_PROTOCOL_CACHE: dict[str, Protocol] = {}


def execute_trial(job: TrialJob) -> dict:
    """Run one planned trial into `job.tmp_path` (worker side; touches no manifest)."""
    from commplan_study import models
    from commplan_study.humans import make_human
    from commplan_study.log import TrialLogWriter
    from commplan_study.trial import make_policy, run_trial, trial_metadata

    t0 = time.perf_counter()
    key = hashlib.sha256(job.protocol_raw).hexdigest()
    proto = _PROTOCOL_CACHE.get(key)
    if proto is None:
        proto = _PROTOCOL_CACHE[key] = parse_protocol(job.protocol_raw, job.protocol_file)
    t = job.trial
    task = models.default_task(proto.task_params())
    comm_model = models.default_comm(proto.comm_params())
    settings = proto.planner_settings()
    policy = make_policy(t.condition, task, comm_model, settings)
    human = make_human(job.human_kind, job.human_path, task=task, comm_model=comm_model,
                       population=proto.population(), study_seed=proto.study.seed,
                       k=t.participant_index, log_name=t.log_name)
    meta = trial_metadata(condition=t.condition, seed=t.seed, task=task, comm_model=comm_model,
                          human=human, study=proto.study.name, participant=t.participant,
                          repetition=t.repetition, position=t.position, training=t.training,
                          protocol_sha256=proto.sha256, planner_settings=settings)
    writer = TrialLogWriter(job.tmp_path, meta)
    t1 = time.perf_counter()
    summary = run_trial(task, comm_model, policy, human, t.seed, writer=writer,
                        max_steps=proto.study.max_steps)
    return {"summary": summary, "setup_s": t1 - t0, "trial_s": time.perf_counter() - t1,
            "human_source": human.source}


class _InlineExecutor(cf.Executor):
    """Runs each trial in the driver's process at submit: one worker without process overhead."""

    def submit(self, fn, /, *args, **kwargs):
        fut = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:
            fut.set_exception(exc)
        return fut


@contextlib.contextmanager
def _executor(workers: int, dask: str | None):
    """(executor, how many trials to keep in flight)."""
    if dask:
        Client = require_extra("distributed", "dask", "--dask").Client
        try:
            client = Client(dask, timeout=5, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise BadInput(f"--dask {dask}: cannot reach the scheduler ({exc})") from None
        try:
            n = max(1, sum(w.get("nthreads", 1) for w in
                           client.scheduler_info().get("workers", {}).values()))
            with client.get_executor(pure=False) as ex:
                yield ex, 2 * n
        finally:
            client.close()
    elif workers == 1:
        yield _InlineExecutor(), 1
    else:
        import multiprocessing

        # spawn, not fork: the driver holds a sqlite connection and progress threads, neither of
        # which may cross a fork; each worker builds the task tables once, on its first trial
        with cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            yield ex, 2 * workers


def _progress(enabled: bool, total: int, done: int):
    if not enabled:
        return contextlib.nullcontext(None)
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("trials"), TimeElapsedColumn(), TextColumn("ETA"),
                   TimeRemainingColumn(), console=Console(stderr=True), transient=False)
    bar.add_task("running", total=total, completed=done)
    return bar


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _run_trials(study: Study, trials: list[PlannedTrial], executor, capacity: int, *,
                human: tuple[str, str | None] = ("simulated", None), before=None, after=None,
                progress=None) -> dict:
    """Run `trials` (none completed) on `executor`, keeping `capacity` in flight; the driver
    alone writes the manifest and moves files. `before(t)` may return False to stop."""
    m = study.manifest
    source = "recorded" if human[0] == "recorded" else human[0]
    stats = {"ran_now": 0, "failed": 0, "trial_s": 0.0, "setup_s": 0.0, "driver_s": 0.0}
    todo = iter(trials)
    inflight: dict[cf.Future, tuple[PlannedTrial, Path]] = {}
    stopped = broken = False

    def submit_next() -> None:
        nonlocal stopped
        if stopped or broken:
            return
        t = next(todo, None)
        if t is None or (before is not None and before(t) is False):
            stopped = True
            return
        d0 = time.perf_counter()
        attempt = m.start(t, source)
        tmp = study.tmp_path(t, attempt)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        job = TrialJob(study.protocol.raw, str(study.protocol.path), t, str(tmp.resolve()), *human)
        stats["driver_s"] += time.perf_counter() - d0
        inflight[executor.submit(execute_trial, job)] = (t, tmp)

    while len(inflight) < capacity and not stopped:
        submit_next()
    while inflight:
        done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
        for fut in done:
            t, tmp = inflight.pop(fut)
            d0 = time.perf_counter()
            exc = fut.exception()
            if exc is None:
                result = fut.result()
                sha = sha256_file(tmp)  # the writer fsynced the file; the rename needs no
                final = study.log_path(t)  # directory fsync: if a power loss undid it, the row
                os.replace(tmp, final)     # is not completed either, and the trial reruns
                m.complete(t, sha, result["summary"], result["trial_s"], result["human_source"])
                stats["ran_now"] += 1
                stats["trial_s"] += result["trial_s"]
                stats["setup_s"] += result["setup_s"]
            else:
                if isinstance(exc, cf.process.BrokenProcessPool):
                    broken = True  # the pool is gone: stop; the next run resumes
                m.fail(t, _one_line(exc))
                if tmp.exists():
                    study.keep_aside(t, tmp)
                stats["failed"] += 1
                print(f"{t.participant} {t.log_name}: failed: {_one_line(exc)}", file=sys.stderr)
                result = None
            stats["driver_s"] += time.perf_counter() - d0
            if progress is not None:
                progress.advance(progress.task_ids[0])
            if after is not None:
                after(t, result)
            submit_next()
    return stats


def _pending(study: Study, trials: list[PlannedTrial]) -> list[PlannedTrial]:
    status = study.status()
    return [t for t in trials if status[(t.participant, t.position)] != "completed"]


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def run_study(protocol: Protocol | str | os.PathLike, out: str | os.PathLike, *,
              workers: int | None = None, dask: str | None = None,
              participants: int | None = None, progress: bool = True) -> dict:
    """Run or resume every planned trial of STUDY; returns the `run --json` document."""
    t_start = time.perf_counter()
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    workers = workers or _default_workers()
    if dask:
        require_extra("distributed", "dask", "--dask")   # before the study directory is made
    with open_study(protocol, out, participants=participants) as study:
        pending = _pending(study, study.trials)
        skipped = len(study.trials) - len(pending)
        stats = {"ran_now": 0, "failed": 0, "trial_s": 0.0, "setup_s": 0.0, "driver_s": 0.0}
        if pending:
            with _executor(workers, dask) as (ex, capacity), \
                    _progress(progress, len(study.trials), skipped) as bar:
                stats = _run_trials(study, pending, ex, capacity, progress=bar)
        counts = study.counts()
    return {"planned": len(study.trials), "completed": counts["completed"],
            "ran_now": stats["ran_now"], "skipped": skipped, "failed": counts["failed"],
            "recovered": study.recovered, "damaged": study.damaged, "study": str(study.root),
            "workers": "dask" if dask else workers, "wall_s": time.perf_counter() - t_start,
            **{k: stats[k] for k in ("trial_s", "setup_s", "driver_s")}}


def run_session(protocol: Protocol | str | os.PathLike, out: str | os.PathLike, participant: str,
                human: tuple[str, str | None] = ("simulated", None), *, wait: bool = True,
                participants: int | None = None, stdin=None, stderr=None) -> dict:
    """One participant's session, in order, the way an experimenter runs a person: each trial
    starts on Enter (unless `wait` is False). Completed trials are skipped; stopping (EOF,
    Ctrl-C) loses nothing, the same command continues where it stopped."""
    from commplan_study.schedule import participant_index

    stdin, stderr = stdin or sys.stdin, stderr or sys.stderr
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    k = participant_index(participant)
    if k is None:
        raise BadInput(f"--participant {participant!r}: expected an id like P03 (or 3)")
    pid = participant_id(k)
    with open_study(protocol, out, participants=participants) as study:
        if k > len(study.schedule):
            raise BadInput(f"--participant {pid}: {study.root} plans P01..P{len(study.schedule):02d}; "
                           f"add participants with --participants {k}")
        session = study.schedule[k - 1]
        pending = _pending(study, session)
        n = len(session)

        def before(t: PlannedTrial) -> bool:
            what = f"{t.condition}" + (" (training)" if t.training else f", repetition {t.repetition}")
            print(f"{pid} trial {t.position}/{n}: {what}", file=stderr)
            if not wait:
                return True
            print("  press Enter to start (Ctrl-D to stop here) ", end="", file=stderr, flush=True)
            if not stdin.readline():
                print(f"\n{pid}: session stopped before trial {t.position}; the same command "
                      "continues it", file=stderr)
                return False
            return True

        def after(t: PlannedTrial, result: dict | None) -> None:
            if result is not None:
                s = result["summary"]
                print(f"  done: {'completed' if s['completed'] else 'NOT completed'}, shared reward "
                      f"{s['shared_reward']:.1f}, {s['task_time_s']:.1f} s, {s['n_robot_comm']} "
                      f"robot messages -> {t.log_path}", file=stderr)

        if not pending:
            print(f"{pid}: every trial of the session is completed already", file=stderr)
            stats = {"ran_now": 0}
        else:
            stats = _run_trials(study, pending, _InlineExecutor(), 1, human=human,
                                before=before, after=after)
        status = study.status()
        mine = [status[(t.participant, t.position)] for t in session]
    return {"participant": pid, "planned": n, "completed": mine.count("completed"),
            "ran_now": stats["ran_now"], "skipped": n - len(pending),
            "failed": mine.count("failed"), "study": str(study.root)}


# --- throughput ---------------------------------------------------------------------------------

def bench_study(protocol_path: str | os.PathLike, workers_list=(1, 2), json: bool = False) -> dict:
    """Trials per minute and the runner's overhead for each worker count, each on a fresh study
    in a temporary directory. `overhead` is what the runner adds on top of the trials:
    wall * workers / (sum of in-worker time) - 1; `driver_overhead` only the driver's own
    bookkeeping (manifest, hashing, renames) over the in-worker time. With `json` False a table
    is printed to stderr as well."""
    protocol = load_protocol(protocol_path)
    out = {"protocol": str(protocol.path), "trials": None, "runs": []}
    for w in workers_list:
        with tempfile.TemporaryDirectory(prefix="commplan-bench-") as tmp:
            r = run_study(protocol, Path(tmp) / "study", workers=w, progress=False)
        work = r["trial_s"] + r["setup_s"]
        out["trials"] = r["planned"]
        out["runs"].append({
            "workers": w, "trials": r["ran_now"], "wall_s": round(r["wall_s"], 3),
            "in_trial_s": round(work, 3),
            "trials_per_min": round(60.0 * r["ran_now"] / r["wall_s"], 2),
            "overhead": round(r["wall_s"] * w / work - 1.0, 4) if work else None,
            "driver_overhead": round(r["driver_s"] / work, 4) if work else None})
    if not json:
        lines = ["workers  trials  wall_s  in_trial_s  trials/min  overhead  driver"]
        lines += [f"{r['workers']:>7}  {r['trials']:>6}  {r['wall_s']:>6.1f}  {r['in_trial_s']:>10.1f}"
                  f"  {r['trials_per_min']:>10.1f}  {100 * (r['overhead'] or 0):>7.1f}%"
                  f"  {100 * (r['driver_overhead'] or 0):>5.2f}%" for r in out["runs"]]
        print("\n".join(lines), file=sys.stderr)
    return out
