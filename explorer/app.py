"""The explorer: given a viser server and a loaded map, serve it, one view per browser tab.

What is shared lives here: the map (decisions, corrections), the labels (possibly being
annotated), the registration, the layout and the image caches. What a tab looks at (selection,
filter, replay position, layers, camera) is that tab's ``client.ClientSession``, built when it
connects on its client-scoped GUI and scene, so no tab ever changes another's view. When the
shared map changes (a label, a correction), every session redraws from it.

viser runs synchronous callbacks concurrently in a thread pool, so every callback takes one
re-entrant lock before it reads or changes shared or per-tab state and the scenes.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import viser

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.register.model import NodeRegistration
from colonslam.topo.corrections import Correction
from colonslam.topo.map import replay
from colonslam_explorer import state
from colonslam_explorer.client import ClientSession
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.frames import registration_for
from colonslam_explorer.layout import AnchoredLayout, chain_positions, node_layout, overview_camera
from colonslam_explorer.panels import configure
from colonslam_explorer.thumbs import ThumbnailCache

Extension = Callable[[ClientSession], None]
AMBIENT = 0.5


class Explorer:
    def __init__(self, server: viser.ViserServer, data: ExplorerData, thumbs: ThumbnailCache | None = None,
                 labelled: set[int] | None = None):
        self.server, self.data = server, data
        self.thumbs = thumbs or ThumbnailCache()
        self.cards = ThumbnailCache(capacity=64, width=480)  # one large image per submap without poses
        self.lock = threading.RLock()
        self.decisions = list(data.tmap.decisions)
        self.corrections: list[Correction] = list(data.tmap.corrections)
        base = replay(self.decisions)  # the algorithm's map: node positions stay where its nodes were
        self.base_positions = node_layout(len(base.nodes), base.edges)
        self.layout = AnchoredLayout.of(base.nodes, self.base_positions)
        self.order = [d.submap for d in self.decisions]
        self.chain_positions = chain_positions(len(self.order), self.base_positions)
        self.labels: CovisibilityLabels | None = data.labels
        self.labelled = labelled  # annotation in progress: P/R over these submaps only
        self.registrations: dict[int, NodeRegistration] = data.registrations
        self.sessions: dict[object, ClientSession] = {}
        self._extensions: list[Extension] = []
        self._replays: dict[tuple[int, int], state.ReplayView] = {}
        with self.lock:
            camera_position, look_at = overview_camera(self.base_positions)
            server.initial_camera.position = camera_position
            server.initial_camera.look_at = look_at
            server.initial_camera.up = (0.0, 0.0, 1.0)
            configure(server.gui, f"ColonSLAM · {data.sequence.name}")
            # viser's default environment map washes colours out (the legend's orange rendered pale
            # yellow): plain lights keep each sphere the colour the legend shows
            server.scene.configure_environment_map(hdri=None)
            server.scene.add_light_ambient("/lights/ambient", intensity=AMBIENT)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    # ------------------------------------------------------------------------- the tabs
    def _connect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            if client.client_id in self.sessions:
                return
            session = ClientSession(self, client.gui, client.scene, client)
            self.sessions[client.client_id] = session
            for extension in self._extensions:
                extension(session)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            session = self.sessions.pop(client.client_id, None)
            if session is not None:
                session.close()

    def attach(self, gui: viser.GuiApi | None = None, scene: viser.SceneApi | None = None) -> ClientSession:
        """A session drawn on the server's own GUI and scene (every tab sees it): for tests and
        scripts that drive the explorer without a browser."""
        with self.lock:
            session = ClientSession(self, gui or self.server.gui, scene or self.server.scene, None)
            self.sessions[("local", id(session))] = session
            for extension in self._extensions:
                extension(session)
            return session

    def session_of(self, client: viser.ClientHandle | int) -> ClientSession | None:
        key = client if isinstance(client, int) else client.client_id
        return self.sessions.get(key)

    def add_extension(self, extension: Extension) -> None:
        """``extension(session)`` adds its panel to every tab, those open now and those to come."""
        with self.lock:
            self._extensions.append(extension)
            for session in list(self.sessions.values()):
                extension(session)

    def notify(self, title: str, body: str, color: str | None = None) -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=6.0, color=color)

    # -------------------------------------------------------------------- the shared map
    @property
    def total_steps(self) -> int:
        return len(self.decisions) + len(self.corrections)

    def replay_at(self, k: int | None) -> state.ReplayView:
        """The map after ``k`` steps (None: all), computed once per step and shared by the tabs."""
        k = self.total_steps if k is None else state.clamp_step(k, self.total_steps)
        key = (k, len(self.corrections))
        if key not in self._replays:
            self._replays[key] = state.replay_view(self.decisions, k, self.corrections)
        return self._replays[key]

    def evaluate(self, nodes: list[list[int]]) -> tuple[Evaluation | None, Evaluation | None]:
        """(what the panel colours by, and during annotation what ``colonslam evaluate`` says of the
        labels file as it is); both through ``evaluate_nodes``, the evaluation's own rule."""
        shown = state.evaluate_view(nodes, self.labels, self.labelled)
        on_file = None
        if self.labels is not None and self.labelled is not None:
            on_file = evaluate_nodes([m for m in nodes if m], self.labels)
        return shown, on_file

    def registration_for(self, members: list[int]) -> tuple[NodeRegistration | None, str]:
        return registration_for(self.registrations, members, self.data.registration_note)

    def set_labels(self, labels: CovisibilityLabels | None, labelled: set[int] | None = None) -> None:
        """New ground truth (an annotation changed it): every tab recolours."""
        with self.lock:
            self.labels, self.labelled = labels, labelled
            for session in list(self.sessions.values()):
                session.refresh()

    def set_corrections(self, corrections: list[Correction], follow_submap: int | None = None,
                        by: ClientSession | None = None) -> None:
        """A correction was made or undone: every tab at the end of its replay shows the new map; the
        tab that made it follows the moved submap with its selection and camera."""
        with self.lock:
            self.corrections = list(corrections)
            self._replays.clear()
            for session in list(self.sessions.values()):
                mine = session is by
                session.corrections_changed(follow_submap if mine else None, move_camera=mine)
