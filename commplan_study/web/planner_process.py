"""The robot's planner in its own process, so that the search never holds up the trial loop or
the web server: the loop sends the observation, and takes the decision if it arrives within the
step's deadline (the protocol's wall-clock budget plus `GRACE_S`). A decision that misses it is
dropped: the arm does what the default (greedy, silent) policy does for that step, and the step's
planner record says `deadline_missed`. The process does not plan a request it can no longer
answer in time, so one slow decision does not make the following ones late. The process builds and warms up one policy per condition
of the session before the first trial.

The process ignores SIGINT from its start: a Ctrl-C in the terminal reaches the whole process
group, and the session (which then closes the process) alone says what was kept and how to go
on; the planner's own KeyboardInterrupt would only print a traceback.
"""

from __future__ import annotations

import collections
import multiprocessing
import signal
import threading
import time

from planner.robot import Decision, Observation

GRACE_S = 0.01  # a decision may take the budget plus this (a live step's p99 is to stay <= 0.31 s)


def _serve(conn, protocol_raw: bytes, protocol_file: str, conditions: list[str]) -> None:
    if threading.current_thread() is threading.main_thread():  # a Dask worker's: a thread
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # (inherited already; see the module doc)
    from commplan_study.assembly import assemble_bytes

    a = assemble_bytes(protocol_raw, protocol_file)
    policies = {c: a.live_robot(c) for c in conditions}
    try:
        conn.send(("ready", None))
    except OSError:  # the session died while this one warmed up
        return
    policy = None
    queue: collections.deque = collections.deque()
    while True:
        try:
            if not queue:
                queue.append(conn.recv())
            while conn.poll(0):  # everything the loop has sent so far, in order
                queue.append(conn.recv())
        except (EOFError, OSError):
            return  # the session is gone
        msg = queue.popleft()
        kind = msg[0]
        if kind == "reset":
            policy = policies[msg[1]]
            policy.reset(msg[2], msg[3])
        elif kind == "act":
            # a request that a newer one has overtaken, or whose deadline a search at the full
            # budget cannot meet, is not planned: its step has been (or will be) done without it,
            # and planning it would only make the next request late as well
            step, observation, deadline = msg[1], msg[2], msg[3]
            overtaken = any(m[0] == "act" for m in queue)
            if overtaken or deadline - time.monotonic() < policy.search_budget_s:
                policy.skip(observation)
                continue
            t0 = time.perf_counter()
            decision = policy.act(observation)
            try:
                conn.send(("decision", step, decision, time.perf_counter() - t0))
            except OSError:  # BrokenPipeError: the session died (killed); nothing to say
                return
        elif kind == "update":
            policy.update(msg[1])
        elif kind == "stop":
            return


class PlannerProcess:
    """The planner process of one session; `policy(condition)` is its stand-in in the loop."""

    def __init__(self, protocol, conditions: list[str]):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve,
            name="commplan-planner",
            daemon=True,
            args=(child, protocol.raw, str(protocol.path), list(conditions)),
        )
        # started with SIGINT ignored, which the new interpreter keeps: no Ctrl-C can reach it
        # while it imports, before _serve runs
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            self.proc.start()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
        child.close()
        self.ready = False
        self.deadline_s = protocol.settings.planner.budget.time_s + GRACE_S  # a live budget

    def wait_ready(self, timeout: float) -> bool:
        if not self.ready and self.conn.poll(timeout):
            self._recv()
        return self.ready

    def _recv(self):
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            raise RuntimeError(
                f"the planner process died (exit code {self.proc.exitcode})"
            ) from None
        if msg[0] == "ready":
            self.ready = True
        return msg

    def policy(self, condition: str, fallback) -> "RemotePolicy":
        return RemotePolicy(self, condition, fallback)

    def alive(self) -> bool:
        return self.proc.is_alive()

    def death(self) -> str:
        """What the session says when `alive()` is false."""
        return f"the planner process died (exit code {self.proc.exitcode})"

    def close(self) -> None:
        try:
            self.conn.send(("stop",))
        except (OSError, BrokenPipeError):
            pass
        self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()


class RemotePolicy:
    """A `planner.robot.Policy` whose decisions come from the planner process. `fallback(s)`
    is the robot action of a step whose decision missed the deadline."""

    def __init__(self, process: PlannerProcess, condition: str, fallback):
        self.process, self.name, self.fallback = process, condition, fallback
        self.missed = 0
        self.decision_s: list[float] = []  # in the planner process, per decision that arrived
        self.round_trip_s: list[float] = []  # the same decisions, sent to received, here

    def reset(self, observation: Observation, rng) -> None:
        self.process.conn.send(("reset", self.name, observation, rng))

    def act(self, observation: Observation) -> Decision:
        p = self.process
        t0 = time.perf_counter()
        deadline = time.monotonic() + p.deadline_s  # one clock for both processes
        p.conn.send(("act", observation.step, observation, deadline))
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not p.conn.poll(left):
                break
            msg = p._recv()
            if msg[0] == "decision" and msg[1] == observation.step:
                self.decision_s.append(msg[3])
                d = msg[2]
                # the request's way there and back beside the search (decision_s): what the
                # planner's place (a local process, a Dask worker) adds to a step
                round_trip = round(time.perf_counter() - t0, 6)
                self.round_trip_s.append(round_trip)
                return Decision(
                    d.robot_action,
                    d.message,
                    d.belief,
                    {
                        **d.stats,
                        "decision_s": msg[3],
                        "round_trip_s": round_trip,
                        "deadline_missed": False,
                    },
                    theta_belief=d.theta_belief,
                )
            # a late decision of an earlier step: dropped
        self.missed += 1
        return Decision(
            int(self.fallback(observation.state)),
            stats={"deadline_missed": True, "waited_s": time.perf_counter() - t0},
        )

    def update(self, observation: Observation) -> None:
        self.process.conn.send(("update", observation))
