"""One participant's session with a person in a browser, as the paper ran it (Sec. 8;
`runner.phases`):

    consent -> demographic form -> training trial -> for each condition its consecutive
    repetitions, then one questionnaire on it -> open-ended survey -> thanks

The next step is always read from the study manifest (completed trials, stored forms), never
kept in memory, so a session whose server was killed continues, with the same command, at the
first trial or form not done; a trial that was running is rerun from its start and its partial
log kept in `logs/Pxx/.partial/` (the study runner's recovery, `study.open_study`); the terminal
and both pages say which trial that was and where its partial log went. The session's addresses
(`web.server.session_tokens`) are the same after a restart, so pages left open reconnect by
themselves. Each trial starts when the experimenter presses Start on the experimenter's page; an
aborted trial keeps its partial log aside and waits to be started again. The experimenter's
"Finished trials" are read from the manifest (every trial of the session, whichever run did it),
with the timing each live trial's summary records (`log.timing_summary`, and her page's
key-to-screen latency).
"""

from __future__ import annotations

import functools
import sys
import threading
import time
from pathlib import Path

from commplan_study.assembly import assemble
from commplan_study.errors import BadInput
from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.questionnaire import validate
from commplan_study.design.schedule import PlannedTrial, participant_id
from commplan_study.humans.channel import Channel, LiveSource
from commplan_study.log import quantiles, read_trial
from commplan_study.runner.directory import PARTIAL_DIR, open_study
from commplan_study.runner.executors import InlineExecutor, execute_trial
from commplan_study.runner.manifest import (
    MANIFEST,
    AnswerStore,
    Manifest,
    completed_trials,
    ensure_tables,
)
from commplan_study.runner.phases import Phase, session_phases
from commplan_study.runner.session import parse_participant, participant_session
from commplan_study.runner.study import pending, run_trials
from commplan_study.web import DEFAULT_HOST, DEFAULT_PORT
from commplan_study.vocabulary import NEEDS_TRUE_PARAMS, PROBED
from commplan_study.web.planner_process import PlannerProcess
from commplan_study.web.server import LiveServer, is_loopback, listen_socket, session_tokens

COUNTDOWN_S = 3
WAIT_SLICE_S = 1.0  # the wait for Start sleeps on the channel; it wakes this often to check
# that the planner process is alive (a poll of 0.2 s cost 40-67 % of a core)


def check_live_protocol(protocol: Protocol) -> None:
    if protocol.domain.live_scene is None:
        raise BadInput(
            f"{protocol.path}: field task.domain: the {protocol.domain.name} domain has no "
            "live page; expected a domain with one"
        )
    budget = protocol.settings.planner.budget
    if budget.time_s is None:
        live = protocol.domain.live_protocol  # the domain's built-in live protocol, if any
        raise BadInput(
            f"{protocol.path}: field planner.budget: a session with a person plans "
            "in wall-clock time; set time_s = 0.3 instead of trials"
            + ("" if live is None else f" (or use the built-in {live})")
        )
    if "Oracle" in protocol.study.conditions + [protocol.study.training_condition]:
        raise BadInput(
            f"{protocol.path}: field study.conditions: the Oracle is told the "
            "human's subgoal, which a person does not report; not in a live session"
        )
    told = [c for c in NEEDS_TRUE_PARAMS if c in protocol.study.conditions]
    if told:
        raise BadInput(
            f"{protocol.path}: field study.conditions: {told[0]} is told a simulated "
            "person's own parameters, which a person does not have; not in a live session"
        )
    if protocol.settings.robot.personalise in PROBED:
        raise BadInput(
            f"{protocol.path}: field robot.personalise: a live session's robots are made "
            'before her training trial; expected "none" or "online" (the probe runs in '
            "simulated and recorded sessions)"
        )


