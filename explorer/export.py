"""A node's point cloud as one PLY: its submaps merged, each point tagged with its submap id.

By default the cloud is in the node frame: the submaps the node's registration placed
(``colonslam.register``, ``MAP/registration.json``) are mapped into the frame of its reference
submap, and the header's comments give each submap's similarity transform (or why it was not
registered and left out), so a user can undo or redo the placement. ``frame="submap"`` gives the
submaps as the sequence holds them, each in its own frame and scale; those bytes do not depend
on any registration. Plain numpy and bytes: the browser button and ``colonslam export`` both call
this, and viser is not needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonslam.errors import MapError
from colonslam.io.model import Sequence
from colonslam.io.ply import encode_points_ply
from colonslam.register.model import NodeRegistration, for_members
from colonslam.topo.map import TopologicalMap
from colonslam_explorer.state import palette_color

COLOR_MODES = ("image", "submap")
FRAMES = ("node", "submap")
NO_COLOR = (180, 180, 180)  # a submap whose points.ply has no colours


def node_cloud(sequence: Sequence, members: list[int], colors: str = "image",
               registration: NodeRegistration | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points float32 Nx3, colours uint8 Nx3, submap id int32 N) over the node's submaps.

    With a ``registration`` only its registered members are included, mapped into the node frame;
    without one every submap keeps its own coordinates.
    """
    if colors not in COLOR_MODES:
        raise ValueError(f"colors must be one of {COLOR_MODES}, got {colors!r}")
    points, rgb, ids = [], [], []
    for s in members:
        submap = sequence[s]
        if not submap.has_points:
            continue
        placement = registration.placement(s) if registration is not None else None
        if placement is not None and not placement.registered:
            continue
        n = len(submap.points)
        xyz = np.asarray(submap.points, np.float32).reshape(-1, 3)
        points.append(xyz if placement is None else placement.apply(xyz).astype(np.float32))
        if colors == "submap":
            rgb.append(np.tile(np.array(palette_color(s), np.uint8), (n, 1)))
        elif submap.colors is not None:
            rgb.append(np.asarray(submap.colors, np.uint8).reshape(-1, 3))
        else:
            rgb.append(np.tile(np.array(NO_COLOR, np.uint8), (n, 1)))
        ids.append(np.full(n, s, np.int32))
    if not points:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32)
    return np.concatenate(points), np.concatenate(rgb), np.concatenate(ids)


def frame_comments(registration: NodeRegistration, members: list[int]) -> list[str]:
    """The PLY header lines that say which frame the points are in and how each submap got there."""
    lines = [f"frame node: the frame of submap {registration.reference} (node {registration.node}); "
             f"x_node = scale * R @ x_submap + t, R row-major"]
    for s in members:
        p = registration.placement(s)
        if p.registered:
            numbers = " ".join(f"{v:.9g}" for v in p.rotation.ravel())
            shift = " ".join(f"{v:.9g}" for v in p.translation)
            via = f" via {p.via}" if p.via is not None else ""
            lines.append(f"submap {s} registered scale {p.scale:.9g} R {numbers} t {shift} "
                         f"inliers {p.inliers} residual {p.residual:.4g}{via}")
        else:
            lines.append(f"submap {s} not registered, left out (export with frame submap to get it): {p.note}")
    return lines


def node_ply_bytes(sequence: Sequence, members: list[int], colors: str = "image",
                   registration: NodeRegistration | None = None) -> bytes:
    """The node's PLY: in the node frame with ``registration``, else each submap in its own frame
    (exactly the bytes written before registration existed)."""
    points, rgb, ids = node_cloud(sequence, members, colors, registration)
    comments = frame_comments(registration, members) if registration is not None else None
    return encode_points_ply(points, rgb, {"submap": ids}, comments)


def export_registration(registrations: dict[int, NodeRegistration], members: list[int], frame: str
                        ) -> tuple[NodeRegistration | None, str]:
    """(the registration to export with, or None; a note when the node frame was asked for and is not there)."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    if frame == "submap":
        return None, ""
    found = for_members(registrations, members)
    if found is not None or len(members) < 2:
        return found, ""
    why = ("the map has no registration.json" if not registrations else
           "the map's registration.json was made for other members of this node")
    return None, f"{why}: written in each submap's own frame (run 'colonslam register MAP' for the node frame)"


def export_filename(node: int) -> str:
    """Built from the integer id alone: nothing the browser sends becomes part of a path."""
    return f"colonslam_node_{int(node):03d}.ply"


def check_node(tmap: TopologicalMap, node: int, where: Path | str) -> list[int]:
    if not 0 <= node < len(tmap.nodes):
        raise MapError(where, f"node {node} does not exist (the map has nodes 0-{len(tmap.nodes) - 1})")
    return tmap.nodes[node]
