"""The map every tab of the explorer shares, and what follows from it (no viser handles here).

The decisions and corrections, the labels (possibly being annotated), the registration, where
the nodes sit, the image caches and one lock. A tab's ``client.ClientSession`` reads it; the
``app.Explorer`` that serves the tabs is one of these and tells each session when it changed.
"""

from __future__ import annotations

import threading

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.register.model import NodeRegistration
from colonslam.topo.corrections import Correction
from colonslam.topo.map import replay
from colonslam_explorer import state
from colonslam_explorer.data import ExplorerData
from colonslam_explorer.frames import registration_for
from colonslam_explorer.layout import AnchoredLayout, chain_positions, node_layout
from colonslam_explorer.thumbs import ThumbnailCache


class SharedMap:
    def __init__(self, data: ExplorerData, thumbs: ThumbnailCache | None = None, labelled: set[int] | None = None):
        self.thumbs = thumbs or ThumbnailCache()
        self.cards = ThumbnailCache(capacity=64, width=480)  # one large image per submap without poses
        self.lock = threading.RLock()
        self.labelled = labelled  # annotation in progress: P/R over these submaps only
        self._take(data)

    def _take(self, data: ExplorerData) -> None:
        """Everything that follows from the map and its labels (also a grown map's, in ``colonslam live``)."""
        self.data = data
        self.decisions = list(data.tmap.decisions)
        self.corrections: list[Correction] = list(data.tmap.corrections)
        base = replay(self.decisions)  # the algorithm's map: node positions stay where its nodes were
        self.base_positions = node_layout(len(base.nodes), base.edges)
        self.layout = AnchoredLayout.of(base.nodes, self.base_positions)
        self.order = [d.submap for d in self.decisions]
        self.chain_positions = chain_positions(len(self.order), self.base_positions)
        self.labels: CovisibilityLabels | None = data.labels
        self.registrations: dict[int, NodeRegistration] = data.registrations
        self._replays: dict[tuple[int, int], state.ReplayView] = {}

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

    def _set_corrections(self, corrections: list[Correction]) -> None:
        self.corrections = list(corrections)
        self._replays.clear()