class LiveTrials:
    """What `executors.execute_trial` needs for a trial with a person: her source, the remote
    robot, the per-step hook that draws her page, and the hooks that put her pauses and her
    page's latency into the trial's log."""

    def __init__(self, session: "BrowserSession"):
        self.s = session
        self.human_source: LiveSource | None = None
        self.robot = None
        self.task = None
        self.step = 0
        self._resuming = False
        self.hold = HoldCount()
        self.countdown_end: float | None = None  # monotonic: her board showed the trial
        self.start_delay_s: float | None = None  # from then to the trial's first step

    def policy(self, t: PlannedTrial, task):
        self.task = task
        self.step = 0
        self.hold = HoldCount()
        domain = self.s.protocol.domain
        self.robot = self.s.planner.policy(
            t.condition, fallback=lambda s: domain.live_fallback(task, s)
        )
        self.s.trial_started(t)  # the manifest says `running` now: so does the schedule
        return self.robot

    def human(self, t: PlannedTrial, task):
        protocol = self.s.protocol
        self.human_source = protocol.domain.live_human(task, self.s.channel, protocol.settings.live)
        return self.human_source

    def on_log_open(self, log_event) -> None:
        self.human_source.log_event = log_event
        # her board showed the trial from the countdown's end; its first step comes now: the
        # wait between (2.8 s before `prefault`) is in the log, not only on her screen
        if self.countdown_end is not None:
            self.start_delay_s = round(time.monotonic() - self.countdown_end, 3)
            self.human_source.event("start", delay_s=self.start_delay_s)

    def timing(self) -> dict:
        """The summary's share of her page: key press -> hand drawn, ms (`participant.js`), and
        the arm's holds for her (`HoldCount.summary`)."""
        return {
            "key_to_screen_ms": quantiles(self.s.server.latency, ndigits=1),
            "holds": self.hold.summary(),
            "start_delay_s": self.start_delay_s,
        }

    def on_step(self, rec: dict) -> None:
        self.step = rec["step"] + 1
        task, h = self.task, self.human_source
        s2 = rec["next_state"]
        msg = rec["robot"]["message"]
        due = h.due(s2)
        live = self.s.protocol.settings.live
        was_warned = self.hold.warned
        hold = self.hold.step(rec, working=h.work is not None, warn_at=live.hold_warn_steps)
        if hold["warn"] and not was_warned:  # her page says "step back" from this step on
            h.event("hold_warning", held_steps=hold["steps"])
        if hold["retreat_started"]:
            h.event("retreat", held_steps=hold["held_before_retreat"])
        self.s.server.publish_state(
            {
                "step": self.step,
                "max_steps": self.s.protocol.study.max_steps,
                **self.s.protocol.domain.live_state(task, s2, msg),
                "utterance": rec["human"]["utterance"],
                "safety_stop": rec["safety_stop"],
                "collision": rec["collision"],
                "work": None if h.work is None else dict(h.work),
                "due": None if due is None else {"landmark": due[0], "activity": due[1]},
                "missed": self.robot.missed,
                "hold": {
                    "steps": hold["steps"],
                    "warn": hold["warn"],
                    "retreating": hold["retreating"],
                    "retreat_after": live.hold_retreat_steps,
                },
            }
        )
        if hold["warn"] != was_warned or hold["retreat_started"]:
            self.s.server.publish_status()  # the experimenter's alert, on and off
        ch = self.s.channel
        resuming = ch.connected and time.monotonic() < ch.resume_at
        if resuming != self._resuming:  # the experimenter's "page back, goes on in a moment"
            self._resuming = resuming
            self.s.server.publish_status()


class HoldCount:
    """The arm's holds for her in a live trial: the safety stop's steps in a row (`steps`),
    whether her page is telling her to step back (`warned`: from `[live] hold_warn_steps` held
    steps on, while she is not working at a station, until the hold ends), and the hold limit's
    retreats (`domains.kitchen.trial`, the records' `retreat`). Counted from the step records as the trial
    logs them, so the summary's `holds` agrees with the log."""

    def __init__(self):
        self.steps = 0
        self.warned = False
        self.retreating = False
        self.n_warnings = 0
        self.n_retreats = 0
        self.longest = 0
        self._last_held = 0

    def step(self, rec: dict, *, working: bool, warn_at: int) -> dict:
        retreat = bool(rec.get("retreat"))
        started = retreat and not self.retreating
        if started:
            self.n_retreats += 1
            self._last_held = self.steps
        self.retreating = retreat
        if rec["safety_stop"]:
            self.steps += 1
            self.longest = max(self.longest, self.steps)
        elif not retreat:
            self.steps = 0
            self.warned = False
        if retreat:
            self.steps = 0  # a retreat ends the hold; the warning stays until it is over
        warn = self.warned or retreat or (self.steps >= warn_at and not working)
        if warn and not self.warned:
            self.n_warnings += 1
        self.warned = warn
        return {
            "steps": self.steps,
            "warn": warn,
            "retreating": retreat,
            "retreat_started": started,
            "held_before_retreat": self._last_held,
        }

    def summary(self) -> dict:
        return {
            "warnings": self.n_warnings,
            "retreats": self.n_retreats,
            "longest_steps": self.longest,
        }


