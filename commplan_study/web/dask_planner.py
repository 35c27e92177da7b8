"""A session's planner on a worker of an existing Dask scheduler (`serve --dask ADDRESS`), for an
online study larger than one machine: the planner process's loop (`planner_process._serve`, the
same construction of the policies, the same skipping of a request it can no longer answer in
time) runs in a thread of a Dask actor (`PlannerActor`) on the worker, and the session talks to
it as it talks to a local planner process, through `RemotePolicy`.

The step's deadline is kept as it is locally: the session waits for a decision until the
protocol's budget plus `GRACE_S` have passed on its own clock, and a decision that comes later
is a missed deadline (the arm does the default action, the step's record says
`deadline_missed`). A request carries the seconds left to its deadline, not a time of the
session's clock, since another machine's monotonic clock is another clock; the worker counts
them from when the request arrives, so the time on the way there is the worker's to spend only
when the session still waits for it (a reply that arrives late is dropped by the session).

Requests travel as actor calls, which Dask may carry on more than one connection at once; each
carries its place in the session's order (`seq`) and the actor hands them to the loop in that
order (a belief update must come before the next decision). Each worker process runs one
session's planner at a time well: the search holds the interpreter, so a worker's threads do
not plan side by side (start workers with `--nthreads 1`, one per core); the server places each
session's planner on the worker with the fewest of its planners.
"""

from __future__ import annotations

import asyncio
import collections
import threading
import time

from commplan_study.errors import BadInput, require_extra
from commplan_study.web.planner_process import GRACE_S, RemotePolicy, _serve


class _ThreadConn:
    """The planner thread's end of its connection on the worker, as `_serve` uses a Pipe: it
    reads requests (`recv`, `poll`) and `send`s its replies to `on_reply`."""

    def __init__(self, on_reply):
        self._q: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self.on_reply = on_reply

    def put(self, msg) -> None:
        with self._cv:
            self._q.append(msg)
            self._cv.notify()

    def recv(self):
        with self._cv:
            while not self._q:
                self._cv.wait()
            return self._q.popleft()

    def poll(self, timeout: float = 0.0) -> bool:
        with self._cv:
            if not self._q and timeout:
                self._cv.wait(timeout)
            return bool(self._q)

    def send(self, msg) -> None:
        self.on_reply(msg)


class PlannerActor:
    """A session's planner on a Dask worker (a Dask actor): `_serve` in a thread of its own,
    its requests handed over in the session's order."""

    def __init__(self, protocol_raw: bytes, protocol_file: str, conditions: list[str]):
        self._conn = _ThreadConn(self._reply)
        self._next_seq = 1
        self._held: dict[int, tuple] = {}  # requests that overtook an earlier one on the way
        self._waiting: dict[int, asyncio.Future] = {}  # step -> its act call, on the loop
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self.error: str | None = None
        self._thread = threading.Thread(
            target=self._run,
            args=(protocol_raw, protocol_file, conditions),
            name="commplan-planner",
            daemon=True,
        )
        self._thread.start()

    def _run(self, protocol_raw, protocol_file, conditions) -> None:
        try:
            _serve(self._conn, protocol_raw, protocol_file, conditions)
        except BaseException as exc:  # noqa: BLE001 - said to the session by `state`
            self.error = f"{type(exc).__name__}: {exc}"

    def _reply(self, msg) -> None:  # the planner thread
        if msg[0] == "ready":
            self._ready.set()
        elif msg[0] == "decision" and self._loop is not None:
            self._loop.call_soon_threadsafe(self._resolve, msg)

    def _resolve(self, msg) -> None:  # the worker's event loop
        fut = self._waiting.get(msg[1])
        if fut is not None and not fut.done():
            fut.set_result(msg)

    def _deliver(self, seq: int, msg: tuple) -> None:  # the worker's event loop
        self._held[seq] = msg
        while self._next_seq in self._held:
            self._conn.put(self._held.pop(self._next_seq))
            self._next_seq += 1

    # --- the session's calls (on the worker's event loop: none of them blocks it) ----------------
    def post(self, seq: int, msg: tuple) -> None:
        """reset, update or stop: handed on in order, nothing to answer."""
        self._loop = asyncio.get_running_loop()
        self._deliver(seq, msg)

    async def act(self, seq: int, step: int, observation, left_s: float):
        """The decision of `step`, or None when none came within `left_s` of its arrival."""
        self._loop = asyncio.get_running_loop()
        fut = self._loop.create_future()
        self._waiting[step] = fut
        self._deliver(seq, ("act", step, observation, time.monotonic() + left_s))
        try:
            return await asyncio.wait_for(fut, max(left_s, 0.0))
        except TimeoutError:
            return None
        finally:
            self._waiting.pop(step, None)

    async def wait_ready(self, timeout: float) -> dict:
        t_end = time.monotonic() + timeout
        while not self._ready.is_set() and self._thread.is_alive():
            if time.monotonic() >= t_end:
                break
            await asyncio.sleep(0.05)
        return self.state()

    def state(self) -> dict:
        return {
            "ready": self._ready.is_set(),
            "alive": self._thread.is_alive(),
            "error": self.error,
        }

    def stop(self) -> None:
        self._conn.put(("stop",))


