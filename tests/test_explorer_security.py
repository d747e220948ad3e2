"""The explorer refuses foreign pages and survives hostile clients (no browser: raw HTTP and websockets).

A guarded server (token, Host and Origin checks, message gate) serves a small synthetic map; the
tests talk to it as an attacker would: without the token, with a wrong one, with another site's
Host or Origin, and, once in, with messages a real browser never sends.
"""

from __future__ import annotations

import math
import time
import urllib.error
import urllib.request

import msgspec
import pytest
import viser
import zstandard
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from colonslam.errors import ConfigError
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.access import TOKEN_ENV, AccessPolicy, choose_token, cookie_name, is_loopback, server_url
from colonslam_explorer.app import Explorer
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.gate import check_value
from colonslam_explorer.server import open_server

TOKEN = "test-token-0123456789"
PROTOCOL = f"viser-v{viser.__version__}"


# ---------------------------------------------------------------------------- pure checks

def headers(host="127.0.0.1:8080", origin=None, cookie=None) -> dict[str, str]:
    h = {"host": host}
    if origin is not None:
        h["origin"] = origin
    if cookie is not None:
        h["cookie"] = cookie
    return h


def test_policy_token_host_and_origin():
    local = AccessPolicy(token=TOKEN)
    ok = local.check(f"/?token={TOKEN}", headers(), 8080)
    assert ok.allowed and ok.set_cookie.startswith(f"{cookie_name(8080)}={TOKEN};")
    assert "HttpOnly" in ok.set_cookie and "SameSite=Strict" in ok.set_cookie
    assert local.check("/", headers(cookie=f"{cookie_name(8080)}={TOKEN}"), 8080).allowed
    assert local.check("/", headers(host="localhost:8080", cookie=f"{cookie_name(8080)}={TOKEN}"), 8080).allowed
    assert local.check(f"/?token={TOKEN}", headers(host="[::1]:8080"), 8080).allowed
    refused = {
        "no token": local.check("/", headers(), 8080),
        "wrong token": local.check("/?token=nope", headers(), 8080),
        "another port's cookie": local.check("/", headers(cookie=f"{cookie_name(8081)}={TOKEN}"), 8080),
        "rebinding Host": local.check(f"/?token={TOKEN}", headers(host="evil.example:8080"), 8080),
        "LAN IP on a loopback bind": local.check(f"/?token={TOKEN}", headers(host="192.168.1.9:8080"), 8080),
        "no Host": local.check(f"/?token={TOKEN}", {}, 8080),
        "foreign Origin": local.check(f"/?token={TOKEN}", headers(origin="http://evil.example"), 8080),
        "other local port": local.check(f"/?token={TOKEN}", headers(origin="http://127.0.0.1:9999"), 8080),
        "null Origin": local.check(f"/?token={TOKEN}", headers(origin="null"), 8080),
        "garbage Host": local.check(f"/?token={TOKEN}", headers(host="a b@c"), 8080),
    }
    assert [name for name, verdict in refused.items() if verdict.allowed] == []
    assert local.check(f"/?token={TOKEN}", headers(origin="http://127.0.0.1:8080"), 8080).allowed

    network = AccessPolicy(token=TOKEN, bind_host="0.0.0.0", machine_names=("lab-pc",), extra_hosts=("proxy.lan",))
    for host in ("lab-pc:8080", "192.168.1.9:8080", "proxy.lan:8080", "127.0.0.1:8080"):
        assert network.check(f"/?token={TOKEN}", headers(host=host), 8080).allowed, host
    assert not network.check(f"/?token={TOKEN}", headers(host="evil.example:8080"), 8080).allowed
    assert not network.check("/", headers(host="lab-pc:8080"), 8080).allowed  # still needs the token


