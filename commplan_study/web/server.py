"""The session's web server: Starlette on uvicorn, with websockets.

    /?token=P                 the participant's page      /ws?token=P            its socket
    /experimenter?token=E     the experimenter's page     /ws/experimenter?token=E
    /static/...?token=P|E     the pages' scripts and style (package data, no CDN)

Every request must carry its page's token (random per session run); anything else gets 403.
Only one participant socket is served at a time: a second one is told the session is in use and
closed. Losing the participant's socket pauses the trial (`Channel.connected`); a new one resumes
it after `RESUME_DELAY_S`.

The server runs its event loop in a thread of its own; the session driver (main thread) sends
through `publish*` (thread-safe) and reads the participant's keys from the `Channel`.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import socket
import threading
import time
from importlib import resources
from urllib.parse import parse_qs

from commplan_study.errors import BadInput
from commplan_study.humans.live import Channel

RESUME_DELAY_S = 2.0   # after a reconnect: time to find the keys again
STATIC_FILES = ("participant.js", "kitchen.js", "experimenter.js", "style.css")
_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
          ".html": "text/html; charset=utf-8"}


def _static(name: str) -> bytes:
    return resources.files("commplan_study.web").joinpath("static", name).read_bytes()


class LiveServer:
    """State shared by the pages: the latest phase, state and status, and their sockets."""

    def __init__(self, channel: Channel, *, on_form, on_command, status):
        self.channel = channel
        self.participant_token = secrets.token_urlsafe(18)
        self.experimenter_token = secrets.token_urlsafe(18)
        self.on_form = on_form          # (form, condition, answers) -> error text or None
        self.on_command = on_command    # (command dict) from the experimenter
        self.status = status            # () -> dict for the experimenter's page
        self.config: dict = {}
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
                html = _static(name).decode().replace("__TOKEN__", getattr(self, token_attr))
                return Response(html, media_type=_TYPES[".html"],
                                headers={"Cache-Control": "no-store"})
            return endpoint

        async def static(request):
            name = request.path_params["name"]
            if name not in STATIC_FILES:
                return Response("not found", status_code=404)
            return Response(_static(name), media_type=_TYPES["." + name.rsplit(".", 1)[1]],
                            headers={"Cache-Control": "no-store"})

        app = Starlette(routes=[
            Route("/", page("participant.html", "participant_token")),
            Route("/experimenter", page("experimenter.html", "experimenter_token")),
            Route("/static/{name}", static),
            WebSocketRoute("/ws", self._participant_socket),
            WebSocketRoute("/ws/experimenter", self._experimenter_socket),
        ])
        return _TokenGate(app, self)

    async def _sender(self, ws, q: asyncio.Queue) -> None:
        while True:
            msg = await q.get()
            await ws.send_text(json.dumps(msg, separators=(",", ":")))

    async def _serve_socket(self, ws, handle) -> None:
        q: asyncio.Queue = asyncio.Queue()
        self._queues[ws] = q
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
        if self._participant is not None:
            await ws.send_text(json.dumps({"type": "in_use"}))
            await ws.close(code=4409)
            return
        self._participant = ws
        self.channel.notify(connected=True, resume_at=time.monotonic() + RESUME_DELAY_S)
        q_init = [{"type": "config", **self.config}, self.phase]
        if self.state is not None:
            q_init.append(self.state)
        for msg in q_init:
            await ws.send_text(json.dumps(msg, separators=(",", ":")))
        self.publish_status()
        try:
            await self._serve_socket(ws, self._from_participant)
        finally:
            self._participant = None
            self.channel.notify(connected=False)
            self.publish_status()

    async def _from_participant(self, msg: dict, q: asyncio.Queue) -> None:
        kind = msg.get("type")
        if kind == "key" and isinstance(msg.get("key"), str):
            self.channel.key(msg["key"], bool(msg.get("down")))
        elif kind == "say" and msg.get("landmark") in (1, 2, 3, 4, 5):
            self.channel.say(int(msg["landmark"]) - 1)
        elif kind == "form":
            # one small sqlite transaction: done in the loop, the one thread that uses the store
            error = self.on_form(msg.get("form"), msg.get("condition") or "", msg.get("answers"))
            q.put_nowait({"type": "form_error", "error": error} if error else {"type": "form_ok"})
        elif kind == "latency" and isinstance(msg.get("ms"), list):
            self.latency.extend(float(v) for v in msg["ms"][:10000]
                                if isinstance(v, (int, float)))

    async def _experimenter_socket(self, ws) -> None:
        await ws.accept()
        for msg in ({"type": "config", **self.config}, self.phase,
                    {"type": "status", **self.status()}):
            await ws.send_text(json.dumps(msg, separators=(",", ":")))
        if self.state is not None:
            await ws.send_text(json.dumps(self.state, separators=(",", ":")))

        async def handle(msg, q):
            if msg.get("type") == "command":
                self.on_command(msg)
                self.publish_status()

        await self._serve_socket(ws, handle)

    # --- running -------------------------------------------------------------------------------
    def start(self, host: str, port: int) -> tuple[str, int]:
        """Serve in a background thread; returns the bound (host, port)."""
        import uvicorn

        try:
            sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
        except OSError as exc:
            raise BadInput(f"cannot listen on {host} there ({exc.strerror or exc})",
                           field="port", value=port) from None
        bound = sock.getsockname()[:2]
        config = uvicorn.Config(self.app, log_level="warning", lifespan="off",
                                ws_ping_interval=5, ws_ping_timeout=5)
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
        await send({"type": "http.response.start", "status": 403,
                    "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
