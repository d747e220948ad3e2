"""The explorer: given a viser server and a loaded map, serve it.

viser runs synchronous callbacks concurrently in a thread pool, so every callback takes one
re-entrant lock before it reads or changes the shared state (selection, replay step, filter)
and the scene. Callbacks stay thin: each is one call to a method tests can call directly.
"""

from __future__ import annotations

import threading

import viser

from colonslam_explorer import state
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.export import COLOR_MODES, export_filename, node_ply_bytes
from colonslam_explorer.layout import chain_positions, detail_camera, node_layout, overview_camera, placements
from colonslam_explorer.panels import NEXT, Panel, build_panel, clear_gallery, set_gallery
from colonslam_explorer.scene import (POINT_COLOR_MODES, ChainScene, DetailLayers, GraphScene, NodeDetail, NodeLook,
                            SubmapView)
from colonslam_explorer.thumbs import ThumbnailCache, contact_sheet, sample_keyframes

GALLERY_PER_SUBMAP = 6


class Explorer:
    def __init__(self, server: viser.ViserServer, data: ExplorerData, thumbs: ThumbnailCache | None = None):
        self.server, self.data = server, data
        self.thumbs = thumbs or ThumbnailCache()
        self._lock = threading.RLock()
        tmap, sequence = data.tmap, data.sequence
        self.decisions = list(tmap.decisions)
        self.node_of = {s: n for n, members in enumerate(tmap.nodes) for s in members}
        self.positions = node_layout(len(tmap.nodes), tmap.edges)
        order = [d.submap for d in self.decisions]
        self.chain_positions = chain_positions(len(order), self.positions)

        self.selected: int | None = None
        self.only_false = False
        self.view = state.replay_view(self.decisions)
        self.detail: NodeDetail | None = None
        self.layers = DetailLayers()
        self._options: dict[str, int] = {}

        with self._lock:
            camera_position, look_at = overview_camera(self.positions)
            server.initial_camera.position = camera_position
            server.initial_camera.look_at = look_at
            server.initial_camera.up = (0.0, 0.0, 1.0)
            self.panel: Panel = build_panel(server.gui, f"ColonSLAM · {sequence.name}", len(self.decisions),
                                            data.labels is not None, state.legend_html(data.labels is not None))
            self.graph = GraphScene(server.scene, self.positions, self._looks(), self._edges(), self._on_sphere_click)
            self.chain = ChainScene(server.scene, self.chain_positions, order, self.node_of)
            self._wire()
            self._apply_view()

    # ------------------------------------------------------------------- callbacks (thin)
    def _wire(self) -> None:
        p = self.panel

        def from_browser(handler):
            # server-side assignments fire on_update too (client None): those are our own echoes
            return lambda event: handler(event) if event.client is not None else None

        p.node.on_update(from_browser(lambda e: self._picker_changed(e.client)))
        p.only_false.on_update(from_browser(lambda e: self.set_only_false(e.target.value)))
        p.step.on_click(lambda e: self.step(+1 if e.target.value == NEXT else -1, e.client))
        p.export.on_click(lambda e: self.export(e.client))
        p.replay.on_update(from_browser(lambda e: self._slider_changed()))
        p.show_edges.on_update(lambda e: self.show_edges(e.target.value))
        p.show_labels.on_update(lambda e: self.show_labels(e.target.value))
        p.show_chain.on_update(lambda e: self.show_chain(e.target.value))
        p.show_frustums.on_update(lambda e: self.set_layer("frustums", e.target.value))
        p.show_points.on_update(lambda e: self.set_layer("points", e.target.value))
        p.point_colors.on_update(lambda e: self.set_point_colors(e.target.value))

    def _on_sphere_click(self, node: int, client: viser.ClientHandle | None) -> None:
        self.select(node, client)

    # Callbacks of one widget can run out of order in the thread pool (a dragged slider sends
    # many values): acting on the widget's value read under the lock, not on the event's, makes
    # the last value win.
    def _picker_changed(self, client: viser.ClientHandle | None) -> None:
        with self._lock:
            self.select_option(self.panel.node.value, client)

    def _slider_changed(self) -> None:
        with self._lock:
            k = state.clamp_step(self.panel.replay.value, len(self.decisions))
            if self.panel.replay.value != k:  # never keep (nor pass on to others) a value it cannot show
                self.panel.replay.value = k
            self.set_replay(k)

    # ------------------------------------------------------------------------- selection
    def select_option(self, option: str, client: viser.ClientHandle | None = None) -> None:
        with self._lock:
            if option == state.NO_SELECTION:
                self.select(None, client)
                return
            node = state.node_from_option(option, self._options)
            if node is not None:
                self.select(node, client)

    def select(self, node: int | None, client: viser.ClientHandle | None = None) -> None:
        with self._lock:
            change = state.resolve_selection(node, self.selected, len(self.view.nodes))
            if not change.changed:
                return
            self.selected = change.current
            self._clear_detail()
            if self.selected is not None:
                self._draw_detail(self.selected)
                self._move_camera(self.selected, client)
            else:
                self.graph.dim_except(None)
            self._sync_picker()

    def _clear_detail(self) -> None:
        if self.detail is not None:
            self.detail.remove()
            self.detail = None
        clear_gallery(self.panel)
        self.graph.mark(self.graph.selected_marker, None)
        self.chain.link([], None)
        self.panel.facts.content = "_select a node: click a sphere or use the list above_"
        self.panel.gallery_note.content = ""
        self.panel.export.disabled = True

    def _members(self, node: int) -> list[int]:
        return self.view.nodes[node]

    def _draw_detail(self, node: int) -> None:
        members, outcome, sequence = self._members(node), self.data.outcome, self.data.sequence
        submaps = [sequence[s] for s in members]
        geometry = [(s.points if s.has_points else None, [kf.pose for kf in s.keyframes] if s.has_poses else [])
                    for s in submaps]
        views = [SubmapView(s, state.submap_status(outcome, s.id), p)
                 for s, p in zip(submaps, placements(geometry, self.positions[node]))]
        self.detail = NodeDetail(self.server.scene, views, sequence.camera, self.thumbs, self.layers,
                                 anchor=self.positions[node])
        self.detail.draw()
        self.graph.mark(self.graph.selected_marker, node)
        self.graph.dim_except(node)
        self.chain.link(members, self.positions[node])
        facts = state.node_facts(members, self.data.decision_of, sequence, outcome)
        self.panel.facts.content = state.facts_markdown(node, facts, state.node_status(members, outcome))
        sheets = []
        for f, view in zip(facts, views):
            color = state.STATUS_COLORS[view.status] if view.status != state.UNLABELLED else state.palette_color(f.submap)
            thumbs = [self.thumbs.get(kf) for kf in sample_keyframes(view.submap, GALLERY_PER_SUBMAP)]
            result = state.OUTCOME_TEXT.get(f.outcome or "", "unlabelled")
            sheets.append((f"submap {f.submap} · frames {f.frames[0]}–{f.frames[1]} · {result}",
                           contact_sheet(thumbs, color)))
        set_gallery(self.server.gui, self.panel, sheets)
        no_points = not any(s.has_points for s in submaps)
        self.panel.gallery_note.content = ("_no 3D points or poses in these submaps: images only_"
                                           if no_points and not any(s.has_poses for s in submaps) else "")
        self.panel.export.disabled = no_points

    def _move_camera(self, node: int, client: viser.ClientHandle | None) -> None:
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            camera = c.camera
            fov, aspect = state.usable_view(camera.fov, camera.aspect if camera.update_timestamp > 0 else None)
            position, look_at = detail_camera(self.positions[node], len(self._members(node)), fov, aspect)
            with c.atomic():
                camera.up_direction = (0.0, 0.0, 1.0)
                camera.position = position
                camera.look_at = look_at

    # ------------------------------------------------------------------ replay and filter
    def set_replay(self, k: int) -> None:
        with self._lock:
            previous = None if self.selected is None else list(self._members(self.selected))
            self.view = state.replay_view(self.decisions, state.clamp_step(k, len(self.decisions)))
            if self.selected is not None and self.selected >= len(self.view.nodes):
                self.selected = None  # the node does not exist yet at this step: drop it first
                self._clear_detail()
                self.graph.dim_except(None)
                previous = None
            self._apply_view()
            if self.selected is not None and self._members(self.selected) != previous:
                self._clear_detail()  # the node grew or shrank: redraw it
                self._draw_detail(self.selected)

    def set_only_false(self, only_false: bool) -> None:
        with self._lock:
            self.only_false = bool(only_false)
            self._apply_view()

    def step(self, direction: int, client: viser.ClientHandle | None = None) -> None:
        with self._lock:
            candidates = state.nodes_with_false_localizations(self.view.nodes, self.data.outcome)
            target = state.step_through(candidates, self.selected, direction)
            if target is not None:
                self.select(target, client)

    def _shown(self) -> list[int]:
        return state.visible_nodes(self.view, self.data.outcome, self.only_false)

    def _looks(self) -> dict[int, NodeLook]:
        outcome, shown = self.data.outcome, set(self._shown())
        looks = {}
        for node in range(len(self.positions)):
            exists = node < len(self.view.nodes)
            members = self.view.nodes[node] if exists else []
            looks[node] = NodeLook(visible=exists and node in shown, radius=round(state.node_radius(len(members)), 4),
                                   color=state.STATUS_COLORS[state.node_status(members, outcome)], text=str(node))
        return looks

    def _edges(self) -> list[tuple[int, int]]:
        return state.visible_edges(self.view, self._shown())

    def _apply_view(self) -> None:
        outcome = self.data.outcome
        self.graph.apply(self._looks(), self._edges())
        self.graph.mark(self.graph.position_marker, self.view.position)
        self.graph.mark(self.graph.selected_marker, self.selected)
        self.chain.set_k(self.view.k)
        facts = state.map_facts(self.view, self.data.evaluation, len(self.decisions))
        self.panel.map_facts.content = state.map_facts_markdown(facts)
        self.panel.replay_caption.content = state.replay_caption(self.view)
        candidates = state.nodes_with_false_localizations(self.view.nodes, outcome)
        self.panel.filter_status.content = (f"{len(candidates)} node{'s' if len(candidates) != 1 else ''} "
                                            f"with false localizations" if self.data.labels is not None else
                                            "_no labels: correctness unknown_")
        self._sync_picker()

    def _sync_picker(self) -> None:
        """Dropdown options follow replay and filter; its value follows the selection."""
        shown = self._shown()
        if self.selected is not None and self.selected not in shown:
            shown = sorted(set(shown) | {self.selected})
        options = {state.option_label(n, self.view.nodes[n], state.node_status(self.view.nodes[n],
                                                                               self.data.outcome)): n
                   for n in shown}
        self._options = options
        labels = [state.NO_SELECTION, *options]
        value = next((label for label, n in options.items() if n == self.selected), state.NO_SELECTION)
        picker = self.panel.node
        if tuple(labels) != tuple(picker.options):
            picker.options = labels
        if picker.value != value:
            picker.value = value

    # ----------------------------------------------------------------------------- layers
    def show_edges(self, visible: bool) -> None:
        with self._lock:
            self.graph.show_edges(bool(visible))

    def show_labels(self, visible: bool) -> None:
        with self._lock:
            self.graph.show_labels(bool(visible))

    def show_chain(self, visible: bool) -> None:
        with self._lock:
            self.chain.show(bool(visible))

    def set_layer(self, layer: str, on: bool) -> None:
        with self._lock:
            setattr(self.layers, layer, bool(on))
            if self.detail is not None:
                self.detail.set_layer(layer, bool(on))

    def set_point_colors(self, mode: str) -> None:
        with self._lock:
            if mode not in POINT_COLOR_MODES:
                return
            self.layers.point_colors = mode
            if self.detail is not None:
                self.detail.recolor(mode)

    # ----------------------------------------------------------------------------- export
    def export_bytes(self) -> tuple[str, bytes, int] | None:
        """(file name, PLY bytes, point count) for the selected node; None when none is selected."""
        with self._lock:
            if self.selected is None:
                return None
            node, members = self.selected, list(self._members(self.selected))
            colors = self.panel.export_colors.value
        colors = colors if colors in COLOR_MODES else COLOR_MODES[0]
        count = sum(len(self.data.sequence[s].points) for s in members if self.data.sequence[s].has_points)
        return export_filename(node), node_ply_bytes(self.data.sequence, members, colors), count

    def export(self, client: viser.ClientHandle | None) -> None:
        result = self.export_bytes()
        if client is None or result is None:
            return
        name, data, count = result
        if count == 0:
            client.add_notification("Nothing to export", "this node's submaps have no 3D points",
                                    auto_close_seconds=5.0, color="yellow")
            return
        client.send_file_download(name, data, save_immediately=True)
