"""The explorer: given a viser server and a loaded map, serve it, one view per browser tab.

What is shared lives in ``shared.SharedMap``: the map (decisions, corrections), the labels
(possibly being annotated), the registration, the layout and the image caches. What a tab looks
at (selection, filter, replay position, layers, camera) is that tab's ``client.ClientSession``,
built when it connects on its client-scoped GUI and scene, so no tab ever changes another's
view. When the shared map changes (a label, a correction), every session redraws from it.

viser runs synchronous callbacks concurrently in a thread pool, so every callback takes one
re-entrant lock before it reads or changes shared or per-tab state and the scenes.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from colonslam.io.model import CovisibilityLabels
from colonslam.topo.corrections import Correction
from colonslam_explorer.client import ClientSession
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.layout import overview_camera
from colonslam_explorer.panels import configure
from colonslam_explorer.shared import SharedMap
from colonslam_explorer.thumbs import ThumbnailCache

Extension = Callable[[ClientSession], None]
AMBIENT = 0.5


class Explorer(SharedMap):
    def __init__(self, server: viser.ViserServer, data: ExplorerData, thumbs: ThumbnailCache | None = None,
                 labelled: set[int] | None = None):
        super().__init__(data, thumbs, labelled)
        self.server = server
        self.sessions: dict[object, ClientSession] = {}
        self._extensions: list[Extension] = []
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
    def set_labels(self, labels: CovisibilityLabels | None, labelled: set[int] | None = None) -> None:
        """New ground truth (an annotation changed it): every tab recolours."""
        with self.lock:
            self._labels_changed(labels, labelled)
            for session in list(self.sessions.values()):
                session.refresh()

    def set_corrections(self, corrections: list[Correction], follow_submap: int | None = None,
                        by: ClientSession | None = None) -> None:
        """A correction was made or undone: every tab at the end of its replay shows the new map; the
        tab that made it follows the moved submap with its selection and camera."""
        with self.lock:
            self._set_corrections(corrections)
            for session in list(self.sessions.values()):
                mine = session is by
                session.corrections_changed(follow_submap if mine else None, move_camera=mine)

    # --------------------------------------------- live: a grown map swapped in (colonslam live)
    def reload(self, data: ExplorerData) -> None:
        """The same map with more decisions (``colonslam live``): the shared map takes it and every
        tab redraws; a tab at the end of its replay shows the new end, the others stay at their step."""
        with self.lock:
            self._take(data)
            for session in list(self.sessions.values()):
                session.map_grew()
