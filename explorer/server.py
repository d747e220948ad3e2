"""A viser server that checks every HTTP request (``access``) and every message (``gate``).

viser 1.1.1 starts its websockets server inside ``ViserServer()`` and passes the websockets
library one ``process_request`` hook (its file server), called for the page, for each file and
for the websocket handshake alike. There is no public way to add to it, so while the server
starts, the websockets ``serve`` that viser calls is wrapped to put the access check in front of
viser's hook. The wrap lasts only for that call (under a lock) and touches nothing else.
"""

from __future__ import annotations

import contextlib
import io
import threading
from collections.abc import Callable
from http import HTTPStatus

import viser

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


def open_server(host: str, port: int, policy: AccessPolicy) -> viser.ViserServer:
    """A started ViserServer on ``host``/``port`` (0: any free port) that only ``policy`` lets in.

    viser's own banner is swallowed: it prints URLs without the token, which would be refused.
    """
    import websockets.asyncio.server as ws_server

    original = ws_server.serve

    def serve(handler, *args, process_request=None, **kwargs):
        return original(handler, *args, process_request=guard(process_request, policy), **kwargs)

    with _START_LOCK:
        ws_server.serve = serve
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = original
    gate.install(server)
    return server
