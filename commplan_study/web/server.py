"""The session's web server: Starlette on uvicorn, with websockets.

    /?token=P                 the participant's page      /ws?token=P            its socket
    /experimenter?token=E     the experimenter's page     /ws/experimenter?token=E
    /static/...?token=P|E     the pages' scripts and style (package data, no CDN)

Every request must carry its page's token; anything else gets 403 (but /favicon.ico, which a
browser asks for on its own and which holds nothing: 204). The tokens are random, one pair per
participant of a study, kept in the study directory (`session_tokens`: `.session-tokens/P04.json`,
mode 0600), so the same session started again after a crash has the same addresses and the
pages that were open reconnect by themselves; they are printed only as the two addresses on the
terminal, never into a log. Only one participant socket is served at a time: a second one is
told the session is in use and closed (unless the first is gone within `RELOAD_GRACE_S`: a
reloaded page's new socket may arrive before its old one's close). Losing the participant's socket pauses the trial
(`Channel.connected`); a new one resumes it after `RESUME_DELAY_S`, and her page is told so.

The server runs its event loop in a thread of its own; the session driver (main thread) sends
through `publish*` (thread-safe) and reads the participant's keys from the `Channel`.
"""

from __future__ import annotations

import asyncio
import errno
import ipaddress
import json
import os
import secrets
import socket
import threading
import time
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs

from commplan_study.errors import BadInput
from commplan_study.files import write_atomic
from commplan_study.humans.channel import Channel

RESUME_DELAY_S = 2.0  # after a reconnect: time to find the keys again
RELOAD_GRACE_S = 1.0  # a reloaded page's new socket can come before its old one is closed
TOKEN_DIR = ".session-tokens"  # in the study directory: one file of tokens per participant
TOKEN_BYTES = 18  # 24 URL-safe characters
STATIC_FILES = ("participant.js", "kitchen.js", "experimenter.js", "style.css")
_TYPES = {
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".html": "text/html; charset=utf-8",
}


def _static(name: str) -> bytes:
    return resources.files("commplan_study.web").joinpath("static", name).read_bytes()


def session_tokens(study_root: str | os.PathLike, participant: str) -> tuple[str, str]:
    """(participant's token, experimenter's token) of `participant`'s session in this study:
    read from `STUDY/.session-tokens/<participant>.json`, made (random, mode 0600 in a 0700
    folder) the first time, so that a restarted session keeps its addresses."""
    folder = Path(study_root) / TOKEN_DIR
    path = folder / f"{participant}.json"
    if path.is_file():
        try:
            doc = json.loads(path.read_text())
            tokens = (doc["participant"], doc["experimenter"])
        except (OSError, ValueError, KeyError, TypeError):
            tokens = ()
        if (
            len(tokens) != 2
            or not all(isinstance(t, str) and len(t) >= 16 for t in tokens)
            or tokens[0] == tokens[1]
        ):
            raise BadInput(
                f"{path}: expected the session's two tokens (participant, "
                "experimenter); delete the file to give the session new addresses"
            )
        if path.stat().st_mode & 0o077:
            os.chmod(path, 0o600)  # whoever loosened it: the tokens are the session's keys
        return tokens
    folder.mkdir(mode=0o700, exist_ok=True)
    tokens = (secrets.token_urlsafe(TOKEN_BYTES), secrets.token_urlsafe(TOKEN_BYTES))
    write_atomic(
        path, json.dumps({"participant": tokens[0], "experimenter": tokens[1]}).encode(), mode=0o600
    )
    return tokens


