"""A viser server that checks every HTTP request (``access``) and every message (``gate``).

viser 1.1.1 starts its websockets server inside ``ViserServer()`` and passes the websockets
library one ``process_request`` hook (its file server), called for the page, for each file and
for the websocket handshake alike. There is no public way to add to it, so while the server
starts, the websockets ``serve`` that viser calls is wrapped to put the access check in front of
viser's hook. The wrap lasts only for that call (under a lock) and touches nothing else.

The same wrap puts one more layer around viser's connection handler. viser decodes each frame a
browser sends (msgpack, then a message type it knows); a frame it cannot decode ends that
connection with an exception, which the websockets library printed with a full traceback.
Such a frame is a client's fault, not a bug here, so it is reported in one line instead and the
connection is closed as carrying invalid data; any other exception keeps its traceback.
"""

from __future__ import annotations

import contextlib
import io
import sys
import threading
from collections.abc import Callable
from http import HTTPStatus

import msgspec
import viser
from viser.infra import _infra
from websockets.frames import CloseCode

from colonslam.errors import one_line, short
from colonslam_explorer import gate
from colonslam_explorer.access import SECURITY_HEADERS, AccessPolicy, refusal_text

_START_LOCK = threading.Lock()


def guard(process_request: Callable | None, policy: AccessPolicy) -> Callable:
    """A ``process_request`` that refuses what ``policy`` refuses and then defers to viser's."""

    def guarded(connection, request):
        port = connection.local_address[1]
        headers = {name.lower(): value for name, value in request.headers.raw_items()}
        duplicated = [name for name in ("host", "origin") if len(request.headers.get_all(name)) > 1]
        verdict = policy.check(request.path, headers, port)
        if duplicated or not verdict.allowed:
            if duplicated:
                verdict = type(verdict)(False, f"more than one {duplicated[0].title()} header")
            response = connection.respond(HTTPStatus.FORBIDDEN, refusal_text(verdict))
            for name, value in SECURITY_HEADERS.items():
                response.headers[name] = value
            return response
        response = process_request(connection, request) if process_request is not None else None
        if response is not None:  # a page or file (None: go on with the websocket handshake)
            for name, value in SECURITY_HEADERS.items():
                response.headers[name] = value
            if verdict.set_cookie:
                response.headers["Set-Cookie"] = verdict.set_cookie
        return response

    return guarded


def _unreadable_message(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while viser read or decoded one incoming frame (not while acting on it:
    viser runs the handlers of a decoded message as tasks of their own)."""
    reader = _infra._message_consumer.__code__
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code is reader:
            return True
        tb = tb.tb_next
    return False


def _what_was_wrong(exc: BaseException) -> str:
    if isinstance(exc, msgspec.DecodeError):
        return "not MessagePack"
    if isinstance(exc, KeyError):
        return f"unknown message type {short(exc.args[0])}" if exc.args and exc.args[0] != "type" else "no type"
    if isinstance(exc, AssertionError):
        return "a text frame"
    text = str(exc)
    return f"{type(exc).__name__}: {text if len(text) <= 80 else text[:79] + '…'}"


def quiet_about_bad_frames(handler: Callable) -> Callable:
    """viser's connection handler, with an undecodable frame reported in one line instead of a traceback."""

    async def handle(connection) -> None:
        try:
            await handler(connection)
        except Exception as exc:
            if not _unreadable_message(exc):
                raise
            host, port = (tuple(connection.remote_address or ()) + ("?", "?"))[:2]
            print(one_line(f"colonslam explore: closed the connection of {host}:{port}, which sent a message "
                           f"viser cannot read ({_what_was_wrong(exc)}); other browsers are not affected"),
                  file=sys.stderr, flush=True)
            await connection.close(CloseCode.INVALID_DATA, "unreadable message")

    return handle


def open_server(host: str, port: int, policy: AccessPolicy) -> viser.ViserServer:
    """A started ViserServer on ``host``/``port`` (0: any free port) that only ``policy`` lets in.

    viser's own banner is swallowed: it prints URLs without the token, which would be refused.
    """
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    def serve(handler, *args, process_request=None, **kwargs):
        return original(quiet_about_bad_frames(handler), *args, process_request=guard(process_request, policy),
                        **kwargs)

    with _START_LOCK:
        ws_server.serve = serve
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = original
    gate.install(server)
    return server
