"""One participant's session with a person in a browser, as the paper ran it (Sec. 8):

    consent -> demographic form -> training trial -> for each condition its consecutive
    repetitions, then one questionnaire on it -> open-ended survey -> thanks

The next step is always read from the study manifest (completed trials, stored forms), never
kept in memory, so a session whose server was killed continues, with the same command, at the
first trial or form not done; a trial that was running is rerun from its start and its partial
log kept in `logs/Pxx/.partial/` (the study runner's recovery, `study.open_study`). Each trial
starts when the experimenter presses Start on the experimenter's page; an aborted trial keeps its
partial log aside and waits to be started again.
"""

from __future__ import annotations

import functools
import sys
import time
from dataclasses import dataclass

import numpy as np

from commplan_study.errors import BadInput
from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.questionnaire import AnswerStore, ensure_tables, validate
from commplan_study.design.schedule import PlannedTrial, participant_id
from commplan_study.humans.live import Channel, LiveHuman
from commplan_study.runner.directory import open_study
from commplan_study.runner.executors import InlineExecutor, execute_trial
from commplan_study.runner.manifest import MANIFEST
from commplan_study.runner.session import parse_participant, participant_session
from commplan_study.runner.study import pending, run_trials
from commplan_study.web.planner_process import PlannerProcess
from commplan_study.web.server import LiveServer
from planner.kitchen import comm

COUNTDOWN_S = 3
DEFAULT_PORT = 8765


@dataclass(frozen=True)
class Phase:
    kind: str                      # consent | demographics | trial | questionnaire | open-ended
    trial: PlannedTrial | None = None
    condition: str = ""            # the condition a questionnaire is about


def session_phases(session: list[PlannedTrial]) -> list[Phase]:
    """The session's steps in order: a questionnaire after the last repetition of each
    condition (not after training)."""
    phases = [Phase("consent"), Phase("demographics")]
    for i, t in enumerate(session):
        phases.append(Phase("trial", t))
        last_of_condition = i + 1 == len(session) or session[i + 1].condition != t.condition
        if not t.training and last_of_condition:
            phases.append(Phase("questionnaire", condition=t.condition))
    return phases + [Phase("open-ended")]


def check_live_protocol(protocol: Protocol) -> None:
    budget = protocol.settings.planner.budget
    if budget.time_s is None:
        raise BadInput(f"{protocol.path}: field planner.budget: a session with a person plans "
                       "in wall-clock time; set time_s = 0.3 instead of trials (or use the "
                       "built-in hri2020-live)")
    if "Oracle" in protocol.study.conditions + [protocol.study.training_condition]:
        raise BadInput(f"{protocol.path}: field study.conditions: the Oracle is told the "
                       "human's subgoal, which a person does not report; not in a live session")


def _percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else None


class LiveTrials:
    """What `study.execute_trial` needs for a trial with a person: her source, the remote
    robot, and the per-step hook that draws her page. Keeps the trial's timing figures."""

    def __init__(self, session: "BrowserSession"):
        self.s = session
        self.human_source: LiveHuman | None = None
        self.robot = None
        self.task = None
        self.tick: list[float] = []
        self.step = 0

    def policy(self, t: PlannedTrial, task):
        self.task = task
        self.tick, self.step = [], 0
        self.robot = self.s.planner.policy(t.condition,
                                           fallback=lambda s: int(task.greedy_action[s]))
        return self.robot

    def human(self, t: PlannedTrial, task):
        self.human_source = LiveHuman(task, self.s.channel, self.s.protocol.settings.live)
        return self.human_source

    def on_step(self, rec: dict) -> None:
        self.tick.append(time.perf_counter())
        self.step = rec["step"] + 1
        task, h = self.task, self.human_source
        s2 = rec["next_state"]
        msg = rec["robot"]["message"]
        due = h.due(s2)
        self.s.server.publish_state({
            "step": self.step, "max_steps": self.s.protocol.study.max_steps,
            "kitchen": task.describe(s2),
            "message": msg,
            "message_text": None if msg is None else comm.MESSAGE_TEXT[comm.ROBOT_MESSAGES.index(msg)],
            "utterance": rec["human"]["utterance"],
            "safety_stop": rec["safety_stop"],
            "collision": rec["collision"],
            "work": None if h.work is None else dict(h.work),
            "due": None if due is None else {"landmark": due[0], "activity": due[1]},
            "missed": self.robot.missed,
        })

    def figures(self) -> dict:
        periods = np.diff(self.tick) if len(self.tick) > 1 else []
        d = self.robot.decision_s if self.robot else []
        return {"steps": self.step, "deadline_missed": self.robot.missed if self.robot else 0,
                "decision_p50_s": _percentile(d, 50), "decision_p99_s": _percentile(d, 99),
                "decision_max_s": float(max(d)) if len(d) else None,
                "step_period_p50_s": _percentile(periods, 50),
                "step_period_p99_s": _percentile(periods, 99)}


