"""Every message a browser sends is checked before viser acts on it; a bad one is dropped.

viser applies a GUI update (any property, any value, cast with the widget's type) and broadcasts
it to every other client before the explorer's callback runs, so a check in the callback would
come too late: one message with a slider at 1e300 would reach every client. viser also obeys
requests the explorer never offers (a share tunnel that would publish the page on the internet,
file uploads). So the gate lets through only the messages a browser needs, and of GUI updates
only a ``value`` that the widget itself could have produced: a finite number on the slider's
range and step, an offered option, a boolean, a press of an enabled button.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import viser
from viser import _messages

# Everything else a client may send is dropped: ShareUrlRequest (opens a public tunnel),
# FileTransfer*, CommandTrigger, forms, drags and button holds, none of which the explorer uses.
SERVER_MESSAGES = ("GuiUpdateMessage", "SceneNodeClickMessage", "ScenePointerMessage")
CLIENT_MESSAGES = ("ViewerCameraMessage", "GetRenderResponseMessage", "LocalStorageGetItemResponseMessage")
MAX_TEXT = 2000
MAX_IMAGE_SIDE = 100_000


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def check_value(kind: str, props: dict[str, Any], current: Any, proposed: Any) -> tuple[bool, Any]:
    """(accepted, value as the widget stores it) for a value a browser proposes for a widget."""
    if props.get("disabled") or props.get("visible") is False:
        return False, None
    if kind == "button":
        return proposed is True, True
    if kind == "checkbox":
        return isinstance(proposed, bool), proposed
    if kind in ("dropdown", "button_group"):
        return isinstance(proposed, str) and proposed in tuple(props.get("options", ())), proposed
    if kind == "text":
        return isinstance(proposed, str) and len(proposed) <= MAX_TEXT, proposed
    if kind in ("slider", "number"):
        number = _number(proposed)
        low, high = _number(props.get("min")), _number(props.get("max"))
        if number is None or (low is not None and number < low) or (high is not None and number > high):
            return False, None
        step = _number(props.get("step"))
        if step and low is not None and abs((number - low) / step - round((number - low) / step)) > 1e-6:
            return False, None
        return True, int(round(number)) if isinstance(current, int) else number
    return False, None


KIND_OF_HANDLE = {
    "GuiButtonHandle": "button", "GuiCheckboxHandle": "checkbox", "GuiDropdownHandle": "dropdown",
    "GuiButtonGroupHandle": "button_group", "GuiTextHandle": "text", "GuiSliderHandle": "slider",
    "GuiNumberHandle": "number",
}


def _props(handle: Any) -> dict[str, Any]:
    props = handle._impl.props
    return {name: getattr(props, name) for name in ("disabled", "visible", "min", "max", "step", "options")
            if hasattr(props, name)}


def check_gui_update(gui: viser.GuiApi, message: _messages.GuiUpdateMessage) -> bool:
    """Accept only ``{"value": v}`` for an input that exists, with a value it could hold."""
    if not isinstance(message.uuid, str) or not isinstance(message.updates, dict):
        return False
    if set(message.updates) != {"value"}:
        return False
    handle = gui._gui_input_handle_from_uuid.get(message.uuid)
    if handle is None or handle._impl.removed:
        return True  # viser ignores it
    kind = KIND_OF_HANDLE.get(type(handle).__name__)
    if kind is None:
        return False
    accepted, value = check_value(kind, _props(handle), handle._impl.value, message.updates["value"])
    if accepted:
        message.updates["value"] = value
    return accepted


def _vector(value: Any, size: int) -> bool:
    return isinstance(value, (list, tuple)) and len(value) == size and all(_number(v) is not None for v in value)


def check_camera(message: _messages.ViewerCameraMessage) -> bool:
    """A camera a browser could report: finite, unit-free sizes, a field of view in (0, 180)."""
    m = message
    if not (_vector(m.wxyz, 4) and _vector(m.position, 3) and _vector(m.look_at, 3) and _vector(m.up_direction, 3)):
        return False
    fov, near, far = _number(m.fov), _number(m.near), _number(m.far)
    if fov is None or not 0 < fov < math.pi or near is None or far is None:
        return False
    sizes = (m.image_height, m.image_width)
    return all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_IMAGE_SIDE for s in sizes)


def check_click(message: _messages.SceneNodeClickMessage) -> bool:
    return isinstance(message.name, str) and isinstance(message.owner, str) and (
        message.instance_index is None or isinstance(message.instance_index, int))


def _gated(dispatch: Callable, allowed: tuple[str, ...], check: Callable[[Any], bool]) -> Callable:
    async def gated(client_id, message) -> None:
        if type(message).__name__ not in allowed:
            return
        try:
            ok = check(message)
        except Exception:  # a malformed message is dropped, never raised into viser
            ok = False
        if ok:
            await dispatch(client_id, message)
    return gated


def install(server: viser.ViserServer) -> None:
    """Route every incoming message of ``server`` (and of each client that connects) through the checks.

    viser hands each message both to the server's handlers (the widgets and scene every tab shares)
    and to its connection's (the tab's own, client-scoped ones). Each path checks a GUI update
    against the widgets of its own scope, so a tab's own widgets get the same checks as shared ones,
    and a message naming another tab's widget finds nothing to change.
    """
    websock = server._websock_server

    def check_server_message(message) -> bool:
        if isinstance(message, _messages.GuiUpdateMessage):
            return check_gui_update(server.gui, message)
        if isinstance(message, _messages.SceneNodeClickMessage):
            return check_click(message)
        return True

    websock._handle_incoming_message = _gated(websock._handle_incoming_message, SERVER_MESSAGES,
                                              check_server_message)

    def on_connect(connection) -> None:
        client_id = connection.client_id

        def check_client_message(message) -> bool:
            if isinstance(message, _messages.ViewerCameraMessage):
                return check_camera(message)
            if isinstance(message, _messages.GuiUpdateMessage):
                client = server.get_clients().get(client_id)
                return client is not None and check_gui_update(client.gui, message)
            if isinstance(message, _messages.SceneNodeClickMessage):
                return check_click(message)
            return True

        connection._handle_incoming_message = _gated(connection._handle_incoming_message,
                                                     CLIENT_MESSAGES + SERVER_MESSAGES, check_client_message)

    # registered after viser's own: it runs before the connection's first message is read
    websock.on_client_connect(on_connect)
