"""Running and resuming a study: every planned trial of a study directory, on an executor.

The study directory is `runner.directory`'s, the manifest `runner.manifest`'s.

No data loss (PsychoPy's lesson). Only the driver writes the manifest; workers only
write their trial's log, under a temporary name unique to the attempt. When a trial has finished
(the log writer fsyncs it), the driver hashes the file (and counts its stop steps), renames it
into place and then records completion, sha256, summary and stop steps in one transaction. So
at every instant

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
import concurrent.futures.process  # noqa: F401 (cf.process is there only once imported)
import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path

from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.sealed import check_unsealed
from commplan_study.design.schedule import PlannedTrial
from commplan_study.errors import BadInput, require_extra
from commplan_study.files import sha256_file
from commplan_study.runner.directory import Study, open_study
from commplan_study.runner.executors import TrialJob, execute_trial, executor, stop_workers
from commplan_study.runner.personal import job_record, personalised
from commplan_study.vocabulary import HUMAN_SOURCE


class _LineProgress(contextlib.AbstractContextManager):
    """Progress for a log file or a pipe (rich draws its bar only on a terminal): a line at the
    start, then every `every_s` seconds whether or not a trial ended (a thread), and at the end.
    The ETA is the trials left x this run's mean in-trial seconds plus its median setup seconds,
    over the trials in flight at once: one-off work (compiling, the bound tables of a first run)
    is in no trial's in-trial time and one trial's setup at most, so it does not inflate it."""

    task_ids = [0]

    def __init__(
        self,
        total: int,
        done: int,
        every_s: float = 30.0,
        workers: int = 1,
        what: str = "trials",
        first_run: tuple[str, ...] = (),
    ):
        self.total, self.done, self.start_done = total, done, done
        self.first_run = tuple(first_run)
        self.t0 = self.last = time.monotonic()
        self.every_s, self.workers, self.what = every_s, max(1, workers), what
        self.trial_s: list[float] = []
        self.setup_s: list[float] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None

    def __enter__(self):
        left = self.total - self.done
        first = self.first_run
        said = f"running: {self.done}/{self.total} {self.what}, {left} to run"
        if first:
            said += (
                f"; {' and '.join(first)} (first run: minutes before the first step; cached after)"
            )
        self._say(said)
        self._thread = threading.Thread(target=self._beat, daemon=True)
        self._thread.start()
        return self

    def _say(self, text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    def _beat(self) -> None:
        while not self._stop.wait(self.every_s):
            with self._lock:
                if time.monotonic() - self.last >= self.every_s * 0.99:
                    self._line(time.monotonic())

    def eta_s(self) -> float | None:
        ran, left = self.done - self.start_done, self.total - self.done
        if not self.trial_s:  # a caller that records no timings: this run's pace
            return (time.monotonic() - self.t0) / ran * left if ran else None
        setup = float(sorted(self.setup_s)[len(self.setup_s) // 2]) if self.setup_s else 0.0
        per = sum(self.trial_s) / len(self.trial_s) + setup
        return per * left / self.workers

    def _line(self, now: float) -> None:
        self.last = now
        left = self.total - self.done
        eta = self.eta_s()
        if not left:
            tail = ""
        elif eta is None:
            tail = f", ETA after the first {self.what[:-1]} ends"
        else:
            tail = f", ETA {eta / 60:.1f} min"
        self._say(
            f"running: {self.done}/{self.total} {self.what}, {(now - self.t0) / 60:.1f} min "
            f"elapsed{tail}"
        )

    def record(self, result: dict | None) -> None:
        """The timings of a trial that ended (`run_trials` calls it before `advance`)."""
        if result and result.get("trial_s") is not None:
            with self._lock:
                self.trial_s.append(float(result["trial_s"]))
                self.setup_s.append(float(result.get("setup_s") or 0.0))

    def advance(self, _task) -> None:
        with self._lock:
            self.done += 1
            now = time.monotonic()
            if now - self.last >= self.every_s or self.done == self.total:
                self._line(now)

    def __exit__(self, *exc):
        self._stop.set()
        return None


def trial_progress(
    enabled: bool, total: int, done: int, workers: int = 1, first_run: tuple[str, ...] = ()
):
    """The progress of a run of trials on stderr: rich's bar on a terminal, else lines (at the
    start, every 30 s and at the end: `_LineProgress`); `with trial_progress(...) as bar`, then
    `bar.advance(bar.task_ids[0])`; None if disabled. `first_run`: what a first run on this
    machine does before its first step (`Domain.first_run_work`), said first."""
    if not enabled:
        return contextlib.nullcontext(None)
    if not sys.stderr.isatty():
        return _LineProgress(total, done, workers=workers, first_run=first_run)
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    first = tuple(first_run)
    console = Console(stderr=True)
    if first:
        console.print(
            f"{' and '.join(first)} (first run: minutes before the first step; cached after)"
        )
    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("trials"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=False,
    )
    bar.add_task("running", total=total, completed=done)
    return bar


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


@contextlib.contextmanager
def _ctrl_c_deferred(*, drop: bool = False):
    """Hold a Ctrl-C that arrives during the driver's bookkeeping (starting a trial, recording its
    completion) until that bookkeeping is done, so an interrupt never lands between a manifest
    write and the file move it goes with; `drop`: forget it instead (the cleanup after a first
    Ctrl-C). Only the main thread can handle signals; elsewhere (a web session's runner thread)
    there is no Ctrl-C to defer."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if held and not drop:
        raise KeyboardInterrupt


def run_trials(
    study: Study,
    trials: list[PlannedTrial],
    executor,
    capacity: int,
    *,
    human: tuple[str, str | None] = ("simulated", None),
    before=None,
    after=None,
    progress=None,
    execute=execute_trial,
) -> dict:
    """Run `trials` (none completed) on `executor`, keeping `capacity` in flight; the driver
    alone writes the manifest and moves files. `before(t)` may return False to stop;
    `execute(job)` runs a trial (a live session's runs it with its person, `web.session`)."""
    m = study.manifest
    source = HUMAN_SOURCE[human[0]]
    if personalised(study):
        # her robot is made from her probe: every probe first (none of hers waits for another)
        trials = sorted(trials, key=lambda t: not t.training)
    stats = {"ran_now": 0, "failed": 0, "trial_s": 0.0, "setup_s": 0.0, "driver_s": 0.0}
    todo = iter(trials)
    inflight: dict[cf.Future, tuple[PlannedTrial, Path]] = {}
    starting: list[tuple[PlannedTrial, Path]] = []  # started in the manifest, not yet in flight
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
        with _ctrl_c_deferred():
            attempt = m.start(t, source)
            tmp = study.tmp_path(t, attempt)
            tmp.parent.mkdir(parents=True, exist_ok=True)
            job = TrialJob(
                study.protocol.raw,
                str(study.protocol.path),
                t,
                str(tmp.resolve()),
                *human,
                personal=job_record(study, t),
            )
            starting[:] = [(t, tmp)]
        stats["driver_s"] += time.perf_counter() - d0
        fut = executor.submit(execute, job)  # in-process, the trial runs here and Ctrl-C stops it
        with _ctrl_c_deferred():
            inflight[fut] = (t, tmp)
            starting.clear()

    def complete(t: PlannedTrial, tmp: Path, result: dict) -> None:
        sha = sha256_file(tmp)  # the writer fsynced the file; the rename needs no
        stops = result.get("stop_steps")
        final = study.log_path(t)  # directory fsync: if a power loss undid it, the row
        os.replace(tmp, final)  # is not completed either, and the trial reruns
        m.complete(t, sha, result["summary"], result["trial_s"], result["human_source"], stops)
        stats["ran_now"] += 1
        stats["trial_s"] += result["trial_s"] or 0.0  # None: adopted after an interrupt
        stats["setup_s"] += result["setup_s"]
        if result.get("warning"):
            print(f"warning: {t.participant} {t.log_name}: {result['warning']}", file=sys.stderr)

    try:
        while len(inflight) < capacity and not stopped:
            submit_next()
        while inflight:
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for fut in done:
                d0 = time.perf_counter()
                with _ctrl_c_deferred():
                    t, tmp = inflight.pop(fut)
                    exc = fut.exception()
                    if exc is None:
                        result = fut.result()
                        complete(t, tmp, result)
                    else:
                        if isinstance(exc, cf.process.BrokenProcessPool):
                            broken = True  # the pool is gone: stop; the next run resumes
                        m.fail(t, _one_line(exc))
                        if tmp.exists():
                            study.keep_aside(t, tmp)
                        stats["failed"] += 1
                        print(
                            f"{t.participant} {t.log_name}: failed: {_one_line(exc)}",
                            file=sys.stderr,
                        )
                        result = None
                stats["driver_s"] += time.perf_counter() - d0
                if progress is not None:
                    if hasattr(progress, "record"):
                        progress.record(result)
                    progress.advance(progress.task_ids[0])
                if after is not None:
                    after(t, result)
                submit_next()
    except KeyboardInterrupt:
        with _ctrl_c_deferred(drop=True):  # a second Ctrl-C does not cut the cleanup short
            said = _interrupted(
                study, [*inflight.items(), *((None, ts) for ts in starting)], executor, complete
            )
        raise KeyboardInterrupt(said) from None
    return stats


def _interrupted(study: Study, inflight: list, executor, complete) -> str:
    """Ctrl-C: stop the workers at once and leave the study as a resume expects it. `inflight`:
    (future or None, (trial, tmp path)) of every trial started in the manifest and not yet
    recorded. A trial whose result arrived, or whose log was finished before its worker stopped,
    is completed (never rerun); the remains of the others go to .partial/ and their rows back
    to planned."""
    stop_workers(executor)
    kept, aside = 0, []
    for fut, (t, tmp) in inflight:
        result = None
        if fut is not None and fut.done() and not fut.cancelled() and fut.exception() is None:
            result = fut.result()
        elif tmp.exists():
            result = _finished_log(tmp, t)
        if result is not None:
            complete(t, tmp, result)
            kept += 1
            continue
        if tmp.exists():
            aside.append(str(study.keep_aside(t, tmp).relative_to(study.root)))
        study.manifest.reset([(t.participant, t.position)], note="interrupted")
    parts = [f"interrupted; {kept} finishing trial(s) kept"] if kept else ["interrupted"]
    if aside:
        parts.append(f"{len(aside)} unfinished set aside in {study.root}/logs/*/.partial/")
    return ", ".join(parts) + "; run the same command again to resume"


def stop_steps(records) -> int:
    """The arm's safety-stop steps of a trial's step records, for the trial table (`analyze`'s
    count model of `stop_steps`): the steps with `safety_stop` (the environment's flag, log
    schema v1; the summary in the log has no such count, and stays the log's). A trial run now
    has it counted by its log writer as it ran (`TrialLogWriter.safety_stops`); a trial adopted
    after an interrupt from its log (`_finished_log`) by this."""
    return sum(bool(r.get("safety_stop")) for r in records)


def _finished_log(path: Path, t: PlannedTrial) -> dict | None:
    """The result of a trial whose worker was stopped after its log was complete, or None."""
    from commplan_study.errors import BadInput
    from commplan_study.log import read_trial

    try:
        log = read_trial(path)
    except BadInput:
        return None
    meta = log.metadata
    if not (
        log.complete
        and log.summary
        and meta.get("participant") == t.participant
        and meta.get("position") == t.position
        and meta.get("seed") == t.seed
    ):
        return None
    return {
        "summary": log.summary,
        "trial_s": None,
        "setup_s": 0.0,
        "human_source": meta.get("human_source"),
        "stop_steps": stop_steps(log.records),
    }


def pending(study: Study, trials: list[PlannedTrial]) -> list[PlannedTrial]:
    status = study.status()
    return [t for t in trials if status[(t.participant, t.position)] != "completed"]


def _phases(study: Study, todo: list[PlannedTrial]):
    """The runs of trials a study's driver makes, each a function that lists its trials when
    its turn comes: one, or in a personalised study two, the probes (training trials) first,
    then every other trial of the participants whose probe has completed (her robot is made
    from it; a participant whose probe failed waits for the next run)."""
    if not personalised(study):
        return [lambda: todo]

    def after_probes():
        status = study.status()
        done = {
            t.participant
            for t in study.trials
            if t.training and status[(t.participant, t.position)] == "completed"
        }
        return [t for t in todo if not t.training and t.participant in done]

    return [lambda: [t for t in todo if t.training], after_probes]


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def refuse_sealed(protocol: Protocol, confirmed: bool = False) -> None:
    """BadInput unless the protocol's study may draw its people: not a sealed confirmation
    seed (its own, or a built-in protocol's), except for `replicate --confirm`'s own study
    (`confirmed`: pipeline.prediction checked its record and claimed the seed)."""
    c = protocol.settings.confirmation
    if c is not None and protocol.study.seed == c.seed and not confirmed:
        raise BadInput(
            f"{protocol.path}: field study.seed: {c.seed} is the sealed confirmation seed; "
            "`replicate --confirm` runs (and resumes) the confirmatory study, nothing else"
        )
    if not confirmed:  # nor a study of another protocol on a built-in protocol's sealed people
        try:
            check_unsealed(protocol, protocol.study.seed, "study.seed")
        except BadInput as exc:
            raise BadInput(f"{protocol.path}: field study.seed: {exc.message}") from None


def run_study(
    protocol: Protocol | str | os.PathLike,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    dask: str | None = None,
    participants: int | None = None,
    progress: bool = True,
    confirmed: bool = False,
) -> dict:
    """Run or resume every planned trial of STUDY; returns the `run --json` document.
    `confirmed`: the caller is `replicate --confirm`, which alone runs a protocol whose people
    are its sealed confirmation's (pipeline.prediction checked the record and claimed them)."""
    t_start = time.perf_counter()
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    refuse_sealed(protocol, confirmed)
    workers = workers or _default_workers()
    if dask:
        # before the study directory is made
        require_extra("distributed", "dask", "a Dask scheduler")
    with open_study(protocol, out, participants=participants) as study:
        todo = pending(study, study.trials)
        skipped = len(study.trials) - len(todo)
        stats = {"ran_now": 0, "failed": 0, "trial_s": 0.0, "setup_s": 0.0, "driver_s": 0.0}
        if todo:
            with (
                executor(workers, dask) as (ex, capacity),
                trial_progress(
                    progress,
                    len(study.trials),
                    skipped,
                    max(1, capacity // 2) if dask else capacity,
                    first_run=protocol.domain.first_run_work(),
                ) as bar,
            ):
                for phase in _phases(study, todo):
                    ran = run_trials(study, phase(), ex, capacity, progress=bar)
                    stats = {k: stats[k] + ran[k] for k in stats}
        counts = study.counts()
    return {
        "planned": len(study.trials),
        "completed": counts["completed"],
        "ran_now": stats["ran_now"],
        "skipped": skipped,
        "failed": counts["failed"],
        "recovered": study.recovered,
        "damaged": study.damaged,
        "study": str(study.root),
        "workers": "dask" if dask else workers,
        "wall_s": time.perf_counter() - t_start,
        **{k: stats[k] for k in ("trial_s", "setup_s", "driver_s")},
    }
