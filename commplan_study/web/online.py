"""An online study: one server for a study, many participants at once (`commplan-study serve`).

    /join?token=J                 the study's one link for participants: each who arrives gets
                                  the next free slot of the counterbalanced schedule (assigned
                                  in one manifest transaction, `Manifest.assign_next`) and is
                                  sent on to her own session's page
    /experimenter?token=X         the study's experimenter page: every session, each with a link
                                  to its own experimenter page
    /sessions?token=X             the same as JSON
    /?token=P, /ws?token=P, ...   a participant's own session (`web.session.BrowserSession`,
                                  its pages and sockets as in a lab session)

Each session runs in a thread of its own with its own planner process and its own manifest
connection; the study is opened (locked, planned, recovered) once, by this server. At most
`capacity` sessions run at once (default: the machine's cores less one, each planner wants a
core); one who arrives beyond it gets a page that says so, with an estimate from the sessions
finished so far, and that tries again by itself every 30 s. The manifest is the one source of
truth: killed (SIGKILL) and started again with the same command, the server restarts the
session of every participant it had given a slot and who is not done (her trial that was running
reruns from its start, as in a lab session), at the same addresses.

She may quit (her page's "Quit the study"; or she returned on the panel, and the experimenter
says so on the study's page: `POST /return?token=X&participant=P03`): her return is recorded in
the manifest (table `returns`) in one transaction with the slot her place in the
counterbalancing goes to, and her session ends, freeing its place at once. The rule: her slot
(P03) stays hers, with her finished trials and forms kept (the analysis leaves her out:
`[exclusions] returned`); the study is extended to the first participant beyond the plan whose
conditions come in her order (Williams: her row), and the next arrival is given that slot before
any other. Her page is sent the protocol's `[live] return_url` (Prolific's return or no-consent
code); her panel id coming back is told she has left the study.
"""

from __future__ import annotations

import asyncio
import copy
import html
import json
import os
import sys
import threading
import time
from datetime import datetime
from urllib.parse import parse_qs, urlencode

from commplan_study.assembly import assemble
from commplan_study.design.protocol import Protocol, load_protocol
from commplan_study.design.schedule import make_schedule
from commplan_study.errors import BadInput
from commplan_study.runner.directory import open_study
from commplan_study.runner.manifest import MANIFEST, Manifest, ensure_tables, read_trials
from commplan_study.web import DEFAULT_HOST, DEFAULT_PORT
from commplan_study.web.server import is_loopback, listen_socket, session_tokens
from commplan_study.web.session import BrowserSession, check_live_protocol

PANEL_FIELDS = ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID")  # Prolific's URL parameters
STUDY_TOKENS = "study"  # .session-tokens/study.json: the join link's and the experimenter's
RETRY_S = 30  # the "study is full" page asks again this often


def default_capacity() -> int:
    """The machine's cores less one (one for the server and the pages), at least 1."""
    return max(1, (os.cpu_count() or 2) - 1)


def _page(title: str, body: str, *, refresh: str | None = None) -> bytes:
    meta = f'<meta http-equiv="refresh" content="{refresh}">' if refresh else ""
    return (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        f'<link rel="icon" href="data:,">{meta}<title>{html.escape(title)}</title>'
        "<style>body{font-family:system-ui,sans-serif;max-width:46em;margin:3em auto;"
        "padding:0 1em;line-height:1.5}table{border-collapse:collapse}td,th{padding:.2em .6em;"
        "border-bottom:1px solid #ddd;text-align:left}</style></head>"
        f"<body><h1>{html.escape(title)}</h1>{body}</body></html>"
    ).encode()


