"""The explorer following a live run (``colonslam live``): the map grows in the browser as it is made.

The mapping side writes ``OUT/map`` after every decision and ``OUT/live.json`` as it goes
(``colonslam.live``); this module only reads them. Every half second it looks at both; a new map
is loaded (only the submaps it adds are read) and handed to ``Explorer.reload``, which every tab
redraws from. Each tab has its own *Live* folder: a tab whose replay is at the end follows the map
(the node the submap just joined blinks, then stays outlined; the camera pulls back when the map
outgrows the view); with *Follow the map* off, or its replay slider moved back, it stays where it
is while the map keeps growing. The folder says what the mapping side is doing: the last decision
(trigger, score_L, LightGlue matches, latency), the lag (video time minus the time of the
decision) and the frames it skipped. When the mapping side stops without finishing, every browser
is told so and the last saved map stays on screen.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from colonslam.errors import ColonSLAMError, one_line
from colonslam.io.model import Sequence, Submap
from colonslam.io.paths import check_regular_file
from colonslam.io.sequence import read_sequence, read_submap
from colonslam.live.folder import LiveFolder, published
from colonslam.topo.map import Decision, load_map
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.facts import describe_decision
from colonslam_explorer.layout import overview_camera

POLL_S = 0.5
BLINKS = 4
JOINED_COLOR = (0, 170, 230)


# ------------------------------------------------------------------------------- what it says

def _clock(t: float | None) -> str:
    if t is None or not math.isfinite(t):
        return "–"
    minutes, seconds = divmod(max(t, 0.0), 60.0)
    return f"{int(minutes)}:{seconds:04.1f}"


def health(status: dict | None, returncode: int | None) -> tuple[str, str | None]:
    """(state, notice) of the mapping side: the state live.json states, unless its process ended
    otherwise (a crash, a kill) or said it failed; the notice is what every browser must be told."""
    state = (status or {}).get("state", "starting")
    error = (status or {}).get("error")
    if state == "failed":
        return "failed", f"the mapping stopped: {error or 'unknown error'}"
    if returncode is None or state in ("finished", "interrupted"):
        return state, None
    if returncode < 0:
        return "failed", f"the mapping process was killed (signal {-returncode})"
    if returncode != 0:
        return "failed", f"the mapping process ended with exit code {returncode}"
    return "failed", "the mapping process ended before the end of the input"


def status_markdown(status: dict | None, state: str, notice: str | None, shown: int) -> str:
    """The Live folder's headline: where the video and the map are, or why the map stopped growing."""
    if status is None:
        return "_waiting for the mapping side to start…_"
    where = f"video {_clock(status.get('video_t'))} of {_clock(status.get('duration_s'))}"
    counts = f"{status.get('decided', 0)} submaps decided ({status.get('published', 0)} cut)"
    if notice:
        return (f"<span style='color:#d62728'>⚠ **{notice}**</span>  \nshowing the last saved map "
                f"({shown} submaps); {where}")
    head = {"finished": "**finished**: the whole input is mapped", "interrupted": "**stopped**: resume it with "
            "`--resume`", "starting": "**starting**…"}.get(state, "● **live**")
    return f"{head}  \n{where} · {counts}"


def decision_markdown(decision: Decision | None, timing: dict | None) -> str:
    """The last decision as the panel shows it: where the submap went, by which trigger, how fast."""
    if decision is None:
        return "_no decision yet_"
    where = f"new node {decision.node}" if decision.new_node else f"node {decision.node}"
    parts = [describe_decision(decision)]
    if decision.score_l is not None and "score_L" not in parts[0]:
        parts.append(f"score_L {decision.score_l:.3f}")
    if decision.lg_matches is not None and "matches" not in parts[0]:
        parts.append(f"{decision.lg_matches} LightGlue matches")
    parts.append(f"latency {decision.elapsed_ms / 1000:.1f} s")
    text = f"last: submap **{decision.submap}** → **{where}** · " + " · ".join(parts)
    if timing is not None:
        text += f"  \nlag **{timing['lag_s']:.1f} s** (video {_clock(timing['t_decided'])}, its video ended " \
                f"{_clock(timing['t_end'])})"
    return text


def lag_markdown(status: dict | None) -> str:
    lag = (status or {}).get("lag") or {}
    if not lag.get("decisions"):
        return ""
    return (f"lag (video time − decision time): median {lag['median_s']:.1f} s · p95 {lag['p95_s']:.1f} s · "
            f"max {lag['max_s']:.1f} s over {lag['decisions']} decisions")


def skipped_markdown(status: dict | None) -> str:
    frames = (status or {}).get("frames") or {}
    if not frames:
        return ""
    skipped = frames.get("skipped", {})
    text = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in sorted(skipped.items(), key=lambda kv: -kv[1]))
    late = f" ({skipped['late']} because the machine fell behind)" if skipped.get("late") else ""
    return f"frames: {frames.get('read', 0)} read, {frames.get('usable', 0)} usable; skipped: {text or 'none'}{late}"


