"""One browser tab's view of the shared map: its own panel, scene, selection, filter, replay and camera.

A ``ClientSession`` draws on a tab's client-scoped GUI and scene, and keeps what that tab looks at
in one ``state.ClientView``; every change to it goes through a pure function of ``state`` and is
then drawn. The map itself (decisions, corrections, labels) is shared (``shared.SharedMap``): when it
changes, the Explorer asks every session to redraw (``refresh``, ``corrections_changed``).
Callbacks run in viser's thread pool; each takes the shared lock and stays one call deep.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from colonslam.io.ply import decode_points_ply
from colonslam_explorer import facts, state
from colonslam_explorer.chain import ChainScene
from colonslam_explorer.export import COLOR_MODES, export_filename, node_ply_bytes
from colonslam_explorer.frames import submap_views
from colonslam_explorer.layout import detail_camera, nodes_behind_detail, overview_camera
from colonslam_explorer.panels import NEXT, Panel, build_panel, clear_gallery, set_gallery
from colonslam_explorer.scene import DetailLayers, GraphScene, NodeDetail, NodeLook, node_looks
from colonslam_explorer.shared import SharedMap
from colonslam_explorer.thumbs import contact_sheet, sample_keyframes

GALLERY_PER_SUBMAP = 6
Sheets = list[tuple[str, np.ndarray]]


class ClientSession:
    def __init__(self, explorer: SharedMap, gui: viser.GuiApi, scene: viser.SceneApi,
                 client: viser.ClientHandle | None = None):
        self.ex, self.gui, self.scene, self.client = explorer, gui, scene, client
        self.cv = state.ClientView()
        self.view = explorer.replay_at(None)
        self.positions = explorer.layout.positions(self.view.nodes)
        self._spheres = len(self.positions)  # spheres drawn so far (corrections can add nodes)
        self.evaluation, self.file_evaluation = explorer.evaluate(self.view.nodes)
        self.detail: NodeDetail | None = None
        self._options: dict[str, int] = {}
        self._empty_label = None
        # extensions (annotation, corrections, a second exploration) hook in per session
        self.on_select: list[Callable[[int | None], None]] = []
        self.on_submap_click: list[Callable[[int, viser.ClientHandle | None], None]] = []
        self.on_view: list[Callable[[], None]] = []
        self.on_close: list[Callable[[], None]] = []
        self.extra_sheets: list[Callable[[int], Sheets]] = []
        with explorer.lock:
            has_labels = explorer.labels is not None
            self.panel: Panel = build_panel(gui, explorer.total_steps, has_labels,
                                            facts.legend_html(has_labels, explorer.labelled is not None),
                                            len(explorer.corrections))
            self.graph = GraphScene(scene, self.positions, self._looks(), self._edges(), self._on_sphere_click)
            self.chain = ChainScene(scene, explorer.chain_positions, explorer.order, self.nodes_by_submap())
            self._wire()
            self._apply_view()

    # ------------------------------------------------------------ what this tab looks at
    @property
    def selected(self) -> int | None:
        return self.cv.selected

    @property
    def only_false(self) -> bool:
        return self.cv.only_false

    @property
    def layers(self) -> DetailLayers:
        return DetailLayers(points=self.cv.points, frustums=self.cv.frustums, point_colors=self.cv.point_colors)

    @property
    def data(self):
        return self.ex.data

    @property
    def outcome(self) -> dict[int, str] | None:
        return None if self.evaluation is None else self.evaluation.outcome

    def nodes_by_submap(self) -> dict[int, int]:
        return {s: n for n, members in enumerate(self.view.nodes) for s in members}

    def node_of_submap(self, submap: int) -> int | None:
        return state.follow(submap, self.view.nodes)

    def status_of(self, submap: int) -> str:
        return state.submap_status(self.outcome, submap)

    # ------------------------------------------------------------------- callbacks (thin)
    def _wire(self) -> None:
        p = self.panel

        def from_browser(handler):
            # server-side assignments fire on_update too (client None): those are our own echoes
            return lambda event: handler(event) if event.client is not None else None

        p.node.on_update(from_browser(lambda e: self._picker_changed()))
        p.only_false.on_update(from_browser(lambda e: self.set_only_false(p.only_false.value)))
        p.step.on_click(lambda e: self.step(+1 if e.target.value == NEXT else -1))
        p.export.on_click(lambda e: self.export(e.client))
        p.replay.on_update(from_browser(lambda e: self._slider_changed()))
        p.show_edges.on_update(lambda e: self.set_layer("edges", p.show_edges.value))
        p.show_labels.on_update(lambda e: self.set_layer("labels", p.show_labels.value))
        p.show_chain.on_update(lambda e: self.set_layer("chain", p.show_chain.value))
        p.show_frustums.on_update(lambda e: self.set_layer("frustums", p.show_frustums.value))
        p.show_points.on_update(lambda e: self.set_layer("points", p.show_points.value))
        p.point_colors.on_update(lambda e: self.set_layer("point_colors", p.point_colors.value))
        p.frame.on_update(from_browser(lambda e: self.set_layer("frame", p.frame.value)))

    def _on_sphere_click(self, node: int, client: viser.ClientHandle | None) -> None:
        self.select(node)

    def _on_submap_click(self, submap: int, client: viser.ClientHandle | None) -> None:
        for callback in self.on_submap_click:
            callback(submap, client)

    # Callbacks of one widget can run out of order in the thread pool (a dragged slider sends
    # many values): acting on the widget's value read under the lock makes the last value win.
    def _picker_changed(self) -> None:
        with self.ex.lock:
            self.select_option(self.panel.node.value)

    def _slider_changed(self) -> None:
        with self.ex.lock:
            k = state.clamp_step(self.panel.replay.value, self.ex.total_steps)
            if self.panel.replay.value != k:  # never keep a value it cannot show
                self.panel.replay.value = k
            self.set_replay(k)

    # ------------------------------------------------------------------------- selection
    def select_option(self, option: str) -> None:
        with self.ex.lock:
            if option == state.NO_SELECTION:
                self.select(None)
                return
            node = state.node_from_option(option, self._options)
            if node is not None:
                self.select(node)

    def select(self, node: int | None, move_camera: bool = True) -> None:
        with self.ex.lock:
            new = state.with_selection(self.cv, node, len(self.view.nodes))
            if new.selected == self.cv.selected:
                return
            self.cv = new
            self._clear_detail()
            if self.selected is not None:
                self._draw_detail(self.selected, move_camera)
            else:
                self.graph.dim_except(None)
                self.graph.hide(set())
            self._sync_picker()
            for callback in self.on_select:
                callback(self.selected)

    def _clear_detail(self) -> None:
        if self.detail is not None:
            self.detail.remove()
            self.detail = None
        clear_gallery(self.panel)
        self.graph.mark(self.graph.selected_marker, None)
        self.chain.link([], None)
        self.panel.facts.content = "_select a node: click a sphere or use the list above_"
        self.panel.gallery_note.content = ""
        self.panel.frame_note.content = ""
        self.panel.export.disabled = True

    def _camera_view(self) -> tuple[float, float]:
        camera = self.client.camera if self.client is not None else None
        if camera is None or camera.update_timestamp <= 0:
            return state.DEFAULT_FOV, state.DEFAULT_ASPECT
        return state.usable_view(camera.fov, camera.aspect)

    def _table(self, node: int) -> list[facts.SubmapFact]:
        """The node's facts table (with why each wrong outcome is wrong, and what 3D cannot show)."""
        members, sequence = self.view.nodes[node], self.ex.data.sequence
        submaps = [sequence[s] for s in members]
        reasons = facts.outcome_reasons(members, self.ex.labels, self.ex.labelled)
        rows = facts.node_facts(members, self.ex.data.decision_of, sequence, self.outcome, self.ex.corrections,
                                reasons)
        notes = state.detail_notes([(s.id, s.has_points, s.has_poses) for s in submaps], self.cv.points,
                                   self.cv.frustums)
        self.panel.facts.content = facts.facts_markdown(node, rows, state.node_status(members, self.outcome), notes)
        return rows

    def _draw_detail(self, node: int, move_camera: bool = True) -> None:
        members, sequence = self.view.nodes[node], self.ex.data.sequence
        submaps = [sequence[s] for s in members]
        rows = self._table(node)  # the table first, on its own frame: it shows before clouds and images
        if self.client is not None:
            self.client.flush()
        registration, why = self.ex.registration_for(members)
        views, extent, frame_note = submap_views(submaps, [self.status_of(s) for s in members], self.positions[node],
                                                 self.cv.frame, registration, why)
        self.panel.frame_note.content = frame_note
        fov, aspect = self._camera_view()
        camera, look_at = detail_camera(self.positions[node], len(members), fov, aspect, extent)
        self.graph.hide(set(nodes_behind_detail(self.positions, node, camera, extent)))
        self.graph.mark(self.graph.selected_marker, node)
        self.graph.dim_except(node)
        if move_camera and self.client is not None:
            with self.client.atomic():
                self.client.camera.up_direction = (0.0, 0.0, 1.0)
                self.client.camera.position = camera
                self.client.camera.look_at = look_at
        self.detail = NodeDetail(self.scene, views, sequence.camera, self.ex.thumbs, self.layers,
                                 anchor=self.positions[node], on_submap_click=self._on_submap_click,
                                 cards=self.ex.cards)
        self.detail.draw()
        self.chain.link(members, self.positions[node])
        sheets = []
        for f in rows:
            result = state.OUTCOME_TEXT.get(f.outcome or "", "unlabelled")
            sheets.append((f"submap {f.submap} · frames {f.frames[0]}–{f.frames[1]} · {result}",
                           self.submap_sheet(f.submap)))
        for extra in self.extra_sheets:
            sheets += extra(node)
        set_gallery(self.gui, self.panel, sheets)
        self.panel.gallery_note.content = "_no 3D points or poses in these submaps: images only_" if not any(
            s.has_points or s.has_poses for s in submaps) else ""
        self.panel.export.disabled = not any(s.has_points for s in submaps)

    def submap_sheet(self, submap: int, count: int = GALLERY_PER_SUBMAP) -> np.ndarray:
        """A strip of the submap's keyframes over a bar in its status colour."""
        status = self.status_of(submap)
        color = state.STATUS_COLORS[status] if status != state.UNLABELLED else state.palette_color(submap)
        s = self.ex.data.sequence[submap]
        return contact_sheet([self.ex.thumbs.get(kf) for kf in sample_keyframes(s, count)], color)

    def redraw_detail(self) -> None:
        with self.ex.lock:
            if self.selected is not None:
                self._clear_detail()
                self._draw_detail(self.selected, move_camera=False)

    # ------------------------------------------------------ replay, labels, corrections
    def set_replay(self, k: object) -> None:
        with self.ex.lock:
            self.cv = state.at_step(self.cv, k, self.ex.total_steps)
            self._show_step(keep_submap=None)

    def _show_step(self, keep_submap: int | None, move_camera: bool = False) -> None:
        """Show the replay step of this tab; the selection follows ``keep_submap`` (or the selected
        node's first submap) across renumbering, and is dropped when that node does not exist there."""
        anchor = keep_submap
        if anchor is None and self.selected is not None:
            anchor = self.view.nodes[self.selected][0]
        previous = None if self.selected is None else list(self.view.nodes[self.selected])
        self.view = self.ex.replay_at(self.cv.step_of(self.ex.total_steps))
        self.positions = self.ex.layout.positions(self.view.nodes)
        self.evaluation, self.file_evaluation = self.ex.evaluate(self.view.nodes)
        target = state.follow(anchor, self.view.nodes)
        if self.selected is not None and target is None:
            self.cv = state.with_selection(self.cv, None, 0)  # the node does not exist yet at this step
            self._clear_detail()
            self.graph.dim_except(None)
            self.graph.hide(set())
            for callback in self.on_select:
                callback(None)
        elif target is not None:
            self.cv = state.with_selection(self.cv, target, len(self.view.nodes))
        self._apply_view()
        if self.selected is not None and (self.view.nodes[self.selected] != previous or keep_submap is not None):
            self._clear_detail()  # the node grew, shrank or moved: redraw it
            self._draw_detail(self.selected, move_camera)

    def refresh(self) -> None:
        """The shared labels changed: recolour the graph, P/R and the detail."""
        with self.ex.lock:
            self.evaluation, self.file_evaluation = self.ex.evaluate(self.view.nodes)
            self._apply_view()
            self.redraw_detail()

    def corrections_changed(self, follow_submap: int | None = None, move_camera: bool = False) -> None:
        """The shared corrections changed: a tab at the end of the replay shows the new end."""
        with self.ex.lock:
            total = self.ex.total_steps
            self.panel.replay.max = total
            self.panel.replay.label = "After step" if self.ex.corrections else "After submaps"
            if self.panel.replay.value != self.cv.step_of(total):
                self.panel.replay.value = self.cv.step_of(total)
            self._show_step(keep_submap=follow_submap, move_camera=move_camera)

    def map_grew(self) -> None:
        """The shared map has more decisions (``colonslam live``): the chain is drawn again and the
        slider extends; at the end of the replay this tab shows the new end, elsewhere it stays."""
        with self.ex.lock:
            self.chain.link([], None)
            for handle in self.chain.handles:
                handle.remove()
            self.chain = ChainScene(self.scene, self.ex.chain_positions, self.ex.order, self.nodes_by_submap(),
                                    self.cv.chain)
            self.panel.replay.max = self.ex.total_steps
            if self.panel.replay.value != self.cv.step_of(self.ex.total_steps):
                self.panel.replay.value = self.cv.step_of(self.ex.total_steps)
            self._show_step(keep_submap=None)

    def set_only_false(self, only_false: object) -> None:
        with self.ex.lock:
            self.cv = state.with_filter(self.cv, only_false)
            self._apply_view()

    def step(self, direction: int) -> None:
        with self.ex.lock:
            candidates = state.nodes_with_false_localizations(self.view.nodes, self.outcome)
            target = state.step_through(candidates, self.selected, direction)
            if target is not None:
                self.select(target)

    def _shown(self) -> list[int]:
        return state.visible_nodes(self.view, self.outcome, self.cv.only_false)

    def _looks(self) -> dict[int, NodeLook]:
        self._spheres = max(self._spheres, len(self.positions))
        return node_looks(self.view.nodes, self.outcome, set(self._shown()), self._spheres)

    def _edges(self) -> list[tuple[int, int]]:
        return state.visible_edges(self.view, self._shown())

    def _apply_view(self) -> None:
        outcome, shown = self.outcome, self._shown()
        self.graph.apply(self._looks(), self._edges(), self.positions)
        self.graph.mark(self.graph.position_marker, self.view.position)
        self.graph.mark(self.graph.selected_marker, self.selected)
        if self.selected is not None:
            self.graph.dim_except(self.selected)
        self.chain.set_k(self.view.decisions, self.nodes_by_submap())
        summary = facts.map_facts(self.view, self.evaluation, len(self.ex.decisions), len(self.ex.corrections),
                                  None if self.ex.labelled is None else len(self.ex.labelled), self.file_evaluation)
        self.panel.map_facts.content = facts.map_facts_markdown(summary)
        self.panel.replay_caption.content = facts.replay_caption(self.view)
        candidates = state.nodes_with_false_localizations(self.view.nodes, outcome)
        has_labels = self.ex.labels is not None
        empty = state.empty_view_reason(self.view, shown, self.cv.only_false, len(self.ex.decisions), has_labels)
        status = (f"{len(candidates)} node{'s' if len(candidates) != 1 else ''} with false localizations"
                  if has_labels else "_no labels: correctness unknown_")
        self.panel.filter_status.content = status + (f"  \n**Nothing to show:** {empty}" if empty else "")
        self._show_empty(empty)
        if self.panel.only_false.disabled == has_labels:
            self.panel.only_false.disabled = not has_labels
        self._sync_picker()
        for callback in self.on_view:
            callback()

    def _show_empty(self, reason: str | None) -> None:
        """The graph area says why it is empty, where the nodes would be."""
        if reason is None:
            if self._empty_label is not None:
                self._empty_label.visible = False
            return
        center = overview_camera(self.ex.base_positions)[1]
        if self._empty_label is None:
            self._empty_label = self.scene.add_label("/graph/empty", reason, position=center,
                                                     anchor="center-center", font_screen_scale=1.1)
        else:
            self._empty_label.text = reason
            self._empty_label.visible = True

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
    def set_layer(self, layer: str, value: object) -> None:
        """A layer toggled, the point colours or the 3D frame chosen (anything else is ignored)."""
        with self.ex.lock:
            before, self.cv = self.cv, state.with_layer(self.cv, layer, value)
            if self.cv == before:
                return
            if layer == "edges":
                self.graph.show_edges(self.cv.edges)
            elif layer == "labels":
                self.graph.show_labels(self.cv.labels)
            elif layer == "chain":
                self.chain.show(self.cv.chain)
            elif layer == "point_colors" and self.detail is not None:
                self.detail.recolor(self.cv.point_colors)
            elif layer in ("points", "frustums") and self.detail is not None:
                self.detail.set_layer(layer, getattr(self.cv, layer))
                self._table(self.selected)  # its notes say what is off
            elif layer == "frame":
                self.redraw_detail()

    # ----------------------------------------------------------------------------- export
    def export_bytes(self) -> tuple[str, bytes, int] | None:
        """(file name, PLY bytes, point count) for the selected node, in the frame this tab shows
        (the node frame when the node is registered, as ``colonslam export``); None when none is selected."""
        with self.ex.lock:
            if self.selected is None:
                return None
            node, members = self.selected, list(self.view.nodes[self.selected])
            colors = self.panel.export_colors.value
            registration = self.ex.registration_for(members)[0] if self.cv.frame == state.NODE_FRAME else None
        colors = colors if colors in COLOR_MODES else COLOR_MODES[0]
        data = node_ply_bytes(self.ex.data.sequence, members, colors, registration)
        return export_filename(node), data, len(decode_points_ply(data)[0])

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

    def close(self) -> None:
        for callback in self.on_close:
            callback()
