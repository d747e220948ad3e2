"""The 3D scene of one browser tab: the graph (always there, light) and the selected node's detail
(heavy, lazy).

Only drawing happens here; what to draw comes from ``state`` and ``layout``. Each tab has its own
scene (viser's client-scoped scene), so what one tab selects, filters or replays is drawn for it
alone. The graph is sent once and then updated by small property diffs (replay, filter); a node's
point clouds and thumbnails are sent when it is selected and removed when another one is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import viser
import viser.transforms as vtf

from colonslam.io.model import Camera, Submap
from colonslam_explorer.layout import NODE_CLOUD_HALF_SIZE, SCREEN_RIGHT, SCREEN_UP, VIEW_DIR, Placement
from colonslam_explorer.state import POINT_COLOR_MODES, STATUS_COLORS, node_radius, node_status, palette_color
from colonslam_explorer.thumbs import ThumbnailCache, sample_keyframes

EDGE_COLOR = (120, 120, 130)
CHAIN_COLOR = (150, 150, 160)
POSITION_COLOR = (250, 204, 21)
SELECTED_COLOR = (30, 30, 30)
MAX_FRUSTUMS_PER_SUBMAP = 24
DIMMED_OPACITY = 0.45  # translucent, yet green/red/orange still tell apart
MARKER_SCALE = 1.45  # selection and position cages, relative to the sphere
NODE_LABEL_LIFT = 1.1 * NODE_CLOUD_HALF_SIZE  # the node frame's label, above its cloud
POINT_SIZE, NODE_FRAME_POINT_SIZE = 0.014, 0.009  # the node frame overlays several submaps: finer points


@dataclass(frozen=True)
class NodeLook:
    visible: bool
    radius: float
    color: tuple[int, int, int]
    text: str


def _rgb(color: tuple[int, int, int]) -> np.ndarray:
    return np.array(color, np.uint8)  # viser wants arrays for colours assigned after creation


def _segments(positions: np.ndarray, pairs: list[tuple[int, int]]) -> np.ndarray:
    return np.stack([positions[[a for a, _ in pairs]], positions[[b for _, b in pairs]]], axis=1)


def node_looks(nodes: list[list[int]], outcome: dict[int, str] | None, shown: set[int], spheres: int
               ) -> dict[int, NodeLook]:
    """How each of ``spheres`` spheres looks; those beyond the map's nodes stay hidden for reuse."""
    looks = {}
    for node in range(spheres):
        members = nodes[node] if node < len(nodes) else []
        looks[node] = NodeLook(visible=node < len(nodes) and node in shown, radius=round(node_radius(len(members)), 4),
                               color=STATUS_COLORS[node_status(members, outcome)], text=str(node))
    return looks


