"""Correcting the map in the browser (``colonslam explore MAP --correct``): move, split, merge.

Each correction is an explicit decision (``colonslam.topo.corrections``): who made it, when, why
(an optional note) and what it overrode. After every correction the corrected map is saved, as a
whole and atomically, as a new map version in its own folder next to the original (by default
``<map>-corrected``), which is never modified; ``colonslam evaluate`` and ``colonslam export``
read that folder like any map. The replay slider shows the corrections after the decisions.
"""

from __future__ import annotations

import copy
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

from colonslam.errors import MapError
from colonslam.topo.corrections import Correction, describe
from colonslam.topo.map import TopologicalMap, corrected, load_map, save_map

if TYPE_CHECKING:
    from colonslam_explorer.app import Explorer
    from colonslam_explorer.client import ClientSession

NEW_NODE = "a new node"


def default_output(map_dir: Path, tmap: TopologicalMap) -> Path:
    """A map that already holds corrections is corrected in place; an algorithm's map, beside it."""
    return map_dir if tmap.corrections else map_dir.with_name(map_dir.name + "-corrected")


def check_output(out: Path, map_dir: Path, tmap: TopologicalMap) -> None:
    """Refuse before serving: never the algorithm's own map, never someone else's folder."""
    if out.resolve() == map_dir.resolve():
        if not tmap.corrections:
            raise MapError(out, "is the algorithm's map, which corrections never modify; "
                                "choose another folder with --corrections-out")
        return
    if out.exists():
        if (out / "map.json").is_file():
            raise MapError(out, "already holds a map (corrections made earlier?): open it with "
                                "'colonslam explore' to continue correcting, or choose another --corrections-out")
        if not out.is_dir() or any(out.iterdir()):
            raise MapError(out, "exists and is not an empty folder; choose another --corrections-out")
    if not out.parent.is_dir():
        raise MapError(out, f"its folder {out.parent} does not exist")


def what_placed(submap: int, explorer: Explorer, corrections: list[Correction]) -> dict:
    """The record of what a new correction overrides for ``submap``."""
    for index in range(len(corrections) - 1, -1, -1):
        if submap in corrections[index].submaps:
            c = corrections[index]
            return {"submap": submap, "correction": index + 1, "who": c.who, "when": c.when}
    d = explorer.data.decision_of.get(submap)
    if d is None:
        return {"submap": submap}
    return {"submap": submap, "decision_node": d.node, "trigger": d.trigger, "score_l": d.score_l,
            "lg_matches": d.lg_matches}


class Corrector:
    """The shared part: the corrections, saved as one new map version. Each tab gets its own
    ``CorrectPanel`` (its node's tick boxes, the target, the note)."""

    def __init__(self, explorer: Explorer, map_dir: Path, out: Path, who: str):
        self.ex, self.map_dir, self.out, self.who = explorer, Path(map_dir), Path(out), who
        self.panels: dict[int, CorrectPanel] = {}
        explorer.add_extension(self._attach)

    def _attach(self, session: ClientSession) -> None:
        key = id(session)
        self.panels[key] = CorrectPanel(self, session)
        session.on_close.append(lambda: self.panels.pop(key, None))

    def apply(self, correction: Correction, note: str = "", by: ClientSession | None = None) -> Correction | None:
        """Record who/when/why and what it overrides, check it fits, save, show the result everywhere."""
        with self.ex.lock:
            c = copy.copy(correction)
            c.who, c.when = self.who, datetime.now(timezone.utc).isoformat(timespec="seconds")
            c.note = note.strip()[:500]
            c.overrides = [what_placed(s, self.ex, self.ex.corrections) for s in c.submaps]
            corrections = [*self.ex.corrections, c]
            try:
                self._save(corrections)
            except ValueError as exc:  # does not fit (e.g. a stale page): say so, change nothing
                self.ex.notify("Correction refused", str(exc), "red")
                return None
            self.ex.set_corrections(corrections, follow_submap=c.submaps[0], by=by)
            where = {s: n for n, m in enumerate(self.ex.replay_at(None).nodes) for s in m}
            self.ex.notify("Map corrected", f"{describe(c, where)}; saved in {self.out.name}", "green")
            return c

    def undo(self) -> None:
        with self.ex.lock:
            if not self.ex.corrections:
                return
            corrections = self.ex.corrections[:-1]
            self._save(corrections)
            self.ex.set_corrections(corrections)

    def _save(self, corrections: list[Correction]) -> None:
        original = self.ex.data.tmap
        tmap = corrected(self.ex.decisions, corrections, config=original.config)
        tmap.sequence_root, tmap.created = original.sequence_root, original.created
        tmap.derived_from = original.derived_from or self.map_dir
        save_map(tmap, self.out)
        load_map(self.out)  # what evaluate and export will read: it must load


