"""A node's point cloud as one PLY: its submaps merged, each point tagged with its submap id.

Submaps share no frame (each its own monocular scale), so points keep the coordinates of their
own submap; the ``submap`` attribute lets a user split them again or register them. Plain numpy
and bytes: the browser button and ``colonslam export`` both call this, and viser is not needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonslam.errors import MapError
from colonslam.io.model import Sequence
from colonslam.io.ply import encode_points_ply
from colonslam.topo.map import TopologicalMap
from colonslam_explorer.state import palette_color

COLOR_MODES = ("image", "submap")
NO_COLOR = (180, 180, 180)  # a submap whose points.ply has no colours


def node_cloud(sequence: Sequence, members: list[int], colors: str = "image"
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points float32 Nx3, colours uint8 Nx3, submap id int32 N) over the node's submaps."""
    if colors not in COLOR_MODES:
        raise ValueError(f"colors must be one of {COLOR_MODES}, got {colors!r}")
    points, rgb, ids = [], [], []
    for s in members:
        submap = sequence[s]
        if not submap.has_points:
            continue
        n = len(submap.points)
        points.append(np.asarray(submap.points, np.float32).reshape(-1, 3))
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


def node_ply_bytes(sequence: Sequence, members: list[int], colors: str = "image") -> bytes:
    points, rgb, ids = node_cloud(sequence, members, colors)
    return encode_points_ply(points, rgb, {"submap": ids})


def export_filename(node: int) -> str:
    """Built from the integer id alone: nothing the browser sends becomes part of a path."""
    return f"colonslam_node_{int(node):03d}.ply"


def check_node(tmap: TopologicalMap, node: int, where: Path | str) -> list[int]:
    if not 0 <= node < len(tmap.nodes):
        raise MapError(where, f"node {node} does not exist (the map has nodes 0-{len(tmap.nodes) - 1})")
    return tmap.nodes[node]