class BrowserSession:
    def __init__(self, protocol: Protocol, study, k: int, stderr):
        self.protocol, self.study, self.k, self.pid = protocol, study, k, participant_id(k)
        self.session = participant_session(study, k)
        self.phases = session_phases(self.session)
        self.stderr = stderr
        self.channel = Channel()
        self.server = LiveServer(self.channel, on_form=self._on_form,
                                 on_command=self._on_command, status=self._status)
        self.live = LiveTrials(self)
        self.planner: PlannerProcess | None = None
        self.phase: Phase | None = None
        self.rows: list[dict] = []
        self.answered: set = set()
        self.results: list[dict] = []
        self._store: AnswerStore | None = None  # the server thread's connection
        ensure_tables(study.manifest.conn)
        q = protocol.questionnaire
        tp = protocol.task_params()
        self.server.config = {
            "grid": list(tp.grid), "landmarks": {n: list(xy) for n, xy in tp.landmarks},
            "robot_home": list(tp.robot_home), "pitcher_capacity": tp.pitcher_capacity,
            "participant": self.pid, "questionnaire": q.as_page(),
            "live": protocol.settings.live.model_dump(),
            "timestep_s": protocol.settings.task.timestep_s,
            "messages": dict(zip(comm.ROBOT_MESSAGES, comm.MESSAGE_TEXT)),
            "rounds": len(self.session)}

    def say(self, text: str) -> None:
        print(f"{self.pid}: {text}", file=self.stderr, flush=True)

    # --- the manifest decides what comes next ---------------------------------------------------
    def _refresh(self) -> None:
        status = self.study.status()
        self.rows = [{"position": t.position, "condition": t.condition,
                      "repetition": t.repetition, "training": t.training,
                      "status": status[(t.participant, t.position)], "log": t.log_path}
                     for t in self.session]
        self.answered = {(f, c) for f, c in self.study.manifest.conn.execute(
            "SELECT form, condition FROM answers WHERE participant=?", (self.pid,))}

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

    def _on_command(self, msg: dict) -> None:
        cmd = msg.get("command")
        ph = self.phase
        trial = ph.trial if ph is not None and ph.kind == "trial" else None
        if cmd == "start" and trial is not None:
            self.channel.notify(start=True)
        elif cmd == "pause":
            self.channel.notify(paused_by_experimenter=True)
            self.server.post({"type": "paused", "by": "experimenter"}, participant=True,
                              experimenter=False)
        elif cmd == "resume":
            self.channel.notify(paused_by_experimenter=False)
            self.server.post({"type": "resumed"}, participant=True, experimenter=False)
        elif cmd == "abort" and trial is not None:
            self.channel.notify(abort=True)
        elif cmd == "annotate" and isinstance(msg.get("text"), str) and msg["text"].strip():
            if self._store is None:
                self._store = AnswerStore(self.study.root / MANIFEST)
            self._store.annotate(self.pid, None if trial is None else trial.position,
                                 self.live.step if trial is not None else None, msg["text"].strip())

    def _status(self) -> dict:
        ph = self.phase
        return {"participant": self.pid, "schedule": self.rows,
                "forms": sorted(f"{f}{' ' + c if c else ''}" for f, c in self.answered),
                "phase": None if ph is None else ph.kind,
                "trial": None if ph is None or ph.trial is None else ph.trial.position,
                "questionnaire_condition": ph.condition if ph is not None else "",
                "connected": self.channel.connected,
                "paused": self.channel.paused_by_experimenter,
                "started": self.channel.start,
                "planner_ready": bool(self.planner and self.planner.ready),
                "step": self.live.step, "max_steps": self.protocol.study.max_steps,
                "missed": self.live.robot.missed if self.live.robot else 0,
                "results": self.results}

    # --- the driver (main thread) ---------------------------------------------------------------
    def run(self, host: str, port: int) -> dict:
        conditions = sorted({t.condition for t in self.session})
        self.planner = PlannerProcess(self.protocol, conditions)
        try:
            host, port = self.server.start(host, port)
            shown = f"[{host}]" if ":" in host else host
            base = f"http://{shown}:{port}"
            print(f"participant page:  {base}/?token={self.server.participant_token}",
                  file=self.stderr)
            print(f"experimenter page: {base}/experimenter?token={self.server.experimenter_token}",
                  file=self.stderr, flush=True)
            if host not in ("127.0.0.1", "::1", "localhost"):
                self.say(f"warning: listening on {host}, reachable from other machines")
            while True:
                self.phase = ph = self.next_phase()
                self.server.publish_status()
                if ph is None:
                    break
                if ph.kind == "trial":
                    self._trial(ph.trial)
                else:
                    self._form(ph)
            self.server.publish_phase({"phase": "done"})
            self.say("session complete")
            time.sleep(1.0)  # let the page receive its last message
        finally:
            self.server.stop()
            self.planner.close()
            if self._store is not None:
                self._store.close()
        return self.results

    def _form(self, ph: Phase) -> None:
        version = self.channel.form_version
        self.server.publish_phase({"phase": ph.kind})
        self.say(f"waiting for the {ph.kind} form" + (f" on {ph.condition}" if ph.condition else ""))
        self.channel.wait_for(lambda: self.channel.form_version != version, timeout=0.5)

    def _trial(self, t: PlannedTrial) -> None:
        what = "training" if t.training else f"{t.condition}, repetition {t.repetition}"
        self.channel.notify(start=False, abort=False)
        self.server.publish_phase({"phase": "wait", **self._round(t)})
        self.say(f"trial {t.position}/{len(self.session)} ({what}): press Start on the "
                 "experimenter's page")
        ready = self.planner.ready
        while not (self.channel.start and self.planner.ready):
            self.planner.wait_ready(0.2)
            if self.planner.ready != ready:
                ready = True
                self.say("robot planner ready")
                self.server.publish_status()
            if not self.planner.proc.is_alive() and not self.planner.ready:
                raise RuntimeError("the planner process died while starting "
                                   f"(exit code {self.planner.proc.exitcode})")
        for left in range(COUNTDOWN_S, 0, -1):
            self.server.publish_phase({"phase": "countdown", "seconds": left, **self._round(t)})
            time.sleep(1.0)
        self.server.publish_phase({"phase": "trial", **self._round(t)})
        self.server.state = None

        def after(t, result):
            fig = self.live.figures()
            if result is None:
                self.say(f"trial {t.position} stopped after {fig['steps']} steps; its partial log "
                         "is kept aside, and it waits to be started again")
                self.server.post({"type": "aborted"}, participant=True, experimenter=False)
                return
            s = result["summary"]
            self.results.append({"position": t.position, "condition": t.condition,
                                 "repetition": t.repetition, **s, **fig,
                                 "key_to_screen_ms": list(self.server.latency)})
            self.say(f"trial {t.position} done: {'completed' if s['completed'] else 'NOT completed'}, "
                     f"{s['steps']} steps, {s['n_robot_comm']} robot messages, "
                     f"{fig['deadline_missed']} missed planner deadlines -> {t.log_path}")

        self.server.latency = []
        run_trials(self.study, [t], InlineExecutor(), 1, human=("browser", None), after=after,
                   execute=functools.partial(execute_trial, live=self.live))
        if not self.planner.proc.is_alive():
            raise RuntimeError(f"the planner process died (exit code {self.planner.proc.exitcode})")


def serve_session(protocol: Protocol | str, out, participant: str, *, host: str = "127.0.0.1",
                  port: int = DEFAULT_PORT, participants: int | None = None, stderr=None) -> dict:
    """Serve participant `participant`'s session to a browser until it is complete (or the
    process is stopped: the same call continues it). Returns the `session --json` document."""
    stderr = stderr or sys.stderr
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    check_live_protocol(protocol)
    k = parse_participant(participant)
    with open_study(protocol, out, participants=participants) as study:
        s = BrowserSession(protocol, study, k, stderr)
        skipped = len(s.session) - len(pending(study, s.session))
        results = s.run(host, port)
        status = study.status()
        mine = [status[(t.participant, t.position)] for t in s.session]
    return {"participant": s.pid, "planned": len(s.session), "completed": mine.count("completed"),
            "ran_now": len(results), "skipped": skipped, "failed": mine.count("failed"),
            "study": str(study.root), "trials": results}