class CorrectPanel:
    """One tab's "Correct the map" folder, acting on that tab's selected node."""

    def __init__(self, corrector: Corrector, session: ClientSession):
        self.co, self.session = corrector, session
        self.boxes: dict[int, object] = {}
        self._shown: tuple | None = None
        gui = session.gui
        with corrector.ex.lock:
            with gui.add_folder("Correct the map", order=session.panel.order_after_node(1)) as self.folder:
                self.summary = gui.add_markdown("")
                self.choice_note = gui.add_markdown("_select a node, tick its submaps_")
                self.box_folder = gui.add_folder("Submaps of the node")
                self.target = gui.add_dropdown("Into node", [NEW_NODE])
                self.reason = gui.add_text("Why (optional)", "")
                self.move = gui.add_button("Move ticked submaps", disabled=True)
                self.split = gui.add_button("Split ticked off into a new node", disabled=True)
                self.merge = gui.add_button("Merge this node into", disabled=True)
                self.undo_button = gui.add_button("Undo last correction", disabled=not corrector.ex.corrections)
            self._targets: dict[str, int | None] = {NEW_NODE: None}
            self.move.on_click(lambda e: self.move_ticked())
            self.split.on_click(lambda e: self.split_ticked())
            self.merge.on_click(lambda e: self.merge_node())
            self.undo_button.on_click(lambda e: corrector.undo())
            session.on_select.append(lambda node: self._node_changed())
            session.on_view.append(self._summarise)
            session.on_view.append(self._node_changed)
            self._summarise()
            self._node_changed()

    # ------------------------------------------------------------------------- actions
    def ticked(self) -> list[int]:
        return [s for s, box in self.boxes.items() if box.value]

    def target_submap(self) -> tuple[bool, int | None]:
        """(a node was chosen, a submap of it or None for a new node)."""
        label = self.target.value
        if label not in self._targets:
            return False, None
        node = self._targets[label]
        return True, None if node is None else self.session.view.nodes[node][0]

    def _apply(self, correction: Correction) -> Correction | None:
        c = self.co.apply(correction, self.reason.value, by=self.session)
        if c is not None:
            self.reason.value = ""
        return c

    def move_ticked(self) -> Correction | None:
        with self.co.ex.lock:
            submaps, (chosen, target) = self.ticked(), self.target_submap()
            if not submaps or not chosen:
                return None
            kind = "split" if target is None and len(submaps) < len(self._members()) else "move"
            return self._apply(Correction(kind, submaps, target=target))

    def split_ticked(self) -> Correction | None:
        with self.co.ex.lock:
            submaps = self.ticked()
            if not submaps or len(submaps) == len(self._members()):
                return None
            return self._apply(Correction("split", submaps))

    def merge_node(self) -> Correction | None:
        with self.co.ex.lock:
            chosen, target = self.target_submap()
            if self.session.selected is None or not chosen or target is None:
                return None
            return self._apply(Correction("merge", list(self._members()), target=target))

    # --------------------------------------------------------------------------- panel
    def _members(self) -> list[int]:
        return [] if self.session.selected is None else self.session.view.nodes[self.session.selected]

    def _summarise(self) -> None:
        corrections = self.co.ex.corrections
        n = len(corrections)
        last = f"  \nlast: {describe(corrections[-1], self.session.nodes_by_submap())}" if n else ""
        self.summary.content = (f"**{n}** correction{'s' if n != 1 else ''}, saved in `{self.co.out.name}/` "
                                f"(a new map version; `{self.co.map_dir.name}/` is never changed){last}")
        self.undo_button.disabled = n == 0

    def _node_changed(self) -> None:
        """Tick boxes for this tab's selected node's submaps; the other nodes as targets."""
        with self.co.ex.lock:
            session = self.session
            node, members = session.selected, self._members()
            at_end = session.view.k == session.ex.total_steps
            shown = (node, tuple(members), tuple(len(m) for m in session.view.nodes), at_end)
            if shown == self._shown:
                return
            self._shown = shown
            for box in self.boxes.values():
                box.remove()
            self.boxes = {}
            with self.box_folder:
                for s in members:
                    self.boxes[s] = session.gui.add_checkbox(f"submap {s}", False)
            self._targets = {NEW_NODE: None}
            for n, m in enumerate(session.view.nodes):
                if n != node:
                    self._targets[f"Node {n} · {len(m)} submap{'s' if len(m) != 1 else ''}"] = n
            labels = list(self._targets)
            if tuple(self.target.options) != tuple(labels):
                self.target.options = labels
            if self.target.value not in self._targets:
                self.target.value = NEW_NODE
            for button in (self.move, self.split, self.merge):
                button.disabled = node is None or not at_end
            self.choice_note.content = ("_select a node, tick its submaps_" if node is None else
                                        f"node {node}: tick submaps to move or split off, or merge the whole node"
                                        if at_end else "_move the replay slider to the end to correct_")