def is_loopback(host: str) -> bool:
    """Whether `host` is an address (or a name) of this machine only, as 127.0.0.0/8 and ::1."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    return bool(infos) and all(
        ipaddress.ip_address(i[4][0].split("%")[0]).is_loopback for i in infos
    )


def listen_socket(host: str, port: int) -> socket.socket:
    """A socket bound to (host, port), before anything else of the session is made; BadInput
    naming `host` (not an address of this machine) or `port` (in use, or not allowed)."""
    try:
        infos = socket.getaddrinfo(
            host.strip("[]"), port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except (socket.gaierror, UnicodeError) as exc:
        raise BadInput(
            f"not an address or host name this machine can listen on "
            f"({getattr(exc, 'strerror', None) or exc})",
            field="host",
            value=host,
        ) from None
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        if exc.errno in (errno.EADDRINUSE, errno.EACCES):
            raise BadInput(
                f"cannot listen on it at {host} ({exc.strerror}); another port, or "
                "0 for any free one",
                field="port",
                value=port,
            ) from None
        raise BadInput(
            f"not an address of this machine ({exc.strerror or exc})", field="host", value=host
        ) from None
    return sock


class LiveServer:
    """State shared by the pages: the latest phase, state and status, and their sockets."""

    def __init__(
        self, channel: Channel, tokens: tuple[str, str], *, on_form, on_command, status, on_quit
    ):
        self.channel = channel
        self.on_quit = on_quit  # () -> None: she pressed "Quit the study" and confirmed
        self.participant_token, self.experimenter_token = tokens
        self.on_form = on_form  # (form, condition, answers) -> error text or None
        # (command dict) from the experimenter -> a reply to the page that sent it, or None
        self.on_command = on_command
        self.status = status  # () -> dict for the experimenter's page
        self.config: dict = {}
        # the domain's scene script, (package, file) (`Domain.live_scene`): served by its name
        self.scene = ("commplan_study.web", "static/kitchen.js")
        self.answers = 5  # her answers: keys 1..answers (`Domain.live_answers`)
        self.phase: dict = {"type": "phase", "phase": "starting"}
        self.state: dict | None = None
        self.latency: list[float] = []  # key press -> screen, ms, reported by the page
        self._participant = None
        self._queues: dict[object, asyncio.Queue] = {}
        self.loop: asyncio.AbstractEventLoop | None = None
        self.app = self._build_app()

    # --- thread-safe, from the driver ----------------------------------------------------------
    def publish_phase(self, phase: dict) -> None:
        self.phase = {"type": "phase", **phase}
        self.post(self.phase, participant=True, experimenter=True)

    def publish_state(self, state: dict) -> None:
        self.state = {"type": "state", **state}
        self.post(self.state, participant=True, experimenter=True)

    def publish_status(self) -> None:
        self.post({"type": "status", **self.status()}, participant=False, experimenter=True)

    def post(self, msg: dict, *, participant: bool, experimenter: bool) -> None:
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self._fan_out, msg, participant, experimenter)

    def _fan_out(self, msg, participant, experimenter) -> None:
        for ws, q in list(self._queues.items()):
            is_p = ws is self._participant
            if (is_p and participant) or (not is_p and experimenter and ws.scope["path"] != "/ws"):
                q.put_nowait(msg)

    # --- the app -------------------------------------------------------------------------------
    def _build_app(self):
        from starlette.applications import Starlette
        from starlette.responses import Response
        from starlette.routing import Route, WebSocketRoute

        def page(name: str, token_attr: str):
            async def endpoint(request):
                html = (
                    _static(name)
                    .decode()
                    .replace("__SCENE__", self.scene[1].rsplit("/", 1)[-1])
                    .replace("__TOKEN__", getattr(self, token_attr))
                )
                return Response(
                    html, media_type=_TYPES[".html"], headers={"Cache-Control": "no-store"}
                )

            return endpoint

        async def static(request):
            name = request.path_params["name"]
            package, scene = self.scene
            if name == scene.rsplit("/", 1)[-1]:  # a domain's own, from its folder
                body = resources.files(package).joinpath(scene).read_bytes()
            elif name in STATIC_FILES:
                body = _static(name)
            else:
                return Response("not found", status_code=404)
            return Response(
                body,
                media_type=_TYPES["." + name.rsplit(".", 1)[1]],
                headers={"Cache-Control": "no-store"},
            )

        async def favicon(request):
            return Response(status_code=204)

        app = Starlette(
            routes=[
                Route("/favicon.ico", favicon),
                Route("/", page("participant.html", "participant_token")),
                Route("/experimenter", page("experimenter.html", "experimenter_token")),
                Route("/static/{name}", static),
                WebSocketRoute("/ws", self._participant_socket),
                WebSocketRoute("/ws/experimenter", self._experimenter_socket),
            ]
        )
        return _TokenGate(app, self)

    async def _sender(self, ws, q: asyncio.Queue) -> None:
        while True:
            msg = await q.get()
            await ws.send_text(json.dumps(msg, separators=(",", ":")))

    async def _serve_socket(self, ws, handle, first: list[dict]) -> None:
        """Serve one socket: `first` (what the page is told on arrival, a snapshot), then every
        message fanned out. Its queue is registered and the snapshot queued with no await
        between: a phase published while the page arrived was lost when the snapshot was sent
        first (her page, back after a restart, waited for a phase that had gone by)."""
        q: asyncio.Queue = asyncio.Queue()
        self._queues[ws] = q
        for msg in first:
            q.put_nowait(msg)
        sender = asyncio.create_task(self._sender(ws, q))
        try:
            while True:
                text = await ws.receive_text()
                try:
                    msg = json.loads(text)
                except json.JSONDecodeError:
                    continue
                if isinstance(msg, dict):
                    await handle(msg, q)
        except Exception:  # noqa: BLE001 - a closed socket in any of starlette's ways
            pass
        finally:
            sender.cancel()
            self._queues.pop(ws, None)

    async def _participant_socket(self, ws) -> None:
        await ws.accept()
        t_end = time.monotonic() + RELOAD_GRACE_S
        while self._participant is not None and time.monotonic() < t_end:
            await asyncio.sleep(0.05)  # a reload: the old page's socket is on its way out
        if self._participant is not None:
            await ws.send_text(json.dumps({"type": "in_use"}))
            await ws.close(code=4409)
            return
        self._participant = ws
        self.channel.notify(connected=True, resume_at=time.monotonic() + RESUME_DELAY_S)
        q_init = [{"type": "config", **self.config}, self.phase]
        if self.state is not None:
            q_init.append(self.state)
        if self.phase.get("phase") == "trial":  # back in a running trial: say when it goes on
            q_init.append(
                {
                    "type": "resuming",
                    "in_s": RESUME_DELAY_S,
                    "step": None if self.state is None else self.state.get("step"),
                }
            )
            if self.channel.paused_by_experimenter:
                q_init.append({"type": "paused", "by": "experimenter"})
        self.publish_status()
        try:
            await self._serve_socket(ws, self._from_participant, q_init)
        finally:
            self._participant = None
            self.channel.notify(connected=False)
            self.publish_status()

    async def _from_participant(self, msg: dict, q: asyncio.Queue) -> None:
        kind = msg.get("type")
        if kind == "key" and isinstance(msg.get("key"), str):
            self.channel.key(msg["key"], bool(msg.get("down")))
        elif kind == "say" and msg.get("landmark") in range(1, self.answers + 1):
            self.channel.say(int(msg["landmark"]) - 1)
        elif kind == "form":
            # one small sqlite transaction: done in the loop, the one thread that uses the store
            error = self.on_form(msg.get("form"), msg.get("condition") or "", msg.get("answers"))
            q.put_nowait({"type": "form_error", "error": error} if error else {"type": "form_ok"})
        elif kind == "quit":
            self.on_quit()  # one small sqlite transaction too (her return), in the loop
        elif kind == "latency" and isinstance(msg.get("ms"), list):
            self.latency.extend(float(v) for v in msg["ms"][:10000] if isinstance(v, (int, float)))

    async def _experimenter_socket(self, ws) -> None:
        await ws.accept()
        first = [{"type": "config", **self.config}, self.phase, {"type": "status", **self.status()}]
        if self.state is not None:
            first.append(self.state)

        async def handle(msg, q):
            if msg.get("type") == "command":
                reply = self.on_command(msg)
                if reply is not None:  # an annotation stored: her page says "noted" only then
                    q.put_nowait(reply)
                self.publish_status()

        await self._serve_socket(ws, handle, first)

    # --- running -------------------------------------------------------------------------------
    def start(self, sock: socket.socket) -> tuple[str, int]:
        """Serve on `sock` (`listen_socket`) in a background thread; returns its (host, port)."""
        import uvicorn

        bound = sock.getsockname()[:2]
        config = uvicorn.Config(
            self.app, log_level="warning", lifespan="off", ws_ping_interval=5, ws_ping_timeout=5
        )
        self._server = uvicorn.Server(config)
        started = threading.Event()

        def run():
            loop = asyncio.new_event_loop()
            asyncio.set_event_loop(loop)
            self.loop = loop
            started.set()
            loop.run_until_complete(self._server.serve(sockets=[sock]))

        self._thread = threading.Thread(target=run, name="commplan-web", daemon=True)
        self._thread.start()
        started.wait()
        t_end = time.monotonic() + 30
        while not self._server.started:  # listening: the addresses printed next work at once
            if not self._thread.is_alive() or time.monotonic() > t_end:
                raise RuntimeError("the web server did not start")
            time.sleep(0.01)
        return bound[0], bound[1]

    def stop(self) -> None:
        if getattr(self, "_server", None) is not None:
            self._server.should_exit = True
            self._thread.join(10)


class _TokenGate:
    """ASGI middleware: 403 unless the query carries the token of the page asked for."""

    def __init__(self, app, server: LiveServer):
        self.app, self.server = app, server

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        path = scope["path"]
        if path == "/favicon.ico":  # asked for by the browser itself, without the query
            return await self.app(scope, receive, send)
        token = parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [""])[0]
        p, e = self.server.participant_token, self.server.experimenter_token
        if path in ("/", "/ws"):
            allowed = (p,)
        elif path in ("/experimenter", "/ws/experimenter"):
            allowed = (e,)
        else:
            allowed = (p, e)
        if any(secrets.compare_digest(token, a) for a in allowed):
            return await self.app(scope, receive, send)
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008})
            return
        body = b"403: this address needs the session's token (see the experimenter's terminal)\n"
        await send(
            {
                "type": "http.response.start",
                "status": 403,
                "headers": [
                    (b"content-type", b"text/plain; charset=utf-8"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
