"""Where a trial runs: `execute_trial` (the worker side: one planned trial into its log, touching
no manifest) and the executors the driver submits it to, in-process, a process pool or Dask.

Trials are independent and deterministic (seed from the schedule), so they run in any order on
any executor and give the same summaries. A Dask `Client.get_executor()` is a
`concurrent.futures` executor like the others.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass

from commplan_study.assembly import assemble_bytes
from commplan_study.design.schedule import PlannedTrial
from commplan_study.errors import BadInput, require_extra
from commplan_study.log import TrialLogWriter
from commplan_study.vocabulary import NEEDS_TRUE_PARAMS


@dataclass(frozen=True)
class TrialJob:
    """Everything a worker needs, picklable: the protocol travels as its bytes."""

    protocol_raw: bytes
    protocol_file: str
    trial: PlannedTrial
    tmp_path: str
    human_kind: str = "simulated"
    human_path: str | None = None
    # her robot model's record (domains.kitchen.learning.personalise.personal_record) as JSON, in a study whose
    # robots are personalised (`[robot] personalise`), for every trial after her probe
    personal: str | None = None


_PREPARED: set[str] = set()  # the conditions whose robot this process has made (and compiled)


def execute_trial(job: TrialJob, live=None) -> dict:
    """Run one planned trial into `job.tmp_path` (worker side; touches no manifest). `live`
    (a `web.session.LiveTrials`, in the driver's process) supplies the human and the robot of a
    session with a person and paces the trial in real time."""
    t0 = time.perf_counter()
    t = job.trial
    if live is None and t.condition not in _PREPARED:  # what makes a first trial slow, said first
        _PREPARED.add(t.condition)
        # within 80 columns: "P01 04-Hand-crafted-r1: preparing the Hand-crafted robot (..."
        print(
            f"{t.participant} {t.log_name}: preparing the {t.condition} robot (once a worker)",
            file=sys.stderr,
            flush=True,
        )
    a = assemble_bytes(job.protocol_raw, job.protocol_file)
    personal = None if job.personal is None else json.loads(job.personal)
    if t.condition in NEEDS_TRUE_PARAMS and (live is not None or job.human_kind != "simulated"):
        raise BadInput(
            f"{t.condition} is told a simulated person's own parameters; a "
            f"{'live' if live is not None else job.human_kind} human has none",
            field="condition",
        )
    if live is None:
        human = a.human(
            job.human_kind,
            job.human_path,
            study_seed=a.protocol.study.seed,
            k=t.participant_index,
            log_name=t.log_name,
        )
        policy, personal = a.study_robot(t, human, personal)
    else:
        policy, human = live.policy(t, a.task), live.human(t, a.task)
    meta = a.metadata(
        condition=t.condition,
        seed=t.seed,
        human=human,
        participant=t.participant,
        repetition=t.repetition,
        position=t.position,
        training=t.training,
        personal=personal,
    )
    writer = TrialLogWriter(job.tmp_path, meta)
    t1 = time.perf_counter()
    summary = a.run(
        policy,
        human,
        t.seed,
        writer=writer,
        pace_s=None if live is None else a.task.params.timestep_s,
        on_step=None if live is None else live.on_step,
        on_log_open=None if live is None else live.on_log_open,
        timing=None if live is None else live.timing,
        # the protocol's hold limit holds for every participant of it, a person or simulated
        hold_retreat_steps=a.protocol.settings.live.hold_retreat_steps,
    )
    out = {
        "summary": summary,
        "setup_s": t1 - t0,
        "trial_s": time.perf_counter() - t1,
        "human_source": human.source,
        "stop_steps": writer.safety_stops,  # counted as the steps were written
    }
    if getattr(human, "ran_out_at", None) is not None:  # a recording, replayed to its end
        out["warning"] = (
            f"the recording ({len(human.recording)} steps) ran out at step "
            f"{human.ran_out_at} of {summary['steps']}; the human waited from then on"
        )
    return out


class InlineExecutor(cf.Executor):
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
def executor(workers: int, dask: str | None):
    """(executor, how many trials to keep in flight)."""
    if dask:
        Client = require_extra("distributed", "dask", "a Dask scheduler").Client
        try:
            client = Client(dask, timeout=5, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise BadInput(
                f"cannot reach the scheduler ({exc})", field="dask", value=dask
            ) from None
        try:
            n = max(
                1,
                sum(
                    w.get("nthreads", 1)
                    for w in client.scheduler_info().get("workers", {}).values()
                ),
            )
            with client.get_executor(pure=False) as ex:
                yield ex, 2 * n
        finally:
            client.close()
    elif workers == 1:
        yield InlineExecutor(), 1
    else:
        import multiprocessing

        # spawn, not fork: the driver holds a sqlite connection and progress threads, neither of
        # which may cross a fork; each worker builds the task tables once, on its first trial.
        # Workers ignore SIGINT: Ctrl-C in a terminal reaches the whole process group, and the
        # driver alone decides what an interrupted trial becomes (`stop_workers`).
        with cf.ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context("spawn"), initializer=_ignore_sigint
        ) as ex:
            yield ex, 2 * workers


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop_workers(ex: cf.Executor) -> None:
    """Stop an executor's trials now, without waiting for them: a process pool's workers are
    terminated (their unfinished logs stay on disk for the driver to set aside); queued trials
    are cancelled. An in-process executor has nothing running; a Dask cluster's workers are
    not ours to kill, so only the trials not yet started are cancelled there."""
    if isinstance(ex, cf.ProcessPoolExecutor):
        # ProcessPoolExecutor has no public terminate before Python 3.14 (terminate_workers)
        for proc in list(getattr(ex, "_processes", {}).values()):
            proc.terminate()
        for proc in list(getattr(ex, "_processes", {}).values()):
            proc.join(timeout=1.0)
    ex.shutdown(wait=False, cancel_futures=True)