def test_token_choice_and_loopback_names():
    assert choose_token(None, {}) != choose_token(None, {})  # random per launch
    assert len(choose_token(None, {})) >= 24
    assert choose_token(None, {TOKEN_ENV: TOKEN}) == TOKEN
    assert choose_token("given-token-abcdef", {TOKEN_ENV: TOKEN}) == "given-token-abcdef"
    for bad in ("short", "has space in it", "x" * 300, "bad/slash/token?"):
        with pytest.raises(ConfigError):
            choose_token(bad, {})
    assert is_loopback("localhost") and is_loopback("::1") and is_loopback("127.0.0.2")
    assert not is_loopback("0.0.0.0") and not is_loopback("::")
    assert server_url("::", 8080, "t") == "http://[::1]:8080/?token=t"
    assert server_url("0.0.0.0", 8080, "t") == "http://127.0.0.1:8080/?token=t"


def test_gate_values():
    slider = {"min": 0, "max": 10, "step": 1, "disabled": False, "visible": True}
    assert check_value("slider", slider, 10, 4) == (True, 4)
    assert check_value("slider", slider, 10, 4.0) == (True, 4)
    for bad in (1e300, -5, 11, 3.5, math.nan, math.inf, "7", None, True, [1], 10 ** 400):
        assert not check_value("slider", slider, 10, bad)[0], bad
    dropdown = {"options": ("a", "b"), "disabled": False, "visible": True}
    assert check_value("dropdown", dropdown, "a", "b") == (True, "b")
    assert not check_value("dropdown", dropdown, "a", "c")[0]
    assert not check_value("dropdown", dropdown, "a", ["a"])[0]
    assert not check_value("checkbox", {}, False, "yes")[0] and check_value("checkbox", {}, False, True)[0]
    assert not check_value("button", {"disabled": True}, False, True)[0]
    assert check_value("button", {"disabled": False}, False, True)[0]
    assert not check_value("unknown widget", {}, 0, 0)[0]


# ------------------------------------------------------------------------- a live server

@pytest.fixture(scope="module")
def served(tmp_path_factory):
    data = load_explorer_data(write_synthetic_dataset(tmp_path_factory.mktemp("security"), 10, seed=5, points=20))
    server = open_server("127.0.0.1", 0, AccessPolicy(token=TOKEN))
    try:
        yield Explorer(server, data), server.get_port()
    finally:
        server.stop()


def get(port: int, path: str = "/", **extra: str) -> tuple[int, dict, bytes]:
    request = urllib.request.Request(f"http://127.0.0.1:{port}{path}", headers=extra)
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def open_socket(port: int, token: str | None = TOKEN, origin: str | None = None, host: str | None = None,
                cookie: str | None = None):
    extra = {}
    if host:
        extra["Host"] = host
    if cookie:
        extra["Cookie"] = cookie
    query = f"/?token={token}" if token else "/"
    return connect(f"ws://127.0.0.1:{port}{query}", subprotocols=[PROTOCOL], origin=origin,
                   additional_headers=extra, open_timeout=10)


def refused_status(**kwargs) -> int | None:
    try:
        with open_socket(**kwargs):
            return None
    except InvalidStatus as exc:
        return exc.response.status_code


def test_page_needs_token_and_this_host(served):
    _, port = served
    status, head, body = get(port, f"/?token={TOKEN}")
    assert status == 200 and b"<html" in body.lower()
    assert head["Set-Cookie"].startswith(f"{cookie_name(port)}={TOKEN}")
    assert head["X-Frame-Options"] == "DENY" and head["Referrer-Policy"] == "no-referrer"
    assert get(port, "/", Cookie=f"{cookie_name(port)}={TOKEN}")[0] == 200  # a reload, by cookie
    for path, extra in [("/", {}), ("/?token=wrong-token-000000", {}), (f"/?token={TOKEN}", {"Host": "evil.example"}),
                        (f"/?token={TOKEN}", {"Host": f"evil.example:{port}"}), ("/index.html", {})]:
        status, _, body = get(port, path, **extra)
        assert status == 403 and b"<html" not in body.lower(), (path, extra)


