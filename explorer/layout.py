"""Where things go: node layout, the linear chain, and each submap's place around its node.

Nodes are laid on a spiral in creation order, so the path of the exploration unrolls from the
centre outwards, then relaxed a little so nodes joined by revisit edges lean towards each other
without collapsing into a hairball. Submaps have no common frame (monocular SLAM, each its own
scale), so a selected node's submaps are each normalised (centre, scale), turned so that the
endoscope looks the way the viewer looks, and set on a ring in front of the node.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NODE_SPACING = 1.6   # along the spiral, between consecutive nodes
TURN_GAP = 2.4       # between spiral turns
VIEW_DIR = np.array([0.0, -0.55, 1.0]) / np.linalg.norm([0.0, -0.55, 1.0])  # node -> viewer
WORLD_UP = np.array([0.0, 0.0, 1.0])
SCREEN_RIGHT = np.cross(WORLD_UP, VIEW_DIR) / np.linalg.norm(np.cross(WORLD_UP, VIEW_DIR))
SCREEN_UP = np.cross(VIEW_DIR, SCREEN_RIGHT)  # "up" on screen for a camera looking along -VIEW_DIR
CLOUD_HALF_SIZE = 0.42  # a normalised submap fits roughly in a ball of this radius
DETAIL_LIFT = 1.6  # the selected node's submaps float this far in front of the graph


def spiral_positions(n: int, spacing: float = NODE_SPACING, turn_gap: float = TURN_GAP) -> np.ndarray:
    """(n, 3) points on an Archimedean spiral in the z=0 plane, ``spacing`` apart along it."""
    if n == 0:
        return np.zeros((0, 3))
    b = turn_gap / (2 * np.pi)  # r = b * theta
    s0 = 0.5 * b * (2 * np.pi) ** 2 * 0.25  # start a quarter turn out, so the centre is not crowded
    arc = s0 + spacing * np.arange(n)
    theta = np.sqrt(2 * arc / b)  # arc length of r = b*theta is ~ b*theta^2/2
    r = b * theta
    return np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros(n)], axis=1)


def node_layout(num_nodes: int, edges: list[tuple[int, int]], seed: int = 0, iterations: int = 60,
                min_distance: float = 1.1) -> np.ndarray:
    """(num_nodes, 3) positions: spiral seed in creation order, then a short, anchored relaxation.

    Three forces: an anchor back to the spiral (keeps the creation order readable), a weak spring
    along edges (revisits lean together, and gain some depth), and a repulsion below
    ``min_distance`` so that spheres never overlap. Deterministic for a given seed.
    """
    seed_pos = spiral_positions(num_nodes)
    if num_nodes < 3:
        return seed_pos
    rng = np.random.default_rng(seed)
    pos = seed_pos + rng.normal(scale=0.05, size=seed_pos.shape) * np.array([1.0, 1.0, 4.0])
    e = np.array(edges, dtype=int).reshape(-1, 2)
    e = e[np.abs(e[:, 0] - e[:, 1]) > 1]  # consecutive nodes are already neighbours on the spiral
    for it in range(iterations):
        step = 0.3 * (1.0 - it / iterations) + 0.05
        force = 0.25 * (seed_pos - pos)
        force[:, 2] *= 0.2  # let revisit pulls lift nodes out of the plane a little
        if len(e):
            d = pos[e[:, 1]] - pos[e[:, 0]]
            length = np.linalg.norm(d, axis=1, keepdims=True) + 1e-9
            pull = 0.04 * d * np.clip(length - NODE_SPACING, 0, None) / length
            np.add.at(force, e[:, 0], pull)
            np.add.at(force, e[:, 1], -pull)
        force += _repulsion(pos, min_distance)
        pos = pos + step * force
    # the last word goes to separation, so the guarantee holds whatever the springs did
    for _ in range(50):
        push = _repulsion(pos, min_distance)
        if not push.any():
            break
        pos = pos + push
    return pos


def _repulsion(pos: np.ndarray, min_distance: float) -> np.ndarray:
    diff = pos[:, None, :] - pos[None, :, :]
    d2 = np.einsum("ijk,ijk->ij", diff, diff)
    np.fill_diagonal(d2, np.inf)
    i, j = np.nonzero(d2 < min_distance ** 2)
    push = np.zeros_like(pos)
    if len(i):
        dist = np.sqrt(d2[i, j])
        np.add.at(push, i, diff[i, j] / np.maximum(dist, 1e-9)[:, None] * (min_distance - dist)[:, None])
    return 0.55 * push


def chain_positions(num_submaps: int, node_positions: np.ndarray, spacing: float = 0.7) -> np.ndarray:
    """The metric SLAM's view: submaps in time order on their own spiral, right of the graph."""
    chain = spiral_positions(num_submaps, spacing=spacing, turn_gap=1.2)
    if not len(chain):
        return chain
    graph_right = node_positions[:, 0].max() if len(node_positions) else 0.0
    offset = graph_right + 3.0 - chain[:, 0].min()
    graph_mid_y = float(np.mean(node_positions[:, 1])) if len(node_positions) else 0.0
    return chain + np.array([offset, graph_mid_y - chain[:, 1].mean(), 0.0])


