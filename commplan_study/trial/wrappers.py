"""Wrappers of a domain's trial environment (`domain.Domain.env`: the kitchen's
`KitchenEnv`, Movers' `MoversEnv`), in the manner of Gymnasium's: each adds one thing to `step`.

- `TrialLogging`: writes every step record (and the dialogue: the words the environment's step
  gives as `info["message_text"]` and `info["utterance_text"]`, None when nothing was said) to
  the trial's MCAP log as the trial runs; `finish(summary)` closes the log, `close()` without it leaves a log that reads as
  incomplete (the trial was interrupted). With `wall_clock` (a paced trial) it also stamps each
  step with the measured wall clock (`record["wall"]`) and writes the events a live source
  reports (`log_event`: pauses, her page lost and back) with the same clock; unpaced trials get
  neither, so a simulated log stays what it was.
- `RealTimePacing`: holds each step to `pace_s` of wall time, as in a live session. A step
  that overran (a pause while her page reconnects, a late decision) delays the next one; the
  steps after it are not hurried to catch up, which after a pause would run them at full speed.
"""

from __future__ import annotations

import time

from commplan_study.log import TrialLogWriter


class Wrapper:
    """Forwards reset, step and close to the wrapped environment, and nothing else: what a wrapper
    adds is reached on that wrapper (as in Gymnasium 1.x, no attribute passes through silently);
    `unwrapped` is the environment itself."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed: int):
        return self.env.reset(seed)

    def step(self, robot_action: int, message: int, robot: dict | None = None):
        return self.env.step(robot_action, message, robot)

    def close(self) -> None:
        self.env.close()

    @property
    def unwrapped(self):
        return self.env.unwrapped


class TrialLogging(Wrapper):
    def __init__(
        self,
        env,
        writer: TrialLogWriter,
        *,
        flush_every_step: bool = False,
        wall_clock: bool = False,
    ):
        super().__init__(env)
        self.writer, self.flush_every_step, self.wall_clock = writer, flush_every_step, wall_clock
        self.n_steps = 0
        self.events: list[dict] = []
        self._t0 = self._last = time.monotonic()

    def reset(self, seed: int):
        out = self.env.reset(seed)
        self._t0 = self._last = time.monotonic()  # the wall clock of the trial starts here
        return out

    def log_event(self, kind: str, at: float | None = None, **fields) -> None:
        """Write an event of the step in progress; `at`: its time.monotonic() (default now)."""
        at = time.monotonic() if at is None else at
        event = {
            "kind": kind,
            "step": self.n_steps,
            "t_s": self.n_steps * self.env.unwrapped.timestep_s,
            "wall_s": round(at - self._t0, 6),
            **fields,
        }
        self.events.append(event)
        self.writer.write_event(event)

    def step(self, robot_action: int, message: int, robot: dict | None = None):
        out = self.env.step(robot_action, message, robot)
        info = out[4]
        record = info["record"]
        if self.wall_clock:
            now = time.monotonic()
            record["wall"] = {
                "t_s": round(now - self._t0, 6),
                "period_s": round(now - self._last, 6),
            }
            self._last = now
        t_s = record["step"] * self.env.unwrapped.timestep_s
        if info["message_text"] is not None:
            self.writer.write_utterance(t_s, "robot", info["message_text"])
        if info["utterance_text"] is not None:
            self.writer.write_utterance(t_s, "human", info["utterance_text"])
        self.writer.write_step(record, flush=self.flush_every_step)
        self.n_steps += 1
        return out

    def finish(self, summary: dict) -> None:
        self.writer.finish(summary, self.n_steps * self.env.unwrapped.timestep_s)

    def close(self) -> None:
        self.writer.abort()  # a no-op once finished
        self.env.close()


class RealTimePacing(Wrapper):
    def __init__(self, env, pace_s: float):
        super().__init__(env)
        self.pace_s = float(pace_s)

    def reset(self, seed: int):
        out = self.env.reset(seed)
        self._next_tick = time.monotonic()
        return out

    def step(self, robot_action: int, message: int, robot: dict | None = None):
        out = self.env.step(robot_action, message, robot)
        if not out[2]:  # no wait after the step that ends the task
            self._next_tick = max(self._next_tick + self.pace_s, time.monotonic())
            time.sleep(max(0.0, self._next_tick - time.monotonic()))
        return out