class OnlineStudy:
    """The server of an online study (module doc)."""

    def __init__(
        self,
        protocol: Protocol,
        study,
        capacity: int,
        stderr,
        command: str = "",
        root_path: str = "",
        planners=None,
    ):
        self.protocol, self.study, self.capacity = protocol, study, capacity
        self.planners = planners  # None: a planner process each; else `DaskPlanners`
        # behind a reverse proxy on a sub-path that it passes on (/study/join): the pages use
        # relative addresses, so only a request's path loses it
        self.root_path = root_path.rstrip("/")
        self.stderr, self.command = stderr, command
        self.join_token, self.experimenter_token = session_tokens(study.root, STUDY_TOKENS)
        self.order = [s[0].participant for s in study.schedule]  # the schedule's slots
        self.sessions: dict[str, BrowserSession] = {}  # running, or finished (pages say so)
        self.running: set[str] = set()
        self.by_token: dict[str, str] = {}  # a session's participant or experimenter token
        self.loop: asyncio.AbstractEventLoop | None = None
        self._conn: Manifest | None = None  # the event loop's own manifest connection
        self._lock = threading.Lock()
        ensure_tables(study.manifest.conn)
        for pid in study.manifest.assigned():
            for token in session_tokens(study.root, pid):
                self.by_token[token] = pid

    def say(self, text: str) -> None:
        self.stderr.write(f"study: {text}\n")  # one write: sessions speak from their threads
        self.stderr.flush()

    # --- sessions --------------------------------------------------------------------------------
    def _view(self):
        """The study as one session's thread sees it: its own manifest connection."""
        view = copy.copy(self.study)
        view.manifest = Manifest(self.study.root / MANIFEST)
        return view

    def reserve(self, pid) -> bool:
        """Take a place for `pid`'s session, if one is free (at once: before any wait, so two
        arrivals at one moment cannot both take the last place)."""
        with self._lock:
            if len(self.running) >= self.capacity:
                return False
            self.running.add(pid)
            return True

    def start_session(self, pid: str, timeout: float = 30.0) -> BrowserSession:
        """Start participant `pid`'s session (its place `reserve`d) in a thread; returns once
        its pages can be served."""
        ready = threading.Event()
        box: dict = {}

        def run():
            view = self._view()
            try:
                k = self.order.index(pid) + 1
                s = BrowserSession(
                    self.protocol,
                    view,
                    k,
                    self.stderr,
                    command=self.command,
                    planners=self.planners,
                    on_return=self.record_return,
                )
                box["session"] = s
                s.server.loop = self.loop
                ready.set()
                s.run_hosted(self.loop)
            except BaseException as exc:  # noqa: BLE001 - said, and her slot is freed
                box.setdefault("error", exc)
                ready.set()
                print(f"{pid}: the session stopped: {exc}", file=self.stderr, flush=True)
            finally:
                with self._lock:
                    self.running.discard(pid)
                view.manifest.close()

        threading.Thread(target=run, name=f"commplan-{pid}", daemon=True).start()
        ready.wait(timeout)
        if "session" not in box:
            raise RuntimeError(f"{pid}: the session did not start ({box.get('error')})")
        s = box["session"]
        self.sessions[pid] = s
        for token in (s.server.participant_token, s.server.experimenter_token):
            self.by_token[token] = pid
        return s

    def record_return(self, pid: str, how: str) -> str | None:
        """(The event loop's thread.) Her return, and the slot her order of conditions goes to,
        planned beyond the study's participants, in one manifest transaction (module doc);
        returns that slot."""
        n = len(self.study.schedule)
        hers = [t.condition for t in self.study.schedule[self.order.index(pid)]]
        # a Williams square repeats every (2) x conditions rows; another order: the next slot
        ahead = make_schedule(self.protocol.study, n + 2 * len(self.protocol.study.conditions))[n:]
        k = next((i for i, s in enumerate(ahead) if [t.condition for t in s] == hers), 0)
        added = ahead[: k + 1]
        if not self._manifest().record_return(pid, how, [t for s in added for t in s]):
            return self._manifest().returned()[pid]["replaced_by"]
        with self._lock:
            self.study.schedule.extend(added)
            self.study.trials.extend(t for s in added for t in s)
            self.order.extend(s[0].participant for s in added)
        slot = added[-1][0].participant
        self.say(
            f"{pid} quit the study ({how}); her slot is kept with her finished trials, her "
            f"order of conditions goes to {slot}, the next to arrive"
        )
        return slot

    def _returned(self) -> dict[str, dict]:
        return self._manifest().returned()

    def _first_slots(self) -> list[str]:
        """The slots a returned participant's order went to: given before any other."""
        return [r["replaced_by"] for r in self._returned().values() if r["replaced_by"]]

    def resume_assigned(self) -> None:
        """After a restart: the sessions of everyone given a slot and not done, up to capacity."""
        done = self._done()
        for pid in self.study.manifest.assigned():
            if pid in done or not self.reserve(pid):
                continue
            self.say(f"{pid} had a slot and is not done: her session starts again")
            self.start_session(pid)

    def _done(self) -> set[str]:
        from commplan_study.runner.manifest import stored_forms
        from commplan_study.runner.phases import forms_owed

        rows = read_trials(self.study.root / MANIFEST)
        rows = rows.assign(human_source="live")  # every participant here is a person
        complete = rows.groupby("participant")["status"].agg(lambda s: (s == "completed").all())
        owed = forms_owed(rows, stored_forms(self.study.root / MANIFEST))
        done = {p for p, c in complete.items() if c and p not in owed}
        return done | set(self.study.manifest.returned())  # who quit is not resumed

    def estimate_min(self) -> float | None:
        """The median minutes of the sessions finished so far (first trial to last), or None."""
        rows = read_trials(self.study.root / MANIFEST)
        out = []
        for _, t in rows.groupby("participant"):
            if (t["status"] == "completed").all() and t["started_utc"].notna().all():
                a = datetime.fromisoformat(t["started_utc"].min())
                b = datetime.fromisoformat(t["finished_utc"].max())
                out.append((b - a).total_seconds() / 60)
        return None if not out else float(sorted(out)[len(out) // 2])

    def rows(self) -> list[dict]:
        """Every session of this server, for the study's experimenter page."""
        out = []
        for pid, s in sorted(self.sessions.items()):
            st = s._status()
            out.append(
                {
                    "participant": pid,
                    "running": pid in self.running,
                    "phase": st["phase"],
                    "done": st["done"],
                    "trial": st["trial"],
                    "rounds": len(st["schedule"]),
                    "step": st["step"],
                    "connected": st["connected"],
                    "hold_warned": st["hold"]["warned"],
                    "returned": st["returned"],
                    "experimenter_page": f"experimenter?token={s.server.experimenter_token}",
                }
            )
        return out

    # --- the app ---------------------------------------------------------------------------------
    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return
        path = scope["path"]
        if self.root_path and (path == self.root_path or path.startswith(self.root_path + "/")):
            path = path[len(self.root_path) :] or "/"
            scope = {**scope, "path": path, "root_path": self.root_path}
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        token = query.get("token", [""])[0]
        if scope["type"] == "http" and path == "/favicon.ico":
            return await _respond(send, 204, b"")
        if scope["type"] == "http" and token == self.join_token and path == "/join":
            return await self._join(scope, send, query)
        if token == self.experimenter_token and scope["type"] == "http":
            if path == "/return" and scope.get("method") == "POST":
                return await self._panel_return(send, query)
            if path == "/experimenter":
                return await _respond(send, 200, self._experimenter_page())
            if path == "/sessions":
                doc = {
                    "capacity": self.capacity,
                    "running": sorted(p for p in self.running if isinstance(p, str)),
                    "assigned": self._manifest().assigned(),
                    "sessions": self.rows(),
                }
                return await _respond(send, 200, json.dumps(doc).encode(), "application/json")
        pid = self.by_token.get(token)
        if pid is not None:
            s = self.sessions.get(pid)
            if s is None and pid in self._returned():  # she quit before a restart
                if scope["type"] == "websocket":
                    return await send({"type": "websocket.close", "code": 1008})
                return await _respond(send, 410, self._left_page())
            if s is None:  # given a slot before a restart, her session not running yet
                if not self.reserve(pid):
                    if scope["type"] == "websocket":
                        return await send({"type": "websocket.close", "code": 1013})
                    return await _respond(send, 503, self._full_page(), retry=True)
                s = await asyncio.get_running_loop().run_in_executor(None, self.start_session, pid)
            return await s.server.app(scope, receive, send)
        if scope["type"] == "websocket":
            return await send({"type": "websocket.close", "code": 1008})
        return await _respond(
            send, 403, b"403: this address needs a token (see the experimenter's terminal)\n"
        )

    def _manifest(self) -> Manifest:
        if self._conn is None:  # the event loop thread's own connection
            self._conn = Manifest(self.study.root / MANIFEST)
        return self._conn

    async def _join(self, scope, send, query) -> None:
        # a panel's participant (Prolific): her ids are stored with her slot, never shown, and
        # the same person coming back gets her own session again, not a second slot
        panel = {k: query[k][0][:100] for k in PANEL_FIELDS if query.get(k, [""])[0]}
        if "PROLIFIC_PID" in panel:
            mine = self._manifest().panel_participant("PROLIFIC_PID", panel["PROLIFIC_PID"])
            if mine is not None and mine in self._returned():
                return await _respond(send, 410, self._left_page())
            if mine is not None:
                s = self.sessions.get(mine)
                if s is None and not self.reserve(mine):
                    return await _respond(send, 503, self._full_page(), retry=True)
                if s is None:
                    loop = asyncio.get_running_loop()
                    s = await loop.run_in_executor(None, self.start_session, mine)
                self.say(f"{mine} came back through the panel's link")
                return await _redirect(send, s)
        place = object()  # her place, taken before her slot: the two cannot disagree
        if not self.reserve(place):
            self.say(f"a participant arrived with {len(self.running)} sessions running: full")
            return await _respond(send, 503, self._full_page(), retry=True)
        pid = self._manifest().assign_next(self._first_slots() + self.order, panel)
        with self._lock:
            self.running.discard(place)
            if pid is not None:
                self.running.add(pid)
        if pid is None:
            body = "<p>Every place in this study has been taken. Thank you for your interest.</p>"
            return await _respond(send, 410, _page("The study is complete", body))
        self.say(f"a participant arrived: slot {pid} ({len(self.running)} running)")
        s = await asyncio.get_running_loop().run_in_executor(None, self.start_session, pid)
        await _redirect(send, s)

    async def _panel_return(self, send, query) -> None:
        """The experimenter says participant P returned on the panel: as her own Quit."""
        pid = query.get("participant", [""])[0]
        if pid not in self.manifest_assigned():
            return await _respond(send, 404, f"no participant {pid!r} was given a slot\n".encode())
        s = self.sessions.get(pid)
        if s is None or not s.quit("panel"):
            self.record_return(pid, "panel")  # her session not running: recorded all the same
        await send(
            {
                "type": "http.response.start",
                "status": 303,
                "headers": [
                    (b"location", f"experimenter?token={self.experimenter_token}".encode())
                ],
            }
        )
        await send({"type": "http.response.body", "body": b""})

    def manifest_assigned(self) -> list[str]:
        return self._manifest().assigned()

    def _left_page(self) -> bytes:
        url = self.protocol.settings.live.return_url
        back = (
            f'<p><a href="{html.escape(url)}">Back to the study\'s website</a></p>' if url else ""
        )
        body = "<p>You have left this study. Thank you for your time.</p>" + back
        return _page("You have left the study", body)

    def _full_page(self) -> bytes:
        est = self.estimate_min()
        wait = (
            f"A session takes about {est:.0f} min (the median so far), so a place usually frees "
            "within that time."
            if est is not None
            else "Places free as sessions finish."
        )
        body = (
            f"<p>The study is full right now: {len(self.running)} people are taking part, "
            f"the most it runs at once. {wait}</p>"
            f"<p>Keep this page open: it tries again by itself every {RETRY_S} s. Or come back "
            "later with the same link.</p>"
        )
        return _page("Please wait a moment", body, refresh=str(RETRY_S))

    def _experimenter_page(self) -> bytes:
        rows = self.rows()
        cells = "".join(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(v))}</td>"
                for v in (
                    r["participant"],
                    "done" if r["done"] else (r["phase"] or "") if r["running"] else "stopped",
                    "" if r["trial"] is None else f"{r['trial']} of {r['rounds']}",
                    r["step"] if r["phase"] == "trial" else "",
                    "yes" if r["connected"] else "no",
                    "ALERT: the arm holds for her" if r["hold_warned"] else "",
                )
            )
            + f'<td><a href="{html.escape(r["experimenter_page"])}">open</a></td><td>'
            + (
                f"returned ({r['returned']})"
                if r["returned"]
                else (
                    '<form method="post" action="return?'
                    + html.escape(
                        urlencode(
                            {"token": self.experimenter_token, "participant": r["participant"]}
                        )
                    )
                    + '"><button>she returned on the panel</button></form>'
                )
                if r["running"]
                else ""
            )
            + "</td></tr>"
            for r in rows
        )
        join = "join?" + urlencode({"token": self.join_token})
        body = (
            f"<p>{len(self.running)} of {self.capacity} sessions running "
            f"(capacity). The participants' link: <code>{html.escape(join)}</code> on this "
            "server.</p><table><tr><th>participant</th><th>now</th><th>trial</th><th>step</th>"
            f"<th>page connected</th><th></th><th>her session</th><th>return</th></tr>"
            f"{cells}</table>"
        )
        return _page(f"Study {self.protocol.study.name}: sessions", body, refresh="2")

    # --- running ---------------------------------------------------------------------------------
    def serve(self, sock) -> None:
        import uvicorn

        # the task model once, before any session's thread wants it (each built its own: 14 s)
        assemble(self.protocol)

        config = uvicorn.Config(
            self, log_level="warning", lifespan="off", ws_ping_interval=5, ws_ping_timeout=5
        )
        server = uvicorn.Server(config)
        started = threading.Event()

        def run():
            self.loop = asyncio.new_event_loop()
            asyncio.set_event_loop(self.loop)
            started.set()
            self.loop.run_until_complete(server.serve(sockets=[sock]))

        thread = threading.Thread(target=run, name="commplan-web", daemon=True)
        thread.start()
        started.wait()
        t_end = time.monotonic() + 30
        while not server.started:
            if not thread.is_alive() or time.monotonic() > t_end:
                raise RuntimeError("the web server did not start")
            time.sleep(0.01)
        host, port = sock.getsockname()[:2]
        base = f"http://{f'[{host}]' if ':' in host else host}:{port}{self.root_path}"
        print(f"participants' link: {base}/join?token={self.join_token}", file=self.stderr)
        print(
            f"experimenter page:  {base}/experimenter?token={self.experimenter_token}",
            file=self.stderr,
            flush=True,
        )
        if not is_loopback(host):
            self.say(f"listening on {host}: other machines that reach it can open the pages")
        if self.planners is not None:
            self.say(
                f"the planners run on the Dask scheduler at {self.planners.address} "
                f"({len(self.planners.workers)} worker(s))"
            )
        self.say(f"at most {self.capacity} sessions at once")
        self.resume_assigned()
        try:
            while thread.is_alive():
                time.sleep(0.5)
        finally:
            server.should_exit = True
            for s in self.sessions.values():
                if s.planner is not None:
                    s.planner.close()


