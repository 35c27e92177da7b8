"""A gate that holds a study's trials in the middle until the test lets them go, so a test that
stops a run (Ctrl-C, SIGTERM, SIGKILL) finds the run in the state it wants however fast the
machine is, instead of polling for a state that may last less than its polling interval.

Python imports `sitecustomize` at start-up from the path, so putting this directory on
PYTHONPATH reaches the driver and every spawned worker alike. It does nothing unless
COMMPLAN_TEST_GATE is set to "DIR:N": the first N trials the run starts (counted across its
processes by exclusive files DIR/ticket-K) run freely; each later one, at its step `HOLD_AT`,
writes DIR/held-K and waits until DIR/release exists (a test that stops the run never creates
it). Test code only: the package knows nothing of it.
"""

from __future__ import annotations

import os

HOLD_AT = 5  # a step into the trial: its log is open and part-written, as a real trial's is


def _install(spec: str) -> None:
    import functools
    import pathlib
    import time

    from commplan_study.trial import loop  # a study's trial runs it (through assembly.run)

    where, free = spec.rsplit(":", 1)
    gate, free = pathlib.Path(where), int(free)
    real = loop.run_trial

    def ticket() -> int:
        k = 1
        while True:
            try:
                os.close(os.open(gate / f"ticket-{k}", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
                return k
            except FileExistsError:
                k += 1

    @functools.wraps(real)
    def run_trial(*args, **kwargs):
        k = ticket()
        if k > free:

            def hold(n: int) -> None:
                if n == HOLD_AT:
                    (gate / f"held-{k}").touch()
                    while not (gate / "release").exists():
                        time.sleep(0.05)

            kwargs["progress"] = hold
        return real(*args, **kwargs)

    loop.run_trial = run_trial


if os.environ.get("COMMPLAN_TEST_GATE"):
    _install(os.environ["COMMPLAN_TEST_GATE"])