def test_websocket_needs_token_this_host_and_this_origin(served):
    _, port = served
    with open_socket(port, origin=f"http://127.0.0.1:{port}") as ws:
        assert len(ws.recv(timeout=10)) > 16  # the scene arrives
    with open_socket(port, token=None, cookie=f"{cookie_name(port)}={TOKEN}") as ws:
        assert ws.recv(timeout=10)
    assert refused_status(port=port, token=None) == 403
    assert refused_status(port=port, token="wrong-token-000000") == 403
    assert refused_status(port=port, origin="http://evil.example") == 403
    assert refused_status(port=port, origin=f"http://127.0.0.1:{port + 1}") == 403  # another local page
    assert refused_status(port=port, host="evil.example") == 403


# ----------------------------------------------------------------------- hostile messages

def send(ws, message: dict) -> None:
    ws.send(msgspec.msgpack.encode(message))


def camera_message(**override) -> dict:
    message = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 5.0],
               "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 900, "image_width": 1400,
               "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]}
    message.update(override)
    return message


def decode_frame(frame: bytes) -> list[dict]:
    """viser's wire format: sizes, zstd-compressed msgpack, then raw buffers."""
    size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def replayed_state(port: int, ex) -> tuple[list[dict], object]:
    """Every message a newly connecting browser is sent (the shared replay, then its own panel and
    scene once it reports its camera), and the view the explorer made for it."""
    messages: list[dict] = []
    before = set(ex.sessions)
    with open_socket(port) as ws:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(m["type"] == "ReplayDoneMessage" for m in messages):
            messages += decode_frame(ws.recv(timeout=10))
        send(ws, camera_message())
        wait_until(lambda: set(ex.sessions) - before, "the new browser's own view")
        (key,) = set(ex.sessions) - before
        while True:
            try:
                messages += decode_frame(ws.recv(timeout=2))
            except TimeoutError:
                return messages, ex.sessions[key]


def widget_value(messages: list[dict], uuid: str):
    value = None
    for m in messages:
        if m.get("uuid") == uuid and "value" in m:
            value = m["value"]
        if m["type"] == "GuiUpdateMessage" and m["uuid"] == uuid and "value" in m["updates"]:
            value = m["updates"]["value"]
    return value