async def _redirect(send, s: BrowserSession) -> None:
    """To her session's page, relative to the link (so a proxy's sub-path stays)."""
    where = "./?" + urlencode({"token": s.server.participant_token})
    await send(
        {
            "type": "http.response.start",
            "status": 303,
            "headers": [(b"location", where.encode()), (b"cache-control", b"no-store")],
        }
    )
    await send({"type": "http.response.body", "body": b""})


async def _respond(send, status: int, body: bytes, media="text/html; charset=utf-8", retry=False):
    headers = [
        (b"content-type", media.encode()),
        (b"content-length", str(len(body)).encode()),
        (b"cache-control", b"no-store"),
    ]
    if retry:
        headers.append((b"retry-after", str(RETRY_S).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


def serve_online(
    protocol: Protocol | str,
    out,
    *,
    capacity: int | None = None,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    participants: int | None = None,
    stderr=None,
    command: str = "",
    root_path: str = "",
    dask: str | None = None,
) -> None:
    """Serve study `out` online until stopped (Ctrl-C, or killed: the same call continues).
    `dask`: the address of a Dask scheduler whose workers run the sessions' planners (default
    capacity then: its workers, one planner each)."""
    stderr = stderr or sys.stderr
    if not isinstance(protocol, Protocol):
        protocol = load_protocol(protocol)
    check_live_protocol(protocol)
    if capacity is not None and capacity < 1:
        raise BadInput("expected an integer >= 1", field="capacity", value=capacity)
    if root_path and (not root_path.startswith("/") or "?" in root_path or "#" in root_path):
        raise BadInput("expected a path such as /study", field="root-path", value=root_path)
    sock = listen_socket(host, port)
    planners = None
    try:
        if dask:
            from commplan_study.web.dask_planner import DaskPlanners

            planners = DaskPlanners(dask)
        with open_study(protocol, out, participants=participants) as study:
            OnlineStudy(
                protocol,
                study,
                capacity or (len(planners.workers) if planners else default_capacity()),
                stderr,
                command=command,
                root_path=root_path,
                planners=planners,
            ).serve(sock)
    finally:
        sock.close()
        if planners is not None:
            planners.close()