class GraphScene:
    """Node spheres with labels, all edges in one line object, markers for position and selection."""

    def __init__(self, scene: viser.SceneApi, positions: np.ndarray, looks: dict[int, NodeLook],
                 edges: list[tuple[int, int]], on_click: Callable[[int, viser.ClientHandle | None], None]):
        self.scene, self.positions = scene, np.array(positions, float).reshape(-1, 3)
        self.on_click = on_click
        self.spheres: dict[int, viser.IcosphereHandle] = {}
        self.labels: dict[int, viser.LabelHandle] = {}
        self.looks: dict[int, NodeLook] = {}
        self.edges: viser.LineSegmentsHandle | None = None
        self.drawn_edges: list[tuple[int, int]] | None = None
        self.wanted_edges: list[tuple[int, int]] = []
        self.edges_visible = True
        self.labels_visible = True
        self.dimmed: set[int] = set()
        self.hidden: set[int] = set()  # behind the selected node's clouds on screen
        for node in range(len(self.positions)):
            self._add_node(node, looks[node])
        self.position_marker = scene.add_icosphere("/graph/position", radius=1.0, subdivisions=1,
                                                   color=POSITION_COLOR, wireframe=True, visible=False)
        self.selected_marker = scene.add_icosphere("/graph/selected", radius=1.0, subdivisions=1,
                                                   color=SELECTED_COLOR, wireframe=True, visible=False)
        self.set_edges(edges)

    def _shows(self, node: int, look: NodeLook) -> bool:
        return look.visible and node not in self.hidden

    def _add_node(self, node: int, look: NodeLook) -> None:
        sphere = self.scene.add_icosphere(f"/graph/node_{node}", radius=1.0, subdivisions=2, color=look.color,
                                          position=self.positions[node], scale=look.radius,
                                          visible=self._shows(node, look))
        sphere.on_click(lambda event, node=node: self.on_click(node, event.client))
        self.spheres[node] = sphere
        self.labels[node] = self.scene.add_label(f"/graph/label_{node}", look.text,
                                                 position=self._label_position(node, look.radius),
                                                 anchor="bottom-center", font_screen_scale=0.8,
                                                 visible=self._shows(node, look) and self.labels_visible)
        self.looks[node] = look
        if self.dimmed and node not in self.dimmed:
            sphere.opacity = DIMMED_OPACITY
            self.dimmed.add(node)

    def _label_position(self, node: int, radius: float) -> np.ndarray:
        # above the cage, not inside it: the selected node and the current position stay legible
        return self.positions[node] + SCREEN_UP * (radius * MARKER_SCALE + 0.03)

    def apply(self, looks: dict[int, NodeLook], edges: list[tuple[int, int]],
              positions: np.ndarray | None = None) -> None:
        """Send only what changed since the last call; nodes a correction made get their spheres."""
        if positions is not None:
            positions = np.array(positions, float).reshape(-1, 3)
            grown = np.zeros((max(len(positions), len(self.positions)), 3))
            grown[:len(self.positions)] = self.positions
            moved = [n for n in range(min(len(positions), len(self.positions)))
                     if not np.allclose(positions[n], self.positions[n])]
            grown[:len(positions)] = positions
            self.positions = grown
            for n in moved:
                self.spheres[n].position = self.positions[n]
                self.labels[n].position = self._label_position(n, self.looks[n].radius)
            if moved:
                self.drawn_edges = None  # the lines must follow the spheres
        for node, look in looks.items():
            if node not in self.spheres:
                self._add_node(node, look)
                continue
            old = self.looks[node]
            sphere, label = self.spheres[node], self.labels[node]
            if self._shows(node, old) != self._shows(node, look):
                sphere.visible = self._shows(node, look)
                label.visible = self._shows(node, look) and self.labels_visible
            if old.radius != look.radius:
                sphere.scale = look.radius
                label.position = self._label_position(node, look.radius)
            if old.color != look.color:
                sphere.color = _rgb(look.color)
            if old.text != look.text:
                label.text = look.text
            self.looks[node] = look
        self.set_edges(edges)

    def set_edges(self, edges: list[tuple[int, int]]) -> None:
        """Draw ``edges``, less those touching a node hidden behind the selected node's clouds."""
        self.wanted_edges = list(edges)
        edges = [(a, b) for a, b in edges if a not in self.hidden and b not in self.hidden]
        if edges == self.drawn_edges:
            return
        self.drawn_edges = list(edges)
        if self.edges is not None:
            self.edges.remove()
            self.edges = None
        if edges:
            self.edges = self.scene.add_line_segments("/graph/edges", _segments(self.positions, edges),
                                                      EDGE_COLOR, thickness=2.0, thickness_units="screen",
                                                      visible=self.edges_visible)

    def show_edges(self, visible: bool) -> None:
        self.edges_visible = visible
        if self.edges is not None:
            self.edges.visible = visible

    def show_labels(self, visible: bool) -> None:
        self.labels_visible = visible
        for node, label in self.labels.items():
            label.visible = visible and self._shows(node, self.looks[node])

    def hide(self, nodes: set[int]) -> None:
        """Hide these spheres and their numbers (they would show through the selected node's clouds)."""
        nodes = set(nodes) & set(self.spheres)
        changed = nodes ^ self.hidden
        before = {n: self._shows(n, self.looks[n]) for n in changed}
        self.hidden = nodes
        for n in changed:
            now = self._shows(n, self.looks[n])
            if now != before[n]:
                self.spheres[n].visible = now
                self.labels[n].visible = now and self.labels_visible
        if changed:
            self.set_edges(self.wanted_edges)

    def dim_except(self, node: int | None) -> None:
        """With a node selected, the others turn translucent so its submaps stand out."""
        target = set() if node is None else set(self.spheres) - {node}
        for n in self.dimmed - target:
            self.spheres[n].opacity = None
        for n in target - self.dimmed:
            self.spheres[n].opacity = DIMMED_OPACITY
        self.dimmed = target

    def mark(self, marker: viser.IcosphereHandle, node: int | None) -> None:
        if node is None or node not in self.looks or not self._shows(node, self.looks[node]):
            marker.visible = False
            return
        marker.position = self.positions[node]
        marker.scale = self.looks[node].radius * MARKER_SCALE
        marker.visible = True


