"""The explorer: given a viser server and a loaded map, serve it.

viser runs synchronous callbacks concurrently in a thread pool, so every callback takes one
re-entrant lock before it reads or changes the shared state (selection, replay step, filter,
labels, corrections) and the scene. Callbacks stay thin: each is one call to a method tests can
call directly. What the map looks like is always ``state.replay_view`` of the decisions and the
corrections at the slider's step; labels (possibly being annotated) colour it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import viser

from colonslam.io.model import CovisibilityLabels
from colonslam.topo.corrections import Correction
from colonslam.topo.map import replay
from colonslam_explorer import state
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.export import COLOR_MODES, export_filename, node_ply_bytes
from colonslam_explorer.layout import (
    AnchoredLayout,
    chain_positions,
    detail_camera,
    node_layout,
    overview_camera,
    placements,
)
from colonslam_explorer.panels import NEXT, Panel, build_panel, clear_gallery, set_gallery
from colonslam_explorer.scene import (
    POINT_COLOR_MODES,
    ChainScene,
    DetailLayers,
    GraphScene,
    NodeDetail,
    NodeLook,
    SubmapView,
    node_looks,
)
from colonslam_explorer.thumbs import ThumbnailCache, contact_sheet, sample_keyframes

GALLERY_PER_SUBMAP = 6
Sheets = list[tuple[str, np.ndarray]]


class Explorer:
    def __init__(self, server: viser.ViserServer, data: ExplorerData, thumbs: ThumbnailCache | None = None,
                 labelled: set[int] | None = None):
        self.server, self.data = server, data
        self.thumbs = thumbs or ThumbnailCache()
        self.cards = ThumbnailCache(capacity=64, width=480)  # one large image per submap without poses
        self._lock = threading.RLock()
        tmap, sequence = data.tmap, data.sequence
        self.decisions = list(tmap.decisions)
        self.corrections: list[Correction] = list(tmap.corrections)
        base = replay(self.decisions)  # the algorithm's map: node positions stay where its nodes were
        base_positions = node_layout(len(base.nodes), base.edges)
        self.layout = AnchoredLayout.of(base.nodes, base_positions)
        order = [d.submap for d in self.decisions]
        self.chain_positions = chain_positions(len(order), base_positions)

        self.labels: CovisibilityLabels | None = data.labels
        self.labelled = labelled  # annotation in progress: P/R over these submaps only
        self.selected: int | None = None
        self.only_false = False
        self.view = state.replay_view(self.decisions, None, self.corrections)
        self.positions = self.layout.positions(self.view.nodes)
        self._spheres = len(self.positions)  # spheres drawn so far (corrections can add nodes)
        self.evaluation = state.evaluate_view(self.view.nodes, self.labels, self.labelled)
        self.detail: NodeDetail | None = None
        self.layers = DetailLayers()
        self._options: dict[str, int] = {}
        # extensions (annotation, corrections, a second exploration) hook in here
        self.on_select: list[Callable[[int | None], None]] = []
        self.on_submap_click: list[Callable[[int, viser.ClientHandle | None], None]] = []
        self.on_view: list[Callable[[], None]] = []
        self.extra_sheets: list[Callable[[int], Sheets]] = []

        with self._lock:
            camera_position, look_at = overview_camera(base_positions)
            server.initial_camera.position = camera_position
            server.initial_camera.look_at = look_at
            server.initial_camera.up = (0.0, 0.0, 1.0)
            has_labels = self.labels is not None
            self.panel: Panel = build_panel(server.gui, f"ColonSLAM · {sequence.name}", self.total_steps,
                                            has_labels, state.legend_html(has_labels), len(self.corrections))
            self.graph = GraphScene(server.scene, self.positions, self._looks(), self._edges(), self._on_sphere_click)
            self.chain = ChainScene(server.scene, self.chain_positions, order, self.nodes_by_submap())
            self._wire()
            self._apply_view()

    @property
    def total_steps(self) -> int:
        return len(self.decisions) + len(self.corrections)

    @property
    def outcome(self) -> dict[int, str] | None:
        return None if self.evaluation is None else self.evaluation.outcome

    def nodes_by_submap(self) -> dict[int, int]:
        return {s: n for n, members in enumerate(self.view.nodes) for s in members}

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

    def _on_submap_click(self, submap: int, client: viser.ClientHandle | None) -> None:
        for callback in self.on_submap_click:
            callback(submap, client)

    # Callbacks of one widget can run out of order in the thread pool (a dragged slider sends
    # many values): acting on the widget's value read under the lock, not on the event's, makes
    # the last value win.
    def _picker_changed(self, client: viser.ClientHandle | None) -> None:
        with self._lock:
            self.select_option(self.panel.node.value, client)

    def _slider_changed(self) -> None:
        with self._lock:
            k = state.clamp_step(self.panel.replay.value, self.total_steps)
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

    def select(self, node: int | None, client: viser.ClientHandle | None = None, move_camera: bool = True) -> None:
        with self._lock:
            change = state.resolve_selection(node, self.selected, len(self.view.nodes))
            if not change.changed:
                return
            self.selected = change.current
            self._clear_detail()
            if self.selected is not None:
                self._draw_detail(self.selected)
                if move_camera:
                    self._move_camera(self.selected, client)
            else:
                self.graph.dim_except(None)
            self._sync_picker()
            for callback in self.on_select:
                callback(self.selected)

    def node_of_submap(self, submap: int) -> int | None:
        return next((n for n, members in enumerate(self.view.nodes) if submap in members), None)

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

    def status_of(self, submap: int) -> str:
        return state.submap_status(self.outcome, submap)

    def _draw_detail(self, node: int) -> None:
        members, outcome, sequence = self._members(node), self.outcome, self.data.sequence
        submaps = [sequence[s] for s in members]
        geometry = [(s.points if s.has_points else None, [kf.pose for kf in s.keyframes] if s.has_poses else [])
                    for s in submaps]
        views = [SubmapView(s, self.status_of(s.id), p)
                 for s, p in zip(submaps, placements(geometry, self.positions[node]))]
        self.detail = NodeDetail(self.server.scene, views, sequence.camera, self.thumbs, self.layers,
                                 anchor=self.positions[node], on_submap_click=self._on_submap_click,
                                 cards=self.cards)
        self.detail.draw()
        self.graph.mark(self.graph.selected_marker, node)
        self.graph.dim_except(node)
        self.chain.link(members, self.positions[node])
        facts = state.node_facts(members, self.data.decision_of, sequence, outcome, self.corrections)
        self.panel.facts.content = state.facts_markdown(node, facts, state.node_status(members, outcome))
        sheets = []
        for f, _view in zip(facts, views):
            result = state.OUTCOME_TEXT.get(f.outcome or "", "unlabelled")
            sheets.append((f"submap {f.submap} · frames {f.frames[0]}–{f.frames[1]} · {result}",
                           self.submap_sheet(f.submap)))
        for extra in self.extra_sheets:
            sheets += extra(node)
        set_gallery(self.server.gui, self.panel, sheets)
        no_points = not any(s.has_points for s in submaps)
        self.panel.gallery_note.content = ("_no 3D points or poses in these submaps: images only_"
                                           if no_points and not any(s.has_poses for s in submaps) else "")
        self.panel.export.disabled = no_points

    def submap_sheet(self, submap: int, count: int = GALLERY_PER_SUBMAP) -> np.ndarray:
        """A strip of the submap's keyframes over a bar in its status colour."""
        status = self.status_of(submap)
        color = state.STATUS_COLORS[status] if status != state.UNLABELLED else state.palette_color(submap)
        s = self.data.sequence[submap]
        return contact_sheet([self.thumbs.get(kf) for kf in sample_keyframes(s, count)], color)

    def redraw_detail(self) -> None:
        with self._lock:
            if self.selected is not None:
                self._clear_detail()
                self._draw_detail(self.selected)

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

    # ------------------------------------------------------ replay, labels, corrections
    def set_replay(self, k: int) -> None:
        with self._lock:
            self._show_step(k, keep_submap=None)

    def _show_step(self, k: int, keep_submap: int | None) -> None:
        """Go to step ``k``; the selection follows ``keep_submap`` (or the selected node's first
        submap) across renumbering, and is dropped when that node does not exist at this step."""
        anchor = keep_submap
        if anchor is None and self.selected is not None:
            anchor = self._members(self.selected)[0]
        previous = None if self.selected is None else list(self._members(self.selected))
        self.view = state.replay_view(self.decisions, state.clamp_step(k, self.total_steps), self.corrections)
        self.positions = self.layout.positions(self.view.nodes)
        self.evaluation = state.evaluate_view(self.view.nodes, self.labels, self.labelled)
        target = None if anchor is None else self.node_of_submap(anchor)
        if self.selected is not None and target is None:
            self.selected = None  # the node does not exist yet at this step: drop it first
            self._clear_detail()
            self.graph.dim_except(None)
            for callback in self.on_select:
                callback(None)
        elif target is not None:
            self.selected = target
        self._apply_view()
        if self.selected is not None and (self._members(self.selected) != previous or keep_submap is not None):
            self._clear_detail()  # the node grew, shrank or moved: redraw it
            self._draw_detail(self.selected)

    def set_labels(self, labels: CovisibilityLabels | None, labelled: set[int] | None = None) -> None:
        """New ground truth (an annotation changed it): recolour the graph, P/R and the detail."""
        with self._lock:
            self.labels, self.labelled = labels, labelled
            self.evaluation = state.evaluate_view(self.view.nodes, self.labels, self.labelled)
            self._apply_view()
            self.redraw_detail()

    def set_corrections(self, corrections: list[Correction], follow_submap: int | None = None) -> None:
        """A correction was made or undone: show the map with all of them, the slider at the end."""
        with self._lock:
            self.corrections = list(corrections)
            self.panel.replay.max = self.total_steps
            self.panel.replay.value = self.total_steps
            self.panel.replay.label = "After step" if self.corrections else "After submaps"
            self._show_step(self.total_steps, keep_submap=follow_submap)
            if self.selected is not None:
                self._move_camera(self.selected, None)  # the node may have moved: follow it

    # --------------------------------------------- live: a grown map swapped in (colonslam live)
    def reload(self, data: ExplorerData, follow: bool = True) -> None:
        """Show ``data``, the same map with more decisions: layout and chain follow the new map (as
        ``explore`` would lay it out), the selection stays, the replay slider extends; with
        ``follow`` the view moves to the last decision, else it stays at its step."""
        with self._lock:
            self.data, self.labels = data, data.labels
            self.decisions, self.corrections = list(data.tmap.decisions), list(data.tmap.corrections)
            base = replay(self.decisions)
            base_positions = node_layout(len(base.nodes), base.edges)
            self.layout = AnchoredLayout.of(base.nodes, base_positions)
            order = [d.submap for d in self.decisions]
            self.chain_positions = chain_positions(len(order), base_positions)
            visible = self.chain.visible
            self.chain.link([], None)
            for handle in self.chain.handles:
                handle.remove()
            self.chain = ChainScene(self.server.scene, self.chain_positions, order, self.nodes_by_submap(), visible)
            self.panel.replay.max = self.total_steps
            k = self.total_steps if follow else state.clamp_step(self.panel.replay.value, self.total_steps)
            if self.panel.replay.value != k:
                self.panel.replay.value = k
            self._show_step(k, keep_submap=None)

    def set_only_false(self, only_false: bool) -> None:
        with self._lock:
            self.only_false = bool(only_false)
            self._apply_view()

    def step(self, direction: int, client: viser.ClientHandle | None = None) -> None:
        with self._lock:
            candidates = state.nodes_with_false_localizations(self.view.nodes, self.outcome)
            target = state.step_through(candidates, self.selected, direction)
            if target is not None:
                self.select(target, client)

    def _shown(self) -> list[int]:
        return state.visible_nodes(self.view, self.outcome, self.only_false)

    def _looks(self) -> dict[int, NodeLook]:
        self._spheres = max(self._spheres, len(self.positions))
        return node_looks(self.view.nodes, self.outcome, set(self._shown()), self._spheres)

    def _edges(self) -> list[tuple[int, int]]:
        return state.visible_edges(self.view, self._shown())

    def _apply_view(self) -> None:
        outcome = self.outcome
        self.graph.apply(self._looks(), self._edges(), self.positions)
        self.graph.mark(self.graph.position_marker, self.view.position)
        self.graph.mark(self.graph.selected_marker, self.selected)
        if self.selected is not None:
            self.graph.dim_except(self.selected)
        self.chain.set_k(self.view.decisions, self.nodes_by_submap())
        facts = state.map_facts(self.view, self.evaluation, len(self.decisions), len(self.corrections),
                                None if self.labelled is None else len(self.labelled))
        self.panel.map_facts.content = state.map_facts_markdown(facts)
        self.panel.replay_caption.content = state.replay_caption(self.view)
        candidates = state.nodes_with_false_localizations(self.view.nodes, outcome)
        has_labels = self.labels is not None
        self.panel.filter_status.content = (f"{len(candidates)} node{'s' if len(candidates) != 1 else ''} "
                                            f"with false localizations" if has_labels else
                                            "_no labels: correctness unknown_")
        if self.panel.only_false.disabled == has_labels:
            self.panel.only_false.disabled = not has_labels
        self._sync_picker()
        for callback in self.on_view:
            callback()

    def _sync_picker(self) -> None:
        """Dropdown options follow replay and filter; its value follows the selection."""
        options, labels, value = state.picker_options(self.view.nodes, self.outcome, self._shown(), self.selected)
        self._options = options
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
