"""The metric SLAM's linear chain beside the graph (the comparison of the paper's Fig. 3), per tab."""

from __future__ import annotations

import numpy as np
import viser

from colonslam_explorer.scene import CHAIN_COLOR, SELECTED_COLOR, _segments
from colonslam_explorer.state import palette_color


class ChainScene:
    """The metric SLAM's linear chain: submaps in processing order, coloured by the node they joined."""

    def __init__(self, scene: viser.SceneApi, chain: np.ndarray, order: list[int], node_of: dict[int, int],
                 visible: bool = False):
        self.scene, self.chain, self.order, self.node_of = scene, chain, order, node_of
        self.index_of = {s: i for i, s in enumerate(order)}
        self.visible = visible
        self.handles: list = []
        self.links = None
        self.k = len(order)
        self._draw()

    def _draw(self) -> None:
        for handle in self.handles:
            handle.remove()
        self.handles = []
        k = self.k
        if k == 0:
            return
        colors = np.array([palette_color(self.node_of.get(s, 0)) for s in self.order[:k]], np.uint8)
        self.handles.append(self.scene.add_point_cloud(
            "/chain/submaps", self.chain[:k].astype(np.float32), colors, point_size=0.3,
            point_shape="circle", precision="float32", visible=self.visible))
        if k > 1:
            pairs = [(i, i + 1) for i in range(k - 1)]
            self.handles.append(self.scene.add_line_segments(
                "/chain/links", _segments(self.chain, pairs), CHAIN_COLOR, thickness=1.5,
                thickness_units="screen", visible=self.visible))
        self.handles.append(self.scene.add_label(
            "/chain/title", f"metric SLAM: {k} submaps in time order", position=self.chain[0] + [0, 0, 0.4],
            anchor="bottom-left", visible=self.visible))

    def set_k(self, k: int, node_of: dict[int, int] | None = None) -> None:
        """Show the first ``k`` submaps, coloured by the node each is in (corrections move them)."""
        k = min(k, len(self.order))
        if k != self.k or (node_of is not None and node_of != self.node_of):
            self.k = k
            self.node_of = dict(node_of) if node_of is not None else self.node_of
            self._draw()

    def show(self, visible: bool) -> None:
        self.visible = visible
        for handle in self.handles:
            handle.visible = visible
        if self.links is not None:
            self.links.visible = visible

    def link(self, submaps: list[int], node_position: np.ndarray | None) -> None:
        """Lines from the selected node's submaps in the chain to the node (the Fig. 3 view)."""
        if self.links is not None:
            self.links.remove()
            self.links = None
        shown = [self.index_of[s] for s in submaps if self.index_of.get(s, self.k) < self.k]
        if node_position is None or not shown:
            return
        segments = np.stack([self.chain[shown], np.repeat(node_position[None], len(shown), 0)], axis=1)
        self.links = self.scene.add_line_segments("/chain/selected_links", segments, SELECTED_COLOR,
                                                  thickness=1.0, thickness_units="screen",
                                                  visible=self.visible)
