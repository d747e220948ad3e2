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
        """Everything that follows from the map and its labels (also a grown map's, in ``colonslam live``).

        The loaded map is the view at the end of the replay; only a corrected map needs the
        algorithm's own map replayed apart (its nodes anchor the layout)."""
        self.data = data
        self.decisions = list(data.tmap.decisions)
        self.corrections: list[Correction] = list(data.tmap.corrections)
        base = replay(self.decisions) if self.corrections else data.tmap
        self.base_positions = node_layout(len(base.nodes), base.edges)
        self.layout = AnchoredLayout.of(base.nodes, self.base_positions)
        self.order = [d.submap for d in self.decisions]
        self.chain_positions = chain_positions(len(self.order), self.base_positions)
        self.labels: CovisibilityLabels | None = data.labels
        self.registrations: dict[int, NodeRegistration] = data.registrations
        self._replays: dict[tuple[int, int], state.ReplayView] = {
            (self.total_steps, len(self.corrections)): state.final_view(data.tmap)}
        self._evaluations: dict[tuple, tuple[Evaluation | None, Evaluation | None]] = {}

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
        labels file as it is); both through ``evaluate_nodes``, the evaluation's own rule. Kept per
        set of nodes until the labels change, so tabs on the same view share one; the loaded map's
        is the data's own (``ExplorerData.evaluation``)."""
        key = tuple(tuple(m) for m in nodes)
        if key not in self._evaluations:
            whole = self.labels is self.data.labels and nodes == self.data.tmap.nodes and all(nodes)
            everything = self.data.evaluation if whole else None
            if self.labelled is None:
                shown = everything if whole else state.evaluate_view(nodes, self.labels)
                on_file = None
            else:
                shown = state.evaluate_view(nodes, self.labels, self.labelled)
                on_file = None if self.labels is None else (
                    everything if whole else evaluate_nodes([m for m in nodes if m], self.labels))
            self._evaluations[key] = (shown, on_file)
        return self._evaluations[key]

    def _labels_changed(self, labels: CovisibilityLabels | None, labelled: set[int] | None) -> None:
        self.labels, self.labelled = labels, labelled
        self._evaluations.clear()

    def registration_for(self, members: list[int]) -> tuple[NodeRegistration | None, str]:
        return registration_for(self.registrations, members, self.data.registration_note)

    def _set_corrections(self, corrections: list[Correction]) -> None:
        self.corrections = list(corrections)
        self._replays.clear()
