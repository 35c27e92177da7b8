"""What the web server and a live trial share, for any domain: `Channel`.

`Channel` is what the web server (its event-loop thread, `web.server`) and the trial loop (the
main thread) share: the server writes her keys, her page's connection and the experimenter's
commands; the trial loop takes one step's keys at a time. Every field is guarded by one lock;
waits are short timed waits so that Ctrl-C reaches the main thread.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from planner.communication import NO_UTTERANCE

MOVES = ("up", "down", "left", "right")


class TrialAborted(Exception):
    """The experimenter aborted the running trial."""


class SessionStopped(Exception):
    """The session is shutting down (the server stopped)."""


class Channel:
    def __init__(self):
        self._lock = threading.Lock()
        self.changed = threading.Condition(self._lock)
        self.move_held: str | None = None  # the move key held down now
        self.move_tapped: str | None = None  # the latest move key pressed during this step
        self.work_held = False
        self.work_tapped = False
        self.utterance = NO_UTTERANCE  # the latest "I am going to L_k" of this step
        self.connected = False  # a participant page is connected
        self.paused_by_experimenter = False
        self.resume_at = 0.0  # monotonic time a reconnect resumes at
        self.abort = False
        self.start = False  # the experimenter started the next trial
        self.stopping = False
        self.form_version = 0  # bumped when a form is stored
        self._events: list[tuple[str, float]] = []  # (page_lost | page_back, monotonic time)

    # --- server side ---------------------------------------------------------------------------
    def key(self, key: str, down: bool) -> None:
        with self._lock:
            if key in MOVES:
                if down:
                    self.move_held = self.move_tapped = key
                elif self.move_held == key:
                    self.move_held = None
            elif key == "work":
                self.work_held = down
                self.work_tapped |= down

    def say(self, landmark: int) -> None:
        with self._lock:
            self.utterance = landmark

    def notify(self, **fields) -> None:
        with self.changed:
            if "connected" in fields and fields["connected"] != self.connected:
                self._events.append(
                    ("page_back" if fields["connected"] else "page_lost", time.monotonic())
                )
            for name, value in fields.items():
                setattr(self, name, value)
            if fields.get("connected") is False:  # a page that is gone holds no key
                self.move_held, self.work_held = None, False
            self.changed.notify_all()

    def form_stored(self) -> None:
        with self.changed:
            self.form_version += 1
            self.changed.notify_all()

    # --- trial-loop side -----------------------------------------------------------------------
    def take_keys(self, *, held_work: bool = True) -> tuple[str | None, bool, int]:
        """(move, work, utterance) of the step that ends now: a held key counts, else the
        latest tap; taps and the utterance are then cleared. `held_work=False`: the work key
        counts only if pressed during the step (a toggle, as Movers' hold, that a held key
        must not repeat)."""
        with self._lock:
            move = self.move_held or self.move_tapped
            work = (self.work_held and held_work) or self.work_tapped
            utter = self.utterance
            self.move_tapped, self.work_tapped, self.utterance = None, False, NO_UTTERANCE
            return move, work, utter

    def clear_keys(self) -> None:
        with self._lock:
            self.move_held = self.move_tapped = None
            self.work_held = self.work_tapped = False
            self.utterance = NO_UTTERANCE

    def take_events(self) -> list[tuple[str, float]]:
        with self._lock:
            out, self._events = self._events, []
            return out

    def has_events(self) -> bool:
        """(Under the lock, as a `wait_for` predicate.)"""
        return bool(self._events)

    def wait(self, predicate, timeout: float) -> bool:
        """Wait at most `timeout` seconds for predicate() (under the lock); whether it holds."""
        t_end = time.monotonic() + timeout
        with self.changed:
            while not predicate():
                left = t_end - time.monotonic()
                if left <= 0 or self.stopping:
                    return False
                self.changed.wait(min(left, 0.5))
            return True

    def wait_for(self, predicate, timeout: float = 0.1) -> bool:
        """Wait (in short slices) until predicate() holds under the lock; raises SessionStopped
        when the session stops."""
        with self.changed:
            while not predicate():
                if self.stopping:
                    raise SessionStopped()
                self.changed.wait(timeout)
            return True

    def paused(self, now: float) -> bool:
        return self.paused_by_experimenter or not self.connected or now < self.resume_at

    def pause_reason(self) -> str:
        """experimenter (she pressed Pause), or page (her page is gone, or back less than the
        resume delay ago)."""
        return "experimenter" if self.paused_by_experimenter else "page"


class LiveSource:
    """What every domain's person at a browser page shares (a `humans.base.HumanSource`'s
    bookkeeping): her keys come through `channel`; while the session is paused (her page gone
    or reloading, or the experimenter's pause) `wait_while_paused` blocks, and what happened
    meanwhile goes into the trial's log as events when it happens (`log_event`, set by the
    trial once its log is open)."""

    source = "live"
    can_be_influenced = True

    def __init__(self, channel: Channel):
        self.channel = channel
        self.log_event = None  # (kind, at=monotonic, **fields): the trial log's, once it is open

    def reset(self, rng: np.random.Generator) -> None:
        self.channel.clear_keys()  # a person draws nothing: her keys are the randomness
        self.channel.take_events()  # her page's comings and goings before the trial: not its own

    def event(self, kind: str, at: float | None = None, **fields) -> None:
        """Write an event of the step in progress into the trial's log (once it is open)."""
        if self.log_event is not None:
            self.log_event(kind, at=at, **fields)

    def _report(self) -> None:
        for kind, at in self.channel.take_events():
            self.event(kind, at=at)

    def wait_while_paused(self) -> None:
        """Block while the session is paused, logging the pause and what happens in it; raises
        TrialAborted if the experimenter aborts the trial."""
        ch = self.channel
        now = time.monotonic
        self._report()
        if not ch.abort and ch.paused(now()):
            t0 = now()
            self.event("pause", at=t0, reason=ch.pause_reason())
            while True:
                ch.wait_for(lambda: ch.abort or not ch.paused(now()) or ch.has_events())
                self._report()
                if ch.abort or not ch.paused(now()):
                    break
            if not ch.abort:
                self.event("resume", paused_s=round(now() - t0, 3))
        if ch.abort:
            raise TrialAborted("aborted by the experimenter")

    def true_subgoal(self) -> int | None:
        return None  # what a person intends is not observed