def wait_until(predicate, what: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


# viser warns that the 40-entry camera quaternion below does not match its annotation: the malformed message is the point
@pytest.mark.filterwarnings("ignore:.*does not match annotation:UserWarning")
def test_hostile_messages_leave_every_client_served(served, capfd):
    ex, port = served
    total = len(ex.decisions)
    with open_socket(port) as bystander, open_socket(port) as attacker:
        send(bystander, camera_message())
        wait_until(lambda: len(ex.sessions) == 1, "the bystander's view")
        (theirs,) = ex.sessions.values()
        send(attacker, camera_message())
        wait_until(lambda: len(ex.sessions) == 2, "two views")
        mine = next(v for v in ex.sessions.values() if v is not theirs)
        slider, picker, export = mine.panel.replay, mine.panel.node, mine.panel.export
        last = len(ex.data.tmap.nodes) - 1
        last_option = next(label for label, n in mine._options.items() if n == last)
        send(attacker, {"type": "GuiUpdateMessage", "uuid": picker._impl.uuid, "updates": {"value": last_option}})
        wait_until(lambda: mine.selected == last, "the attacker's valid selection")
        assert theirs.selected is None  # its own view: the other tab is not moved

        hostile = [
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"value": 1e300}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"value": -5}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"value": "3"}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"value": 2.5}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"max": 1e300}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": {"value": 3, "min": -10}},
            {"type": "GuiUpdateMessage", "uuid": picker._impl.uuid, "updates": {"value": "../../etc/passwd"}},
            {"type": "GuiUpdateMessage", "uuid": picker._impl.uuid, "updates": {"value": ["Node 0"]}},
            {"type": "GuiUpdateMessage", "uuid": picker._impl.uuid, "updates": {"options": ["x"]}},
            {"type": "GuiUpdateMessage", "uuid": mine.panel.only_false._impl.uuid, "updates": {"value": "yes"}},
            {"type": "GuiUpdateMessage", "uuid": mine.panel.point_colors._impl.uuid, "updates": {"value": "evil"}},
            {"type": "GuiUpdateMessage", "uuid": mine.panel.frame._impl.uuid, "updates": {"value": "evil"}},
            # the other tab's own widgets, named by a tab that does not have them: nothing to change
            {"type": "GuiUpdateMessage", "uuid": theirs.panel.node._impl.uuid, "updates": {"value": last_option}},
            {"type": "GuiUpdateMessage", "uuid": theirs.panel.replay._impl.uuid, "updates": {"value": 1}},
            {"type": "GuiUpdateMessage", "uuid": ["not", "a", "uuid"], "updates": {"value": 1}},
            {"type": "GuiUpdateMessage", "uuid": "no-such-widget", "updates": {"value": 1}},
            {"type": "GuiUpdateMessage", "uuid": slider._impl.uuid, "updates": "value"},
            {"type": "ShareUrlRequest"},
            {"type": "FileTransferStartUpload", "source_component_uuid": "x", "transfer_uuid": "y",
             "filename": "../../x", "mime_type": "a", "part_count": 10 ** 9, "size_bytes": 10 ** 12},
            {"type": "SceneNodeClickMessage", "name": {"a": 1}, "instance_index": None, "ray_origin": [0, 0, 0],
             "ray_direction": [0, 0, 1], "screen_pos": [0, 0], "modifier": None},
            camera_message(fov=math.nan), camera_message(wxyz=[1.0] * 40), camera_message(image_width=2 ** 40),
        ]
        for message in hostile:
            send(attacker, message)
        mine.select(None)
        send(attacker, {"type": "GuiUpdateMessage", "uuid": export._impl.uuid, "updates": {"value": True}})  # disabled
        time.sleep(1.0)
        assert mine.view.k == total and slider.value == total and slider._impl.props.max == total
        assert picker.value == "(none)" and "x" not in picker.options and mine.only_false is False
        assert mine.cv.point_colors != "evil" and mine.cv.frame != "evil" and ex.server._share_tunnel is None
        assert theirs.selected is None and theirs.view.k == total and theirs.panel.replay.value == total

        send(attacker, {"type": "NoSuchMessage"})  # viser drops the connection: the attacker's alone
        with pytest.raises(ConnectionClosed):
            for _ in range(100):
                attacker.recv(timeout=10)

        for frame in (b"\xc1 not msgpack", "a text frame", msgspec.msgpack.encode({"type": "ViewerCameraMessage"})):
            with open_socket(port) as garbage:
                garbage.send(frame)
                with pytest.raises(ConnectionClosed):
                    for _ in range(100):
                        garbage.recv(timeout=10)
        # the server says so in one line per connection, without viser's traceback
        err = capfd.readouterr().err
        closed = [line for line in err.splitlines() if line.startswith("colonslam explore: closed the connection")]
        assert len(closed) == 4 and "Traceback" not in err, err
        assert "(unknown message type 'NoSuchMessage')" in closed[0] and "(not MessagePack)" in closed[1]
        assert "(a text frame)" in closed[2] and "TypeError" in closed[3]

        # the bystander is still served: its valid choices still act, on its own view
        bystander_slider = theirs.panel.replay
        send(bystander, {"type": "GuiUpdateMessage", "uuid": bystander_slider._impl.uuid, "updates": {"value": 3}})
        wait_until(lambda: theirs.view.k == 3, "the bystander's slider")
        assert bystander.recv(timeout=10)
        send(bystander, {"type": "GuiUpdateMessage", "uuid": bystander_slider._impl.uuid, "updates": {"value": total}})
        wait_until(lambda: theirs.view.k == total, "the bystander's slider back")

    # and a browser connecting afterwards gets a state it can show, in a view of its own
    state, view = replayed_state(port, ex)
    assert widget_value(state, view.panel.replay._impl.uuid) == total
    assert widget_value(state, view.panel.node._impl.uuid) in view.panel.node.options