def reframe_needed(framed: tuple[np.ndarray, float] | None, positions: np.ndarray, margin: float = 0.9) -> bool:
    """Whether nodes lie outside the part of the map the camera was last pulled back to show."""
    if not len(positions):
        return False
    if framed is None:
        return True
    center, radius = framed
    return bool(np.max(np.linalg.norm(positions - center, axis=1)) > margin * radius)


def framing(positions: np.ndarray) -> tuple[np.ndarray, float]:
    center = (positions.min(axis=0) + positions.max(axis=0)) / 2
    return center, max(float(np.linalg.norm(positions - center, axis=1).max()), 1.0) * 1.3


# --------------------------------------------------------------------------------- reading

class LiveMap:
    """The live folder's map and the submaps it uses, read incrementally (a submap is read once)."""

    def __init__(self, folder: LiveFolder):
        self.folder = folder
        self.submaps: list[Submap] = []
        self.meta: Sequence | None = None
        self.signature: tuple | None = None

    def changed(self) -> bool:
        try:
            stat = (self.folder.map / "map.json").stat()
        except OSError:
            return False
        return (stat.st_ino, stat.st_mtime_ns, stat.st_size) != self.signature

    def load(self) -> ExplorerData:
        """The map as saved now; ColonSLAMError while it is being replaced (try again)."""
        path = self.folder.map / "map.json"
        stat = path.stat()
        tmap = load_map(self.folder.map)
        needed = len(tmap.decisions)
        if len(self.submaps) < needed:
            if self.meta is None:
                self.meta = read_sequence(self.folder.sequence)
            dirs = published(self.folder)
            for i in range(len(self.submaps), needed):
                self.submaps.append(read_submap(dirs[i], i, self.meta.fps))
        m = self.meta
        sequence = Sequence(name=m.name, root=m.root, submaps=self.submaps[:needed], camera=m.camera, fps=m.fps,
                            source=m.source)
        self.signature = (stat.st_ino, stat.st_mtime_ns, stat.st_size)
        return ExplorerData(tmap=tmap, sequence=sequence)


def read_status(folder: LiveFolder) -> dict | None:
    try:
        check_regular_file(folder.status)  # read again and again while following: a FIFO must not block it
        data = json.loads(folder.status.read_text(encoding="utf-8"))
    except (OSError, ValueError, ColonSLAMError):
        return None
    return data if isinstance(data, dict) else None


# ------------------------------------------------------------------------------- following

class LiveFollower:
    """Watches a live folder and keeps an Explorer on ``server`` in step with it; every tab gets a
    *Live* folder (``LivePanel``) once the first map is there, a shared one says so until then."""

    def __init__(self, server: viser.ViserServer, folder: LiveFolder, returncode: Callable[[], int | None]
                 = lambda: None, make_explorer: Callable | None = None, poll_s: float = POLL_S):
        from colonslam_explorer.app import Explorer

        self.server, self.folder, self.returncode = server, folder, returncode
        self.make_explorer = make_explorer or (lambda data: Explorer(server, data))
        self.live = LiveMap(folder)
        self.explorer = None
        self.panels: dict[int, LivePanel] = {}
        self.status: dict | None = None
        self.state, self.notice = "starting", None
        self.texts = {"headline": status_markdown(None, "starting", None, 0), "last": "", "lag": "", "frames": ""}
        self.joined_node: int | None = None
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._blink = threading.Event()
        with server.gui.add_folder("Live", order=-100.0) as self.waiting:
            self.waiting_text = server.gui.add_markdown(self.texts["headline"])
        server.on_client_connect(self._tell_new_client)
        self._thread = threading.Thread(target=self._watch, args=(poll_s,), daemon=True, name="colonslam-live-follow")

    def start(self) -> LiveFollower:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._blink.set()

    def panel_of(self, session) -> LivePanel:
        return self.panels[id(session)]

    def poll(self) -> bool:
        """One look at the folder: True when a new map was shown."""
        with self.lock:
            self.status = read_status(self.folder) or self.status
            grew = False
            if self.live.changed():
                try:
                    data = self.live.load()
                except (ColonSLAMError, OSError, IndexError):
                    data = None  # caught mid-save: the next look finds it whole
                if data is not None:
                    self._show(data)
                    grew = True
            state, notice = health(self.status, self.returncode())
            if notice and notice != self.notice:
                self._notify(notice)
            self.state, self.notice = state, notice
            shown = 0 if self.explorer is None else len(self.explorer.decisions)
            self.texts.update(headline=status_markdown(self.status, state, notice, shown),
                              lag=lag_markdown(self.status), frames=skipped_markdown(self.status))
            if self.explorer is None:
                self.waiting_text.content = self.texts["headline"]
            for panel in list(self.panels.values()):
                panel.show_texts()
            return grew

    def _show(self, data: ExplorerData) -> None:
        decision = data.tmap.decisions[-1] if data.tmap.decisions else None
        timing = next((t for t in reversed((self.status or {}).get("decisions", []))
                       if decision is not None and t.get("submap") == decision.submap), None)
        self.texts["last"] = decision_markdown(decision, timing)
        self.joined_node = decision.node if decision is not None else None
        if self.explorer is None:
            self.explorer = self.make_explorer(data)
            self.waiting.remove()
            self.explorer.add_extension(self._attach)
        else:
            self.explorer.reload(data)
        for panel in list(self.panels.values()):
            panel.decided()
        self._blink.set()

    def _attach(self, session) -> None:
        key = id(session)
        self.panels[key] = LivePanel(self, session)
        session.on_close.append(lambda: self.panels.pop(key, None))

    def _notify(self, notice: str) -> None:
        for client in self.server.get_clients().values():
            self._tell(client, notice)

    def _tell(self, client: viser.ClientHandle, notice: str) -> None:
        client.add_notification("ColonSLAM live", one_line(notice) + " — the explorer keeps serving the last "
                                "saved map.", color="red", auto_close_seconds=None)

    def _tell_new_client(self, client: viser.ClientHandle) -> None:
        if self.notice:
            self._tell(client, self.notice)

    def _watch(self, poll_s: float) -> None:
        while not self._stop.is_set():
            try:
                self.poll()
            except Exception as exc:  # noqa: BLE001 - the explorer must keep serving the last map
                print(one_line(f"colonslam live: the explorer could not show the new map ({exc})"), flush=True)
            if self._blink.is_set() and not self._stop.is_set():
                self._blink.clear()
                self._do_blink()
            self._stop.wait(poll_s)

    def _do_blink(self) -> None:
        for k in range(2 * BLINKS):  # off, on, off, on, ...: it ends outlined
            if self._stop.wait(0.25) or self._blink.is_set():
                break
            with self.lock:
                for panel in list(self.panels.values()):
                    panel.blink(k % 2 == 1)
        with self.lock:
            for panel in list(self.panels.values()):
                panel.mark_joined()


