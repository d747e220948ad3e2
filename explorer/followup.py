"""A second exploration over the map (``colonslam explore MAP --localization DIR``).

``colonslam localize`` places each submap of a later exploration of the same colon in a node of
the map, or finds none (lost). This overlay replays that walk over the graph with its own
slider: cyan cages on the nodes revisited so far, a cyan path from node to node, a pin where the
endoscope is; a selected node also shows the follow-up's keyframes that were localized in it,
beside the first exploration's. The localization must have been made on this very map.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from colonslam.errors import ColonSLAMError, MapError
from colonslam.io.model import Sequence
from colonslam.io.sequence import read_sequence
from colonslam.topo.map import Decision
from colonslam.topo.reuse import load_localization
from colonslam_explorer import facts, state
from colonslam_explorer.thumbs import contact_sheet, sample_keyframes

if TYPE_CHECKING:
    from colonslam_explorer.app import Explorer
    from colonslam_explorer.client import ClientSession

CYAN = (6, 182, 212)


@dataclass
class FollowUp:
    decisions: list[Decision]
    sequence_name: str
    sequence: Sequence | None  # None when its folder cannot be read: no follow-up images then
    note: str = ""


def load_followup(loc_dir: str | Path, map_dir: str | Path, num_nodes: int) -> FollowUp:
    """The localization in ``loc_dir``, checked to belong to the map in ``map_dir``."""
    loc_dir, map_dir = Path(loc_dir), Path(map_dir)
    data, decisions = load_localization(loc_dir)
    where = loc_dir / "localization.json" if loc_dir.is_dir() else loc_dir
    made_on = (where.parent / str(data.get("map", ""))).resolve()
    if made_on != map_dir.resolve():
        raise MapError(where, f"is a localization in another map ({made_on}), not in {map_dir.resolve()}")
    for d in decisions:
        if d.node is not None and not 0 <= d.node < num_nodes:
            raise MapError(where, f"submap {d.submap} was localized in node {d.node}, but the map has "
                                  f"{num_nodes} nodes (was the map rebuilt or corrected since?)")
    root = (where.parent / str(data.get("sequence", ""))).resolve()
    try:
        sequence, note = read_sequence(root), ""
    except ColonSLAMError as exc:
        sequence, note = None, f"follow-up images unavailable ({exc.reason})"
    if sequence is not None and any(d.submap >= len(sequence) for d in decisions):
        raise MapError(where, f"names submaps beyond those of its sequence {root} ({len(sequence)} submaps)")
    return FollowUp(decisions=decisions, sequence_name=root.name, sequence=sequence, note=note)


@dataclass(frozen=True)
class Walk:
    """The follow-up after its first ``k`` submaps."""

    k: int
    visits: dict[int, int]  # node -> number of follow-up submaps localized in it
    path: list[tuple[int, int]]  # consecutive localized submaps' nodes (a move through the map)
    position: int | None
    lost: int  # submaps not localized so far
    last: Decision | None


def walk(decisions: list[Decision], k: int | None = None) -> Walk:
    k = len(decisions) if k is None else state.clamp_step(k, len(decisions))
    visits: dict[int, int] = {}
    path, position, lost = [], None, 0
    for d in decisions[:k]:
        if d.node is None:
            lost += 1
            continue
        visits[d.node] = visits.get(d.node, 0) + 1
        if position is not None and position != d.node:
            path.append((position, d.node))
        position = d.node
    return Walk(k=k, visits=visits, path=path, position=position, lost=lost, last=decisions[k - 1] if k else None)


def caption(w: Walk) -> str:
    if w.last is None:
        return "_before the second exploration_"
    d = w.last
    how = facts.describe_decision(d)
    if d.node is None:
        return f"follow-up submap {d.submap} → **lost**" + (f" (best score_L {d.score_l:.3f})" if d.score_l else "")
    return f"follow-up submap {d.submap} → node {d.node}: {how}"


class FollowUpOverlay:
    """The second exploration in every tab: each tab its own follow-up slider and drawing."""

    def __init__(self, explorer: Explorer, followup: FollowUp):
        self.ex, self.f = explorer, followup
        self.panels: dict[int, FollowUpPanel] = {}
        explorer.add_extension(self._attach)

    def _attach(self, session: ClientSession) -> None:
        key = id(session)
        self.panels[key] = FollowUpPanel(self.ex, self.f, session)
        session.on_close.append(lambda: self.panels.pop(key, None))


class FollowUpPanel:
    def __init__(self, explorer: Explorer, followup: FollowUp, session: ClientSession):
        self.ex, self.f, self.session = explorer, followup, session
        gui, n = session.gui, len(followup.decisions)
        self.handles: list = []
        self.scene = session.scene
        with explorer.lock:
            with gui.add_folder("Second exploration", order=session.panel.order_after_node(2)):
                self.summary = gui.add_markdown("")
                self.slider = gui.add_slider("Follow-up after", min=0, max=n, step=1, initial_value=n,
                                             hint="the second exploration after k of its submaps")
                self.caption = gui.add_markdown("")
                self.show = gui.add_checkbox("Show on the graph", True)
                self.table = gui.add_markdown(self._table())
            self.slider.on_update(lambda e: self._slider_changed() if e.client is not None else None)
            self.show.on_update(lambda e: self.refresh())
            session.on_view.append(self.refresh)
            session.extra_sheets.append(self.sheets)
            self.refresh()

    def _table(self) -> str:
        rows = ["| follow-up submap | node | how |", "|---|---|---|"]
        for d in self.f.decisions:
            rows.append(f"| {d.submap} | {'**lost**' if d.node is None else d.node} | {facts.describe_decision(d)} |")
        return "\n".join(rows)

    def _slider_changed(self) -> None:
        with self.ex.lock:
            k = state.clamp_step(self.slider.value, len(self.f.decisions))
            if self.slider.value != k:
                self.slider.value = k
            self.refresh()
            self.session.redraw_detail()  # the gallery shows the follow-up's submaps up to the slider

    def current(self) -> Walk:
        return walk(self.f.decisions, state.clamp_step(self.slider.value, len(self.f.decisions)))

    def _at_end(self) -> bool:
        return self.session.view.k == self.ex.total_steps

    def refresh(self) -> None:
        with self.ex.lock:
            for handle in self.handles:
                handle.remove()
            self.handles = []
            w = self.current()
            revisited = sorted(w.visits)
            n = len(self.f.decisions)
            self.summary.content = (
                f"**{self.f.sequence_name}**: {w.k - w.lost} of {w.k} submaps localized, {w.lost} lost"
                + (f" (after {w.k} of its {n} submaps)" if w.k < n else "")
                + f"  \nrevisited nodes: {', '.join(map(str, revisited)) or 'none'}"
                + (f"  \n_{self.f.note}_" if self.f.note else ""))
            self.caption.content = caption(w)
            if not self._at_end():
                self.caption.content += "  \n_move the map's replay slider to the end to see it on the graph_"
            if not (self.show.value and self._at_end()):
                return
            self._draw(w)

    def _draw(self, w: Walk) -> None:
        positions, looks = self.session.positions, self.session.graph.looks
        for node, count in w.visits.items():
            radius = looks[node].radius if node in looks else 0.3
            self.handles.append(self.scene.add_icosphere(
                f"/followup/visit_{node}", radius=1.0, subdivisions=1, color=CYAN, wireframe=True,
                position=positions[node], scale=radius * 1.75))
            self.handles.append(self.scene.add_label(
                f"/followup/count_{node}", f"↺{count}", position=positions[node] - np.array([0, 0, radius * 1.9]),
                anchor="top-center", font_screen_scale=0.7))
        if w.path:
            lift = np.array([0, 0, 0.08])  # beside the grey traversability edges, not on them
            segments = np.stack([positions[[a for a, _ in w.path]] + lift, positions[[b for _, b in w.path]] + lift],
                                axis=1)
            self.handles.append(self.scene.add_line_segments("/followup/path", segments, CYAN, thickness=3.0,
                                                             thickness_units="screen"))
        if w.position is not None:
            top = positions[w.position] + np.array([0, 0, looks[w.position].radius * 2.2 + 0.15])
            self.handles.append(self.scene.add_icosphere("/followup/pin", radius=0.09, color=CYAN, position=top))

    def sheets(self, node: int) -> list[tuple[str, np.ndarray]]:
        """The follow-up's submaps localized in ``node`` (up to the slider), for the gallery."""
        if self.f.sequence is None or not self._at_end():
            return []
        w = self.current()
        out = []
        for d in self.f.decisions[:w.k]:
            if d.node != node:
                continue
            submap = self.f.sequence[d.submap]
            thumbs = [self.ex.thumbs.get(kf) for kf in sample_keyframes(submap, 6)]
            out.append((f"follow-up {self.f.sequence_name} submap {d.submap} · frames "
                        f"{submap.frame_range[0]}–{submap.frame_range[1]} · {facts.describe_decision(d)}",
                        contact_sheet(thumbs, CYAN)))
        return out