@dataclass
class DetailLayers:
    points: bool = True
    frustums: bool = True
    point_colors: str = POINT_COLOR_MODES[0]


@dataclass
class SubmapView:
    """What the detail drawing needs for one submap of the selected node."""

    submap: Submap
    status: str
    placement: Placement
    note: str = ""  # said beside its name: "not registered", "reference"
    joined: bool = False  # drawn in the node frame with the node's other registered submaps


@dataclass
class NodeDetail:
    """Heavy scene data of the selected node, grouped so one removal clears each layer."""

    scene: viser.SceneApi
    views: list[SubmapView]
    camera: Camera | None
    thumbs: ThumbnailCache
    layers: DetailLayers
    anchor: np.ndarray  # the node's sphere: spokes run from it to each submap
    root: str = "/detail"
    on_submap_click: Callable[[int, viser.ClientHandle | None], None] | None = None
    cards: ThumbnailCache | None = None  # larger images for the cards of submaps without poses
    groups: dict[str, viser.FrameHandle] = field(default_factory=dict)
    clouds: dict[int, viser.PointCloudHandle] = field(default_factory=dict)
    clickable: dict[str, list] = field(default_factory=dict)  # per group: handles with a click callback

    def draw(self) -> None:
        self._group("base", self._draw_base)
        if self.layers.points:
            self._group("points", self._draw_points)
        if self.layers.frustums:
            self._group("frustums", self._draw_frustums)

    def remove(self) -> None:
        for name in list(self.groups):
            self._remove_group(name)
        self.clouds.clear()

    def _remove_group(self, name: str) -> None:
        # A clickable node's removal also retires its click binding; removed with its group, that
        # update reaches the browser after the node is gone ("non-existent scene node" warnings).
        # Removed one by one first, each binding lands while its node still exists.
        for handle in self.clickable.pop(name, []):
            handle.remove()
        self.groups.pop(name).remove()

    def set_layer(self, layer: str, on: bool) -> None:
        setattr(self.layers, layer, on)
        if layer in self.groups and not on:
            self._remove_group(layer)
            if layer == "points":
                self.clouds.clear()
        elif on and layer not in self.groups:
            self._group(layer, self._draw_points if layer == "points" else self._draw_frustums)

    def recolor(self, mode: str) -> None:
        self.layers.point_colors = mode
        for view in self.views:
            handle = self.clouds.get(view.submap.id)
            if handle is not None:
                handle.colors = self._point_colors(view)

    def _group(self, name: str, draw: Callable[[str], None]) -> None:
        path = f"{self.root}/{name}"
        self.groups[name] = self.scene.add_frame(path, show_axes=False)
        self.clickable[name] = []
        draw(path)

    def _draw_base(self, path: str) -> None:
        """Spokes from the node to each slot, a label per slot (the node frame's names all its
        submaps), an image card where there are no poses."""
        up = SCREEN_UP
        slots: list[tuple[np.ndarray, list[SubmapView]]] = []
        for v in self.views:
            slot = next((group for offset, group in slots if np.allclose(offset, v.placement.offset)), None)
            if slot is None:
                slots.append((v.placement.offset, [v]))
            else:
                slot.append(v)
            s = v.submap
            if not s.has_poses:  # real keyframe folders: show the middle image as a card
                kf = s.keyframes[len(s.keyframes) // 2]
                image = (self.cards or self.thumbs).get(kf)
                width = 0.8
                card = self.scene.add_image(f"{path}/card_{s.id}", image, render_width=width,
                                            render_height=width * image.shape[0] / image.shape[1], format="jpeg",
                                            jpeg_quality=80, wxyz=_facing_viewer(), position=v.placement.offset)
                self._clickable("base", card, s.id)
        for offset, group in slots:
            first = group[0]
            if first.joined:
                text = "node frame · submaps " + ", ".join(str(v.submap.id) for v in group)
                lift = NODE_LABEL_LIFT
            else:
                text = f"submap {first.submap.id}" + (f" · {first.note}" if first.note else "")
                lift = 0.5
            self.scene.add_label(f"{path}/label_{first.submap.id}", text, position=offset + lift * up,
                                 anchor="bottom-center", font_screen_scale=0.7)
        offsets = np.stack([offset for offset, _ in slots])
        spokes = np.stack([np.repeat(self.anchor[None], len(offsets), 0), offsets], axis=1)
        self.scene.add_line_segments(f"{path}/spokes", spokes, (150, 150, 160), thickness=1.0,
                                     thickness_units="screen")

    def _point_colors(self, view: SubmapView) -> np.ndarray:
        n = len(view.submap.points)
        mode = self.layers.point_colors
        if mode == "image colours" and view.submap.colors is not None:
            return np.asarray(view.submap.colors, np.uint8)
        if mode == "correctness" and view.status != "unlabelled":
            return np.tile(_rgb(STATUS_COLORS[view.status]), (n, 1))
        return np.tile(_rgb(palette_color(view.submap.id)), (n, 1))

    def _draw_points(self, path: str) -> None:
        for v in self.views:
            if not v.submap.has_points:
                continue
            local = v.placement.local(v.submap.points)  # within ~1 of the slot: float16 is exact enough
            self.clouds[v.submap.id] = self.scene.add_point_cloud(
                f"{path}/submap_{v.submap.id}", local.astype(np.float32), self._point_colors(v),
                point_size=NODE_FRAME_POINT_SIZE if v.joined else POINT_SIZE, point_shape="circle",
                position=v.placement.offset)

    def _draw_frustums(self, path: str) -> None:
        fov, _ = _fov_aspect(self.camera)
        for v in self.views:
            s = v.submap
            if not s.has_poses:
                continue
            color = STATUS_COLORS[v.status] if v.status != "unlabelled" else palette_color(s.id)
            for kf in sample_keyframes(s, MAX_FRUSTUMS_PER_SUBMAP):
                rotation, position = v.placement.pose(kf.pose)
                image = self.thumbs.get(kf)
                frustum = self.scene.add_camera_frustum(
                    f"{path}/s{s.id}_f{kf.frame}", fov=fov, aspect=image.shape[1] / image.shape[0],
                    scale=0.07, thickness=1.5, thickness_units="screen", color=color, image=image,
                    format="jpeg", jpeg_quality=75, wxyz=vtf.SO3.from_matrix(rotation).wxyz,
                    position=v.placement.offset + position)
                self._clickable("frustums", frustum, s.id)

    def _clickable(self, group: str, handle, submap: int) -> None:
        """A click on a submap's image picks that submap (annotation, corrections)."""
        if self.on_submap_click is not None:
            callback = self.on_submap_click
            handle.on_click(lambda event: callback(submap, event.client))
            self.clickable[group].append(handle)


def _fov_aspect(camera: Camera | None) -> tuple[float, float]:
    """Vertical field of view and aspect for the frustums; a fisheye (Kannala-Brandt, r ~ f*theta)
    sees far wider than a pinhole with the same focal length."""
    if camera is None or not _usable_camera(camera):
        return np.radians(110.0), 1.0
    half_height = camera.height / (2 * camera.fy)
    half_angle = half_height if camera.model == "kannala_brandt" else np.arctan(half_height)
    return float(min(2 * half_angle, np.radians(170.0))), camera.width / camera.height


def _usable_camera(camera: Camera) -> bool:
    """A degenerate camera (zero or non-finite size or focal length) is drawn with the default view."""
    values = (camera.width, camera.height, camera.fy)
    return all(isinstance(v, (int, float)) and np.isfinite(v) and v > 0 for v in values)


def _facing_viewer() -> np.ndarray:
    """Orientation of an image card facing the viewer, top edge up. viser images follow OpenCV:
    rows run along local +y, columns along +x, and they are seen looking along +z."""
    return vtf.SO3.from_matrix(np.stack([SCREEN_RIGHT, -SCREEN_UP, -VIEW_DIR], axis=1)).wxyz