def overview_camera(points: np.ndarray, fov: float = np.radians(55)) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at) that frames all ``points`` from above, tilted like VIEW_DIR."""
    if not len(points):
        return VIEW_DIR * 10, np.zeros(3)
    center = (points.min(axis=0) + points.max(axis=0)) / 2
    radius = max(float(np.linalg.norm(points - center, axis=1).max()), 1.0)
    return center + VIEW_DIR * (radius / np.tan(fov / 2) * 1.05), center


# ------------------------------------------------------------------ submaps around a node

Sim3 = tuple[float, np.ndarray, np.ndarray]  # (scale, rotation 3x3, translation 3): x -> s R x + t


@dataclass(frozen=True)
class Placement:
    """x_display = offset + rotation @ (scale * (pre(x_submap) - center)).

    ``pre`` is the similarity that takes the submap into its node's frame (registration), or None
    when the submap is shown in its own frame.
    """

    center: np.ndarray
    scale: float
    rotation: np.ndarray
    offset: np.ndarray
    pre: Sim3 | None = None

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, np.float64)
        if self.pre is None:
            return points
        s, r, t = self.pre
        return s * points @ np.asarray(r).T + np.asarray(t)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.local(points) + self.offset

    def local(self, points: np.ndarray) -> np.ndarray:
        """Like ``apply`` without the offset: small numbers that survive float16 transport."""
        return ((self.to_frame(points) - self.center) * self.scale) @ self.rotation.T

    def pose(self, T_submap_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rotation, position) of a camera in display coordinates, relative to ``offset``."""
        rotation = T_submap_cam[:3, :3] if self.pre is None else np.asarray(self.pre[1]) @ T_submap_cam[:3, :3]
        position = self.local(T_submap_cam[None, :3, 3])[0]
        return self.rotation @ rotation, position