def _what(t: PlannedTrial) -> str:
    return "training" if t.training else f"{t.condition}, repetition {t.repetition}"


def latest_partial(study, t: PlannedTrial) -> Path | None:
    """The newest of a trial's partial logs (`logs/Pxx/.partial/<name>.<n>.mcap`), if any."""
    stem = t.log_name.removesuffix(".mcap")
    found = []
    for p in (study.root / "logs" / t.participant / PARTIAL_DIR).glob(f"{stem}.*.mcap"):
        n = p.name[len(stem) + 1 :].split(".")[0]
        if n.isdigit():
            found.append((int(n), p))
    return max(found)[1] if found else None


def _steps_in(path: Path | None) -> int | None:
    if path is None:
        return None
    try:
        return len(read_trial(path, verify=False).records)
    except BadInput:
        return None


def finished_trials(conn, participant: str) -> list[dict]:
    """Every completed trial of `participant` in the manifest, with the figures of its summary
    (a live trial's `timing`; blank for others)."""
    out = []
    for t in completed_trials(conn, participant):
        s = t["summary"]
        tm = s.get("timing") or {}
        out.append(
            {
                "position": t["position"],
                "condition": t["condition"],
                "repetition": t["repetition"],
                "training": t["training"],
                "completed": s.get("completed"),
                "steps": s.get("steps"),
                "n_robot_comm": s.get("n_robot_comm"),
                "shared_reward": s.get("shared_reward"),
                "deadline_missed": tm.get("deadline_missed"),
                "decision_p99_s": (tm.get("decision_s") or {}).get("p99"),
                "step_period_p50_s": (tm.get("step_period_s") or {}).get("p50"),
                "step_period_p99_s": (tm.get("step_period_s") or {}).get("p99"),
                "pauses": (tm.get("pauses") or {}).get("n"),
                "key_to_screen_p50_ms": (tm.get("key_to_screen_ms") or {}).get("p50"),
            }
        )
    return out


def _fmt(v, unit: str = "s", digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f} {unit}"


