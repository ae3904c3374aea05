"""The play page's web server: a Starlette app (one websocket, one static page) run by uvicorn on a bound socket."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import uvicorn
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from teamgail.errors import TeamGailError
from teamgail.play.session import PlaySession

STATIC = Path(__file__).resolve().parent / "static"
BUSY = (
    "another tab is already playing on this server: one player at a time, so close the other tab "
    "(several people at once: one server each, with its own --port and --out)."
)
BUSY_CODE = 4409
"""Websocket close code of a second tab (the page shows BUSY and does not reconnect)."""


class PlayApp:
    """The web app of one session: ``/`` the page, ``/static`` its script and style, ``/ws`` the game."""

    def __init__(self, session: PlaySession) -> None:
        self.session = session
        self.lock = asyncio.Lock()
        self.player: WebSocket | None = None
        self.app = Starlette(
            routes=[
                Route("/", self.index),
                WebSocketRoute("/ws", self.play),
                Mount("/static", StaticFiles(directory=STATIC), name="static"),
            ]
        )

    async def index(self, request: Request) -> FileResponse:
        """The page (no external assets: it works offline)."""
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def play(self, websocket: WebSocket) -> None:
        """One player's connection: a state after connecting and after every key press (``accepted`` says if used).

        A second tab while one is connected gets one message (``busy``) and is closed; the episode in
        progress lives on the server, so a reloaded or reopened tab continues it.
        """
        await websocket.accept()
        if self.player is not None:
            await websocket.send_json({"type": "busy", "message": BUSY})
            await websocket.close(code=BUSY_CODE)
            return
        self.player = websocket
        try:
            async with self.lock:
                state = self.session.state()
            await websocket.send_json({"type": "state", "accepted": False, **state})
            while True:
                key = _key(await websocket.receive_text())
                async with self.lock:  # the env and the file writes run off the event loop, one press at a time
                    used = await run_in_threadpool(self.session.press, key) if key is not None else False
                    state = self.session.state()
                await websocket.send_json({"type": "state", "accepted": used, **state})
        except WebSocketDisconnect:
            pass
        finally:
            self.player = None


def _key(text: str) -> str | None:
    """The ``key`` of a ``{"key": ...}`` message; anything else is no key (and is ignored)."""
    try:
        msg: Any = json.loads(text)
    except ValueError:
        return None
    key = msg.get("key") if isinstance(msg, dict) else None
    return key if isinstance(key, str) and len(key) <= 32 else None


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: a free one), or one TeamGailError sentence saying why not."""
    if not 0 <= port <= 65535:
        raise TeamGailError(f"--port must lie in [0, 65535], got {port}.")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise TeamGailError(f"--host {host} is not an address of this machine ({err.strerror}).") from None
    family, _, _, _, address = infos[0]
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
        sock.listen(16)
    except OSError as err:
        sock.close()
        raise TeamGailError(
            f"cannot listen on {host}:{port} ({err.strerror}); the port is probably in use, pick another with --port."
        ) from None
    return sock


def url(sock: socket.socket, host: str) -> str:
    """The page's address on ``sock``."""
    port = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def _server(session: PlaySession) -> uvicorn.Server:
    return uvicorn.Server(uvicorn.Config(PlayApp(session).app, log_level="warning", lifespan="off"))


def serve(session: PlaySession, sock: socket.socket) -> None:
    """Serve the page on ``sock`` until interrupted (Ctrl-C)."""
    _server(session).run(sockets=[sock])


@contextmanager
def background(session: PlaySession, host: str = "127.0.0.1", port: int = 0) -> Iterator[str]:
    """Serve ``session`` from a thread (tests and scripted players); yields the page's URL, stops on exit."""
    sock = bind(host, port)
    server = _server(session)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        for _ in range(500):
            if server.started or not thread.is_alive():
                break
            threading.Event().wait(0.01)
        if not server.started:
            raise TeamGailError("the play server did not start.")
        yield url(sock, host)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