def normalisation(points: np.ndarray | None, camera_centers: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Centre and scale that bring a submap to about CLOUD_HALF_SIZE, robust to stray points."""
    sample = points if points is not None and len(points) else camera_centers
    if sample is None or not len(sample):
        return np.zeros(3), 1.0
    sample = np.asarray(sample, np.float64)
    center = np.median(sample, axis=0)
    spread = float(np.percentile(np.linalg.norm(sample - center, axis=1), 85))
    return center, (CLOUD_HALF_SIZE / spread if spread > 1e-9 else 1.0)


def view_alignment(poses: list[np.ndarray], view_dir: np.ndarray = VIEW_DIR) -> np.ndarray:
    """Rotation that makes the submap's mean camera look along -view_dir with its up on top.

    The viewer then sees each point cloud as the endoscope saw it. OpenCV cameras: +z forward,
    -y up. Identity when the submap has no poses.
    """
    if not poses:
        return np.eye(3)
    rotations = np.stack([p[:3, :3] for p in poses])
    forward = rotations[:, :, 2].sum(axis=0)
    up = -rotations[:, :, 1].sum(axis=0)
    source = _frame(forward, up)
    target = _frame(-np.asarray(view_dir, float), WORLD_UP)
    if source is None or target is None:
        return np.eye(3)
    return target @ source.T


def _frame(forward: np.ndarray, up: np.ndarray) -> np.ndarray | None:
    f_norm = np.linalg.norm(forward)
    if f_norm < 1e-9:
        return None
    f = forward / f_norm
    u = up - f * (up @ f)
    if np.linalg.norm(u) < 1e-9:  # up parallel to forward: pick any perpendicular
        u = np.cross(f, [1.0, 0, 0]) if abs(f[0]) < 0.9 else np.cross(f, [0, 1.0, 0])
    u = u / np.linalg.norm(u)
    return np.stack([f, u, np.cross(f, u)], axis=1)


def ring_offsets(n: int, node_position: np.ndarray, view_dir: np.ndarray = VIEW_DIR) -> np.ndarray:
    """(n, 3) slot centres on a ring facing the viewer, in front of the node's sphere."""
    view_dir = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    right = np.cross(WORLD_UP, view_dir)
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([1.0, 0, 0])
    up = np.cross(view_dir, right)  # view_dir is never vertical here, so this is well defined
    front = detail_center(node_position, view_dir)
    if n == 1:
        return front[None].copy()
    radius = ring_radius(n)
    angles = np.pi / 2 - 2 * np.pi * np.arange(n) / n  # first submap on top, then clockwise
    return front + radius * (np.cos(angles)[:, None] * right + np.sin(angles)[:, None] * up)


def detail_center(node_position: np.ndarray, view_dir: np.ndarray = VIEW_DIR) -> np.ndarray:
    return np.asarray(node_position, float) + DETAIL_LIFT * np.asarray(view_dir, float) / np.linalg.norm(view_dir)


def detail_camera(node_position: np.ndarray, num_submaps: int, fov: float, aspect: float,
                  extent: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(position, look-at) framing a node's ring (or a detail of radius ``extent``), left of centre
    (the panel is on the right)."""
    center = detail_center(node_position)
    extent = ring_radius(num_submaps) + CLOUD_HALF_SIZE if extent is None else extent
    distance = (extent + CLOUD_HALF_SIZE) / np.tan(fov / 2) * 1.1
    shift = distance * np.tan(fov / 2) * aspect * 0.22
    look_at = center + shift * SCREEN_RIGHT
    return look_at + VIEW_DIR * distance, look_at


def ring_radius(n: int) -> float:
    return 0.0 if n <= 1 else max(1.0, n * 2.1 * CLOUD_HALF_SIZE / (2 * np.pi))


def placements(submaps_geometry: list[tuple[np.ndarray | None, list[np.ndarray]]],
               node_position: np.ndarray, view_dir: np.ndarray = VIEW_DIR) -> list[Placement]:
    """One Placement per submap, given (points or None, keyframe poses) for each."""
    slots = ring_offsets(len(submaps_geometry), node_position, view_dir)
    result = []
    for (points, poses), slot in zip(submaps_geometry, slots):
        centers = np.stack([p[:3, 3] for p in poses]) if poses else None
        center, scale = normalisation(points, centers)
        result.append(Placement(center=center, scale=scale, rotation=view_alignment(poses, view_dir),
                                offset=slot))
    return result


NODE_CLOUD_HALF_SIZE = 2.2 * CLOUD_HALF_SIZE  # a node's registered submaps, drawn as one place


def node_frame_placements(submaps_geometry: list[tuple[np.ndarray | None, list[np.ndarray]]],
                          transforms: list[Sim3 | None], node_position: np.ndarray,
                          view_dir: np.ndarray = VIEW_DIR) -> tuple[list[Placement], float]:
    """Placements with the registered submaps in one frame, and the radius the detail takes.

    ``transforms[i]`` takes submap i into the node's frame (identity for the reference), or is
    None when it could not be registered; the first registered one is the reference. The
    registered ones share one centre and scale (the reference's) and one view rotation (from all
    their cameras in the node frame) in the middle slot, so they overlap where they image the same
    wall; each unregistered one keeps its own frame, on a ring around them, as in ``placements``.
    """
    view_dir = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    front = detail_center(node_position, view_dir)
    joined = [i for i, t in enumerate(transforms) if t is not None]
    alone = [i for i, t in enumerate(transforms) if t is None]
    out: list[Placement | None] = [None] * len(transforms)
    if joined:
        probe = [Placement(np.zeros(3), 1.0, np.eye(3), front, pre=transforms[i]) for i in joined]
        poses = []
        for p, i in zip(probe, joined):
            for pose in submaps_geometry[i][1]:
                moved = np.eye(4)
                moved[:3, :3], moved[:3, 3] = p.pose(pose)[0], p.to_frame(pose[None, :3, 3])[0]
                poses.append(moved)
        # centred and sized on the reference (the node frame's own submap): a well registered
        # submap lands on it, a badly registered one shows up beside it instead of shrinking all
        reference, first = joined[0], probe[0]
        ref_points = submaps_geometry[reference][0]
        ref_cams = [q for q in submaps_geometry[reference][1]]
        center, scale = normalisation(None if ref_points is None else first.to_frame(ref_points),
                                      np.stack([q[:3, 3] for q in ref_cams]) if ref_cams else None)
        scale *= NODE_CLOUD_HALF_SIZE / CLOUD_HALF_SIZE
        rotation = view_alignment(poses, view_dir)
        for i in joined:
            out[i] = Placement(center=center, scale=scale, rotation=rotation, offset=front, pre=transforms[i])
    inner = 1.4 * NODE_CLOUD_HALF_SIZE if joined else 0.0  # its 85th percentile is at NODE_CLOUD_HALF_SIZE
    radius = 0.0
    if alone:
        radius = max(ring_radius(len(alone)), inner + 1.4 * CLOUD_HALF_SIZE if joined else 0.0)
        slots = _ring(len(alone), front, radius, view_dir) if radius > 0 else front[None]
        for i, slot in zip(alone, slots):
            points, poses = submaps_geometry[i]
            cams = np.stack([q[:3, 3] for q in poses]) if poses else None
            c, k = normalisation(points, cams)
            out[i] = Placement(center=c, scale=k, rotation=view_alignment(poses, view_dir), offset=slot)
    extent = max(inner, radius + CLOUD_HALF_SIZE if alone else 0.0, CLOUD_HALF_SIZE)
    return [p for p in out if p is not None], extent


def _ring(n: int, center: np.ndarray, radius: float, view_dir: np.ndarray) -> np.ndarray:
    right = np.cross(WORLD_UP, view_dir)
    right = right / np.linalg.norm(right)
    up = np.cross(view_dir, right)
    angles = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    return center + radius * (np.cos(angles)[:, None] * right + np.sin(angles)[:, None] * up)


def nodes_behind_detail(positions: np.ndarray, selected: int, camera: np.ndarray, extent: float,
                        margin: float = 0.45, view_dir: np.ndarray = VIEW_DIR) -> list[int]:
    """The other nodes whose spheres or numbers would show through the selected node's detail.

    Each node is projected from the camera onto the plane of the detail (it floats in front of the
    graph, facing the viewer); those landing within ``extent`` + ``margin`` (a sphere and the number
    above it) of the detail's centre are behind the clouds on screen.
    """
    positions = np.asarray(positions, float).reshape(-1, 3)
    if not 0 <= selected < len(positions):
        return []
    normal = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    center = detail_center(positions[selected], normal)
    camera = np.asarray(camera, float)
    hidden = []
    for n, p in enumerate(positions):
        if n == selected:
            continue
        ray = p - camera
        along = float(ray @ -normal)
        depth = float((center - camera) @ -normal)
        if along <= 1e-9 or depth <= 1e-9 or along < depth:
            continue  # in front of the detail (or behind the camera): it does not hide behind the clouds
        hit = camera + ray * (depth / along)
        if np.linalg.norm(hit - center) <= extent + margin:
            hidden.append(n)
    return hidden


@dataclass(frozen=True)
class AnchoredLayout:
    """Node positions that survive renumbering: a node sits where the node of its first submap
    sat in the decisions' map; a node made by a correction sits beside its first submap's old node."""

    anchor: dict[int, np.ndarray]  # first submap of a decisions' node -> its position
    home: dict[int, np.ndarray]  # any submap -> the position of its decisions' node

    @classmethod
    def of(cls, nodes: list[list[int]], positions: np.ndarray) -> AnchoredLayout:
        return cls(anchor={m[0]: positions[n] for n, m in enumerate(nodes) if m},
                   home={s: positions[n] for n, m in enumerate(nodes) for s in m})

    def positions(self, nodes: list[list[int]]) -> np.ndarray:
        out: list[np.ndarray | None] = []
        for members in nodes:
            first = members[0] if members else None
            out.append(self.anchor.get(first))
        placed = [p for p in out if p is not None]
        for i, members in enumerate(nodes):
            if out[i] is None:
                home = self.home.get(members[0] if members else None, np.zeros(3))
                out[i] = free_spot(home, placed)
                placed.append(out[i])
        return np.array(out, float).reshape(-1, 3)


def free_spot(home: np.ndarray, taken: list[np.ndarray], radius: float = 1.15, clearance: float = 1.0
              ) -> np.ndarray:
    """A point about ``radius`` from ``home`` (slightly raised) that keeps ``clearance`` from the
    ``taken`` ones if any direction allows it, else the direction with the most room."""
    best, room = None, -1.0
    for r in (radius, radius * 1.6, radius * 2.2):
        for k in range(12):
            angle = 2 * np.pi * k / 12
            spot = np.asarray(home, float) + np.array([np.cos(angle) * r, np.sin(angle) * r, 0.35])
            free = min((float(np.linalg.norm(spot - t)) for t in taken), default=np.inf)
            if free >= clearance:
                return spot
            if free > room:
                best, room = spot, free
    return best