class _ActorConn:
    """The session's end of a Dask planner, as `RemotePolicy` uses a Pipe: `send` a request,
    `poll` for a decision, `recv` it. An act call's reply is the decision, or None."""

    def __init__(self, planner: "DaskPlanner"):
        self.planner = planner
        self.seq = 0
        self.acts: collections.deque = collections.deque()  # act calls not yet answered
        self.inbox: collections.deque = collections.deque()
        self.posts: collections.deque = collections.deque()  # kept until done: their errors

    def send(self, msg) -> None:
        call = self.planner.call
        self.seq += 1
        if msg[0] == "act":
            _, step, observation, deadline = msg
            self.acts.append(call("act", self.seq, step, observation, deadline - time.monotonic()))
        else:
            self.posts.append(call("post", self.seq, msg, separate_thread=False))
            while self.posts and self.posts[0].done():
                self.planner.check(self.posts.popleft())

    def poll(self, timeout: float = 0.0) -> bool:
        t_end = time.monotonic() + timeout
        while not self.inbox and self.acts:
            fut = self.acts[0]
            left = t_end - time.monotonic()
            if not fut.done() and left <= 0:
                break
            try:
                reply = self.planner.check(fut, timeout=max(left, 0.001))
            except TimeoutError:
                break
            self.acts.popleft()
            if reply is not None:
                self.inbox.append(reply)
        return bool(self.inbox)

    def recv(self):
        return self.inbox.popleft()


def dask_client(address: str):
    """A client of the Dask scheduler at `address`; BadInput naming --dask when none answers.
    It calls the actors on their workers directly (not through the scheduler: one hop less a
    decision), and is the process's default client, the one Dask's actor handles find."""
    Client = require_extra("distributed", "dask", "a Dask scheduler").Client
    try:
        return Client(address, timeout=5, set_as_default=True, direct_to_workers=True)
    except (OSError, TimeoutError, ValueError) as exc:
        raise BadInput(f"cannot reach the scheduler ({exc})", field="dask", value=address) from None


def worker_addresses(client) -> list[str]:
    workers = client.scheduler_info().get("workers", {})
    if not workers:
        raise BadInput(f"the scheduler at {client.scheduler.address} has no workers", field="dask")
    return sorted(workers)


class DaskPlanner:
    """The planner of one session on Dask worker `worker` (the `PlannerProcess` interface)."""

    def __init__(self, client, protocol, conditions: list[str], worker: str, on_close=None):
        self.worker, self._on_close = worker, on_close
        self._future = client.submit(
            PlannerActor,
            protocol.raw,
            str(protocol.path),
            list(conditions),
            actor=True,
            workers=[worker],
            allow_other_workers=False,
            pure=False,
        )
        self.actor = self._future.result(timeout=60)  # made at once; it warms up in its thread
        self.conn = _ActorConn(self)
        self.ready = False
        self.error: str | None = None
        self.deadline_s = protocol.settings.planner.budget.time_s + GRACE_S  # a live budget

    def call(self, name: str, *args, **kwargs):
        """Actor call `name`, started; its worker's loss as RuntimeError (`death`), at once
        when the loss is already known (a call to a lost actor may hang until the step's
        deadline, and the session would take the default action for a planner that is gone)."""
        if self.error is not None:
            raise RuntimeError(self.death())
        try:
            return getattr(self.actor, name)(*args, **kwargs)
        except RuntimeError as exc:  # Dask's "Worker holding Actor was lost"
            self.error = str(exc)
            raise RuntimeError(self.death()) from None

    def check(self, fut, timeout: float | None = 30.0):
        """An actor call's result; the worker's loss (or the actor's error) as RuntimeError."""
        try:
            return fut.result(timeout=timeout)
        except TimeoutError:
            raise
        except Exception as exc:  # noqa: BLE001 - whatever Dask raised for a lost worker
            self.error = f"{type(exc).__name__}: {exc}"
            raise RuntimeError(self.death()) from None

    def wait_ready(self, timeout: float) -> bool:
        if not self.ready:
            try:
                st = self.check(self.call("wait_ready", timeout), timeout=timeout + 30)
            except (RuntimeError, TimeoutError):
                return False
            self.ready, self.error = st["ready"], st["error"] or self.error
        return self.ready

    def alive(self) -> bool:
        if self.error is None and self._future.status not in ("finished", "pending"):
            self.error = f"its actor is {self._future.status}"
        if self.error is not None:
            return False
        try:
            st = self.check(self.call("state", separate_thread=False), timeout=30)
        except (RuntimeError, TimeoutError):
            self.error = self.error or "its worker does not answer"
            return False
        self.error = st["error"]
        return st["alive"]

    def death(self) -> str:
        return f"the planner on Dask worker {self.worker} stopped ({self.error or 'worker lost'})"

    def policy(self, condition: str, fallback) -> RemotePolicy:
        return RemotePolicy(self, condition, fallback)

    def _recv(self):
        return self.conn.recv()

    def close(self) -> None:
        try:
            self.call("stop", separate_thread=False).result(timeout=5)
        except Exception:  # noqa: BLE001 - a lost worker has nothing left to stop
            pass
        self._future.release()
        if self._on_close is not None:
            self._on_close()


class DaskPlanners:
    """The planners of a server's sessions on a Dask scheduler's workers: each new one on the
    worker with the fewest of them (`serve --dask`)."""

    def __init__(self, address: str):
        self.address = address
        self.client = dask_client(address)
        self.workers = worker_addresses(self.client)
        self._placed: collections.Counter = collections.Counter()
        self._lock = threading.Lock()

    def __call__(self, protocol, conditions: list[str]) -> DaskPlanner:
        with self._lock:
            live = worker_addresses(self.client)
            worker = min(live, key=lambda w: (self._placed[w], live.index(w)))
            self._placed[worker] += 1
        return DaskPlanner(
            self.client, protocol, conditions, worker, on_close=lambda: self._free(worker)
        )

    def _free(self, worker: str) -> None:
        with self._lock:
            self._placed[worker] -= 1

    def close(self) -> None:
        self.client.close()