class LivePanel:
    """One tab's *Live* folder, its "just joined" outline and its camera. The tab follows the map
    while its replay is at the end (its own ``step`` is None); *Follow the map* off freezes it there."""

    def __init__(self, follower: LiveFollower, session):
        self.f, self.session = follower, session
        self.framed: tuple[np.ndarray, float] | None = None
        gui = session.gui
        with follower.explorer.lock:
            with gui.add_folder("Live", order=-100.0):
                self.headline = gui.add_markdown("")
                self.last = gui.add_markdown("")
                self.lag = gui.add_markdown("")
                self.frames = gui.add_markdown("")
                self.follow_box = gui.add_checkbox("Follow the map", True, hint="show each new decision as it is "
                                                   "made; off: stay where you are while the map grows")
            self.joined = session.scene.add_icosphere("/live/joined", radius=1.0, subdivisions=1,
                                                      color=JOINED_COLOR, wireframe=True, visible=False)
            self.follow_box.on_update(lambda e: self.set_follow(self.follow_box.value) if e.client is not None
                                      else None)
            session.on_view.append(self._view_changed)
            self.show_texts()
            self.mark_joined()

    @property
    def following(self) -> bool:
        return self.session.cv.step is None

    def set_follow(self, on: bool) -> None:
        session = self.session
        with self.f.explorer.lock:
            if on:
                session.panel.replay.value = self.f.explorer.total_steps
                session.set_replay(self.f.explorer.total_steps)  # the end: follows from now on
            else:  # frozen at the step it shows: the map grows past it
                session.cv = dataclasses.replace(session.cv, step=session.view.k)
                self._view_changed()

    def show_texts(self) -> None:
        for name in ("headline", "last", "lag", "frames"):
            handle, text = getattr(self, name), self.f.texts[name]
            if handle.content != text:
                handle.content = text

    def decided(self) -> None:
        self.mark_joined()
        if self.following:
            self._reframe()

    def _view_changed(self) -> None:
        if self.follow_box.value != self.following:
            self.follow_box.value = self.following
        self.mark_joined()

    def mark_joined(self) -> None:
        node, s = self.f.joined_node, self.session
        if node is None or not self.following or node >= len(s.positions):
            self.joined.visible = False
            return
        look = s.graph.looks.get(node)
        self.joined.position = tuple(s.positions[node])
        self.joined.scale = (look.radius if look else 0.3) * 1.7
        self.joined.visible = True

    def blink(self, on: bool) -> None:
        if self.following and self.f.joined_node is not None:
            self.joined.visible = on

    def _reframe(self) -> None:
        s = self.session
        if s.selected is not None or not reframe_needed(self.framed, s.positions):
            return
        self.framed = framing(s.positions)
        position, look_at = overview_camera(s.positions)
        if s.client is None:
            return
        with s.client.atomic():
            s.client.camera.position, s.client.camera.look_at = position, look_at


def serve_live(server: viser.ViserServer, folder: str | Path, returncode: Callable[[], int | None] = lambda: None,
               poll_s: float = POLL_S) -> LiveFollower:
    """Follow the live run in ``folder`` on ``server`` (started: it polls in its own thread)."""
    return LiveFollower(server, LiveFolder(Path(folder)), returncode, poll_s=poll_s).start()