class BrowserSession:
    def __init__(
        self,
        protocol: Protocol,
        study,
        k: int,
        stderr,
        command: str = "",
        planners=None,
        on_return=None,
    ):
        self.protocol, self.study, self.k, self.pid = protocol, study, k, participant_id(k)
        # (protocol, conditions) -> the session's planner: a local process, or on a Dask worker
        # (`web.dask_planner.DaskPlanners`, `serve --dask`)
        self.planners = planners or PlannerProcess
        # (participant, how) -> the slot her order of conditions went to, or None: records her
        # return in the manifest (an online study's also plans that slot: `web.online`)
        self.on_return = on_return or self._record_return
        self.quitting: str | None = None  # she quit the study: page | panel
        self.replaced_by: str | None = None
        self._quit_lock = threading.Lock()
        self.session = participant_session(study, k)
        self.phases = session_phases(self.session)
        self.stderr = stderr
        self.command = command  # how it was started: the same command continues it
        self.channel = Channel()
        self.server = LiveServer(
            self.channel,
            session_tokens(study.root, self.pid),
            on_form=self._on_form,
            on_command=self._on_command,
            status=self._status,
            on_quit=lambda: self.quit("page"),
        )
        self.live = LiveTrials(self)
        self.planner = None  # PlannerProcess or dask_planner.DaskPlanner
        self.phase: Phase | None = None
        self.rows: list[dict] = []
        self.finished: list[dict] = []
        self.answered: set = set()
        self.results: list[dict] = []  # the trials this run did (`session --json`)
        self.running: PlannedTrial | None = None
        self.done = False
        # the trials a previous run was killed in: (trial, its partial log), and what was said
        self.interrupted = {
            t.position: p for t, p in study.interrupted if t.participant == self.pid
        }
        self.notices: dict[int, str] = {}  # by trial: what the experimenter is told of it
        self.aborted: set[int] = set()  # trials the experimenter aborted in this run
        self._store: AnswerStore | None = None  # the server thread's connection
        ensure_tables(study.manifest.conn)
        q = protocol.questionnaire
        # the domain's page: its scene script, her answers, its layout and its messages' words
        self.server.scene = protocol.domain.live_scene
        self.server.answers = protocol.domain.live_answers
        self.server.config = {
            **protocol.domain.live_config(protocol),  # its layout and `messages`
            "participant": self.pid,
            "questionnaire": q.as_page(),
            "live": protocol.settings.live.model_dump(exclude={"completion_url", "return_url"}),
            "timestep_s": protocol.settings.task.timestep_s,
            "rounds": len(self.session),
        }

    def say(self, text: str) -> None:
        # one write: an online study's sessions say things from threads of their own
        self.stderr.write(f"{self.pid}: {text}\n")
        self.stderr.flush()

    # --- the manifest decides what comes next ---------------------------------------------------
    def _refresh(self) -> None:
        status = self.study.status()
        self.rows = [
            {
                "position": t.position,
                "condition": t.condition,
                "repetition": t.repetition,
                "training": t.training,
                "status": status[(t.participant, t.position)],
                "log": t.log_path,
            }
            for t in self.session
        ]
        self.answered = self.study.manifest.answered(self.pid)
        self.finished = finished_trials(self.study.manifest.conn, self.pid)

    def next_phase(self) -> Phase | None:
        self._refresh()
        done = {r["position"] for r in self.rows if r["status"] == "completed"}
        for ph in self.phases:
            if ph.kind == "trial":
                if ph.trial.position not in done:
                    return ph
            elif (ph.kind, ph.condition) not in self.answered:
                return ph
        return None

    def _round(self, t: PlannedTrial) -> dict:
        return {"round": t.position, "rounds": len(self.session), "training": t.training}

    def trial_started(self, t: PlannedTrial) -> None:
        """(Main thread, once the manifest has recorded the start.)"""
        self.running = t
        self._refresh()
        self.server.publish_status()

    # --- her return ---------------------------------------------------------------------------
    def quit(self, how: str) -> bool:
        """She leaves the study (`how`: page, her page's "Quit the study"; panel, she returned on
        the recruiting panel and the experimenter says so): recorded at once in the manifest
        (`on_return`), a running trial stopped (its partial log kept aside, its row failed "she
        quit the study"), her page sent the protocol's `[live] return_url`; her finished trials
        and forms are kept, and the session ends, freeing its place. False if she had quit
        already or is done."""
        with self._quit_lock:
            if self.done or self.quitting:
                return False
            self.quitting = how
        self.replaced_by = self.on_return(self.pid, how)
        self.channel.notify(abort=True)  # a running trial stops; a wait wakes
        self._publish_returned()
        return True

    def _record_return(self, pid: str, how: str) -> None:
        m = Manifest(self.study.root / MANIFEST)  # this thread's own connection
        try:
            m.record_return(pid, how)
        finally:
            m.close()

    def _publish_returned(self) -> None:
        self.server.publish_phase(
            {"phase": "returned", "return_url": self.protocol.settings.live.return_url or None}
        )
        self.server.publish_status()

    # --- server callbacks (event-loop thread) ---------------------------------------------------
    def _on_form(self, form, _condition, answers) -> str | None:
        ph = self.phase
        if ph is None or ph.kind != form:
            return f"form {form!r} is not the one due now"
        try:
            clean = validate(self.protocol.questionnaire, form, answers)
        except BadInput as exc:
            return str(exc)
        if self._store is None:
            self._store = AnswerStore(self.study.root / MANIFEST)
        self._store.store(self.pid, form, ph.condition, clean)
        self.channel.form_stored()
        return None

    def _on_command(self, msg: dict) -> dict | None:
        cmd = msg.get("command")
        ph = self.phase
        trial = ph.trial if ph is not None and ph.kind == "trial" else None
        if cmd == "start" and trial is not None:
            self.channel.notify(start=True)
        elif cmd == "pause":
            self.channel.notify(paused_by_experimenter=True)
            self.server.post(
                {"type": "paused", "by": "experimenter"}, participant=True, experimenter=False
            )
        elif cmd == "resume":
            self.channel.notify(paused_by_experimenter=False)
            self.server.post({"type": "resumed"}, participant=True, experimenter=False)
        elif cmd == "abort" and trial is not None:
            self.channel.notify(abort=True)
        elif cmd == "annotate" and isinstance(msg.get("text"), str) and msg["text"].strip():
            if self._store is None:
                self._store = AnswerStore(self.study.root / MANIFEST)
            self._store.annotate(
                self.pid,
                None if trial is None else trial.position,
                self.live.step if trial is not None else None,
                msg["text"].strip(),
            )
            return {"type": "noted", "text": msg["text"].strip(), "id": msg.get("id")}
        return None

    def _status(self) -> dict:
        ph = self.phase
        ch = self.channel
        return {
            "participant": self.pid,
            "schedule": self.rows,
            "forms": sorted(f"{f}{' ' + c if c else ''}" for f, c in self.answered),
            "phase": None if ph is None else ph.kind,
            "done": self.done,
            "returned": self.quitting,
            "trial": None if ph is None or ph.trial is None else ph.trial.position,
            "questionnaire_condition": ph.condition if ph is not None else "",
            "connected": ch.connected,
            "resuming": (
                self.running is not None and ch.connected and time.monotonic() < ch.resume_at
            ),
            "paused": ch.paused_by_experimenter,
            "started": ch.start,
            "running": self.running is not None,
            "planner_ready": bool(self.planner and self.planner.ready),
            "step": self.live.step,
            "max_steps": self.protocol.study.max_steps,
            "missed": self.live.robot.missed if self.live.robot else 0,
            # the arm has held for her long enough that her page tells her to step back
            "hold": {
                "steps": self.live.hold.steps,
                "warned": self.running is not None and self.live.hold.warned,
                "retreating": self.running is not None and self.live.hold.retreating,
                "warnings": self.live.hold.n_warnings,
                "retreats": self.live.hold.n_retreats,
            },
            "notices": [self.notices[k] for k in sorted(self.notices)],
            "results": self.finished,
        }

    # --- the driver (main thread) ---------------------------------------------------------------
    def prefault(self) -> float:
        """Build what a trial needs in this process (the task's tables, the comm model), while
        the planner process warms up: built after the countdown, they froze her first trial's
        board for 2.8 s before its first step. Returns the seconds it took."""
        t0 = time.perf_counter()
        assemble(self.protocol)
        return time.perf_counter() - t0

    def run(self, sock) -> dict:
        conditions = sorted({t.condition for t in self.session})
        self.planner = self.planners(self.protocol, conditions)
        try:
            host, port = self.server.start(sock)
            shown = f"[{host}]" if ":" in host else host
            base = f"http://{shown}:{port}"
            print(
                f"participant page:  {base}/?token={self.server.participant_token}",
                file=self.stderr,
            )
            print(
                f"experimenter page: {base}/experimenter?token={self.server.experimenter_token}",
                file=self.stderr,
                flush=True,
            )
            if not is_loopback(host):
                self.say(
                    f"warning: listening on {host}: other machines that reach it can open "
                    "the pages (each needs its address with the token)"
                )
            self.drive()
        except KeyboardInterrupt as exc:
            raise KeyboardInterrupt(self._stopped(str(exc))) from None
        finally:
            self.server.stop()
            self.planner.close()
            if self._store is not None:
                self._store.close()
        return self.results

    def run_hosted(self, loop) -> dict:
        """The session of one participant of an online study (`web.online`): its pages are
        served by the study's server, on `loop`; this runs in a thread of its own, with its own
        planner process and its own manifest connection (the study view it was made with)."""
        self.server.loop = loop
        conditions = sorted({t.condition for t in self.session})
        self.planner = self.planners(self.protocol, conditions)
        if hasattr(self.planner, "worker"):
            self.say(f"her robot's planner runs on Dask worker {self.planner.worker}")
        try:
            self.drive()
        finally:
            self.planner.close()
            if self._store is not None:
                self._store.close()
        return self.results

    def drive(self) -> None:
        """The session from the manifest's first step not done to its end."""
        self._tell_interrupted()
        self.say(f"trial machinery ready in this process ({self.prefault():.1f} s)")
        while not self.quitting:
            self.phase = ph = self.next_phase()
            self.server.publish_status()
            if ph is None:
                break
            if ph.kind == "trial":
                self._trial(ph.trial)
            else:
                self._form(ph)
        if self.quitting:
            self._publish_returned()  # the last phase her page is sent
            then = (
                f"; her order of conditions goes to {self.replaced_by}" if self.replaced_by else ""
            )
            self.say(
                f"she quit the study ({'her page' if self.quitting == 'page' else 'the panel'}): "
                f"her finished trials and forms are kept, the analysis leaves her out{then}"
            )
            time.sleep(1.0)
            return
        self.done = True
        self.server.publish_status()
        # a panel's completion link (Prolific's), given only now: never in the page's config
        self.server.publish_phase(
            {"phase": "done", "completion_url": self.protocol.settings.live.completion_url or None}
        )
        self.say("session complete")
        time.sleep(1.0)  # let the pages receive their last messages

    def _tell_interrupted(self) -> None:
        """Say which trial the last run was killed in, and where its partial log went."""
        for t in self.session:
            if t.position not in self.interrupted:
                continue
            partial = self.interrupted[t.position]
            steps = _steps_in(partial)
            where = (
                "it had written no log"
                if partial is None
                else f"its partial log ({'?' if steps is None else steps} steps) is kept as "
                f"{partial.relative_to(self.study.root)}"
            )
            text = (
                f"trial {t.position}/{len(self.session)} ({_what(t)}) was interrupted when "
                f"the session stopped; {where}; it starts again from its beginning"
            )
            self.say(text)
            self.notices[t.position] = (
                f"Trial {t.position} ({_what(t)}) was interrupted when "
                f"the session stopped; {where}. It starts again from "
                "its beginning."
            )

    def _stopped(self, why: str) -> str:
        """What Ctrl-C leaves, and how to go on (the CLI prints it on one line)."""
        parts = ["stopped"]
        t = self.running
        if t is not None:
            partial = latest_partial(self.study, t)
            kept = (
                f"its partial log is kept as {partial.relative_to(self.study.root)}"
                if partial is not None
                else "it had written no log"
            )
            parts.append(
                f"trial {t.position} ({_what(t)}) was running: {kept}, and it starts "
                "again from its beginning"
            )
        parts.append("every finished trial and stored form is kept")
        parts.append(
            "the same command continues the session" + (f": {self.command}" if self.command else "")
        )
        return "; ".join(parts)

    def _form(self, ph: Phase) -> None:
        version = self.channel.form_version
        self.server.publish_phase({"phase": ph.kind})
        self.say(
            f"waiting for the {ph.kind} form" + (f" on {ph.condition}" if ph.condition else "")
        )
        self.channel.wait_for(
            lambda: self.channel.form_version != version or self.quitting, timeout=0.5
        )

    def _trial(self, t: PlannedTrial) -> None:
        # `start` was reset when the last trial ended (`after`): resetting it here too would
        # lose a Start pressed as soon as the status after `next_phase` enabled the button
        self.channel.notify(abort=False)
        if self.quitting:
            return
        self.server.publish_phase(
            {
                "phase": "wait",
                **self._round(t),
                "interrupted": t.position in self.interrupted,
                # stopped by the experimenter: her page must not say "well done"
                "aborted": t.position in self.aborted,
            }
        )
        self.server.publish_status()  # Start is enabled by this status (started: false)
        self.say(
            f"trial {t.position}/{len(self.session)} ({_what(t)}): press Start on the "
            "experimenter's page"
        )
        while not self.planner.ready and not self.quitting:  # sleeps in the pipe's poll
            if self.planner.wait_ready(WAIT_SLICE_S):
                self.say("robot planner ready")
                self.server.publish_status()
            elif not self.planner.alive():
                raise RuntimeError(f"{self.planner.death()} while starting")
        while not self.channel.wait(lambda: self.channel.start or self.quitting, WAIT_SLICE_S):
            if not self.planner.alive():
                raise RuntimeError(self.planner.death())
        for left in range(COUNTDOWN_S, 0, -1):
            if self.quitting:
                return
            self.server.publish_phase({"phase": "countdown", "seconds": left, **self._round(t)})
            time.sleep(1.0)
        if self.quitting:
            return
        self.server.publish_phase({"phase": "trial", **self._round(t)})
        self.live.countdown_end = time.monotonic()
        self.server.state = None

        def after(t, result):
            self.running = None
            self.channel.notify(start=False)  # the next trial waits for its own Start
            self._refresh()
            if result is None and self.quitting:  # she quit: no abort of the experimenter's
                self.study.manifest.fail(t, "she quit the study")
                self.say(f"trial {t.position} stopped after {self.live.step} steps: she quit")
                return
            if result is None:
                if self.channel.abort:  # the experimenter's: recorded as an abort (deviations)
                    partial = latest_partial(self.study, t)
                    self.study.manifest.record_abort(
                        t,
                        self.live.step,
                        None
                        if partial is None
                        else partial.relative_to(self.study.root).as_posix(),
                    )
                    self.aborted.add(t.position)
                self.say(
                    f"trial {t.position} stopped after {self.live.step} steps; its partial "
                    "log is kept aside, and it waits to be started again"
                )
                self.server.post({"type": "aborted"}, participant=True, experimenter=False)
                self.server.publish_status()
                return
            s = result["summary"]
            tm = s.get("timing", {})
            if t.position in self.interrupted:  # its rerun is done: the notice says so
                del self.interrupted[t.position]
                self.notices[t.position] = self.notices[t.position].replace(
                    "It starts again from its beginning.", "Its rerun is completed."
                )
            period, pauses = tm.get("step_period_s", {}), tm.get("pauses", {})
            decision = tm.get("decision_s", {})
            self.results.append(
                {
                    "position": t.position,
                    "condition": t.condition,
                    "repetition": t.repetition,
                    **s,
                    "deadline_missed": tm.get("deadline_missed"),
                    "decision_p50_s": decision.get("p50"),
                    "decision_p99_s": decision.get("p99"),
                    "decision_max_s": decision.get("max"),
                    "step_period_p50_s": period.get("p50"),
                    "step_period_p99_s": period.get("p99"),
                    "key_to_screen_ms": list(self.server.latency),
                }
            )
            self.say(
                f"trial {t.position} done: {'completed' if s['completed'] else 'NOT completed'}, "
                f"{s['steps']} steps, {s['n_robot_comm']} robot messages, "
                f"{tm.get('deadline_missed', 0)} missed planner deadlines, step period p50 "
                f"{_fmt(period.get('p50'))} p99 {_fmt(period.get('p99'))}, "
                f"{pauses.get('n', 0)} pause(s) ({_fmt(pauses.get('total_s'), digits=1)}) "
                f"-> {t.log_path}"
            )
            self.server.publish_status()

        self.server.latency = []
        run_trials(
            self.study,
            [t],
            InlineExecutor(),
            1,
            human=("browser", None),
            after=after,
            execute=functools.partial(execute_trial, live=self.live),
        )
        if not self.planner.alive():
            raise RuntimeError(self.planner.death())


def serve_session(
    protocol: Protocol | str,
    out,
    participant: str,
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    participants: int | None = None,
    stderr=None,
    command: str = "",
) -> dict:
    """Serve participant `participant`'s session to a browser until it is complete (or the
    process is stopped: the same call continues it). Returns the `session --json` document.
    Everything that can be refused is checked before the study directory is made."""
    stderr = stderr or sys.stderr
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    check_live_protocol(protocol)
    k = parse_participant(participant)
    if not (Path(out) / MANIFEST).is_file():  # a new study: would it plan this participant?
        n = participants or protocol.study.participants
        if k > n:
            raise BadInput(
                f"a new study of {protocol.study.name} plans P01..P{n:02d} "
                f"(--participants extends it)",
                field="participant",
                value=participant_id(k),
            )
    sock = listen_socket(host, port)
    try:
        with open_study(protocol, out, participants=participants) as study:
            s = BrowserSession(protocol, study, k, stderr, command=command)
            skipped = len(s.session) - len(pending(study, s.session))
            results = s.run(sock)
            status = study.status()
            mine = [status[(t.participant, t.position)] for t in s.session]
    finally:
        sock.close()
    return {
        "participant": s.pid,
        "planned": len(s.session),
        "completed": mine.count("completed"),
        "ran_now": len(results),
        "skipped": skipped,
        "failed": mine.count("failed"),
        "study": str(study.root),
        "trials": results,
    }
