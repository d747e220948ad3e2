"""Labelling places in the browser (``colonslam explore MAP --labels FILE --annotate``).

Pick a submap (its image in the 3D view, the list, or a node: its first unlabelled submap), look
at its keyframes above those of a candidate submap (by default an earlier submap of the node the
map put it in: the claim to confirm or reject), and say "same place", "new place" or "unsure".
Every click is written to the labels file at once (``annotate.LabelStore``) and recolours the
map: node colours, the false-localization list and P/R over the submaps labelled so far. All
browser tabs share this one state; another explorer writing the same file is noticed within a
second and its version is loaded (the last write wins).
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from colonslam_explorer.annotate import NEW, SAME, UNSURE, Act, Annotations, LabelStore, undo

if TYPE_CHECKING:
    from colonslam_explorer.app import Explorer

STATUS_WORDS = {SAME: "same place as others", NEW: "new place", UNSURE: "unsure", None: "not labelled"}
PREVIOUS, NEXT = "◀ unlabelled", "unlabelled ▶"
POLL_S = 1.0


def candidates_for(submap: int, nodes: list[list[int]], decision_candidates: list[dict], num_submaps: int
                   ) -> list[int]:
    """Submaps to compare with, most likely first: the earlier ones of its node (what the map
    claims), the submaps of the nodes the algorithm also considered, then every other one."""
    node_of = {s: n for n, members in enumerate(nodes) for s in members}
    own = [s for s in nodes[node_of[submap]] if s != submap] if submap in node_of else []
    own.sort(key=lambda s: (s > submap, abs(s - submap)))
    considered = [s for c in decision_candidates if isinstance(c, dict) and c.get("node") in range(len(nodes))
                  for s in nodes[c["node"]] if s != submap]
    rest = [s for s in range(num_submaps) if s != submap]
    ordered: list[int] = []
    for s in [*own, *considered, *rest]:
        if s not in ordered:
            ordered.append(s)
    return ordered


def next_unlabelled(annotations: Annotations, current: int | None, num_submaps: int, direction: int) -> int | None:
    todo = [s for s in range(num_submaps) if annotations.status(s) in (None, UNSURE)]
    if not todo:
        return None
    if current is None:
        return todo[0] if direction > 0 else todo[-1]
    later = [s for s in todo if (s > current if direction > 0 else s < current)]
    return (later[0] if direction > 0 else later[-1]) if later else (todo[0] if direction > 0 else todo[-1])


class Annotator:
    def __init__(self, explorer: Explorer, store: LabelStore, who: str, poll_s: float = POLL_S):
        self.ex, self.store, self.who = explorer, store, who
        self.num_submaps = len(explorer.data.sequence)
        self.annotations = store.load()
        self.history: list[Annotations] = []
        self.submap: int | None = None
        self._compared_for: int | None = None
        self._stop = threading.Event()
        gui, panel = explorer.server.gui, explorer.panel
        with explorer._lock:
            with gui.add_folder("Annotate", order=panel.order_after_node(0)):
                self.summary = gui.add_markdown("")
                self.pick = gui.add_dropdown("Submap", ["(none)"], hint="or click a submap's image in the 3D view")
                self.walk = gui.add_button_group("Go to", [PREVIOUS, NEXT])
                self.this_sheet = gui.add_image(self._blank(), label="this submap", format="jpeg")
                self.other = gui.add_dropdown("Compare with", ["(none)"])
                self.other_sheet = gui.add_image(self._blank(), label="candidate", format="jpeg")
                self.same = gui.add_button("Same place as the candidate", color="green", disabled=True)
                self.new = gui.add_button("New place", disabled=True)
                self.unsure = gui.add_button("Unsure", color="yellow", disabled=True)
                self.undo_button = gui.add_button("Undo", disabled=True)
        self._options: dict[str, int] = {}
        self._other_options: dict[str, int] = {}
        self._wire()
        explorer.on_select.append(self._node_selected)
        explorer.on_submap_click.append(lambda s, client: self.choose(s))
        self._publish()
        self._watcher = threading.Thread(target=self._watch, args=(poll_s,), daemon=True)
        self._watcher.start()

    @staticmethod
    def _blank():
        import numpy as np

        return np.full((8, 8, 3), 255, np.uint8)

    def _wire(self) -> None:
        def from_browser(handler):
            return lambda event: handler() if event.client is not None else None

        self.pick.on_update(from_browser(lambda: self.choose(self._options.get(self.pick.value))))
        self.other.on_update(from_browser(lambda: self._compare(self._other_options.get(self.other.value))))
        self.walk.on_click(lambda e: self.step(+1 if e.target.value == NEXT else -1))
        self.same.on_click(lambda e: self.label(SAME))
        self.new.on_click(lambda e: self.label(NEW))
        self.unsure.on_click(lambda e: self.label(UNSURE))
        self.undo_button.on_click(lambda e: self.undo())

    def stop(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------------------- actions
    def choose(self, submap: int | None) -> None:
        """Make ``submap`` the one being labelled (and select its node)."""
        with self.ex._lock:
            if submap is None or not 0 <= submap < self.num_submaps:
                return
            self.submap = submap
            node = self.ex.node_of_submap(submap)
            if node is not None and node != self.ex.selected:
                self.ex.select(node)
            self._refresh_submap()

    def step(self, direction: int) -> None:
        with self.ex._lock:
            target = next_unlabelled(self.annotations, self.submap, self.num_submaps, direction)
            if target is not None:
                self.choose(target)

    def label(self, choice: str) -> None:
        with self.ex._lock:
            if self.submap is None:
                return
            target = self._other_options.get(self.other.value) if choice == SAME else None
            if choice == SAME and target is None:
                return
            self._reload_if_changed()
            self.history.append(self.annotations)
            self.annotations = self.annotations.assign(self.submap, choice, target)
            self.store.save(self.annotations, Act(self.submap, choice, target, self.who))
            self._publish()

    def undo(self) -> None:
        with self.ex._lock:
            if not self.history:
                return
            self._reload_if_changed()
            self.annotations, self.history = undo(self.history, self.annotations)
            self.store.save(self.annotations, Act(self.submap if self.submap is not None else -1, "undo", None,
                                                  self.who))
            self._publish()

    # --------------------------------------------------------------------------- state
    def _reload_if_changed(self) -> bool:
        if not self.store.changed_on_disk():
            return False
        self.annotations = self.store.load()
        self.history.clear()  # the history was of a version that is gone
        return True

    def _watch(self, poll_s: float) -> None:
        while not self._stop.wait(poll_s):
            try:
                with self.ex._lock:
                    if self._reload_if_changed():
                        self._publish()
                        for client in self.ex.server.get_clients().values():
                            client.add_notification("Labels reloaded", f"{self.store.path.name} changed on disk",
                                                    auto_close_seconds=6.0)
            except Exception as exc:  # a broken file must not kill the watcher: say so, keep serving
                for client in self.ex.server.get_clients().values():
                    client.add_notification("Cannot reload labels", str(exc), auto_close_seconds=8.0, color="red")

    def _publish(self) -> None:
        """Everything that follows from the annotations: colours, P/R, the panel."""
        a = self.annotations
        self.ex.set_labels(a.labels(), a.labelled)
        self.summary.content = (f"**{len(a.labelled)}** of {self.num_submaps} submaps labelled in "
                                f"{len(a.places)} place{'s' if len(a.places) != 1 else ''} · {len(a.unsure)} unsure  \n"
                                f"_saved to {self.store.path.name} after every click_")
        options = {f"submap {s} · {STATUS_WORDS[a.status(s)]}": s for s in range(self.num_submaps)}
        self._options = options
        labels = ["(none)", *options]
        if tuple(self.pick.options) != tuple(labels):
            self.pick.options = labels
        self.undo_button.disabled = not self.history
        self._refresh_submap()

    def _refresh_submap(self) -> None:
        s = self.submap
        for button in (self.same, self.new, self.unsure):
            button.disabled = s is None
        if s is None:
            return
        value = next(label for label, v in self._options.items() if v == s)
        if self.pick.value != value:
            self.pick.value = value
        decision = self.ex.data.decision_of.get(s)
        order = candidates_for(s, self.ex.view.nodes, decision.candidates if decision else [], self.num_submaps)
        node_of = self.ex.nodes_by_submap()
        self._other_options = {f"submap {o} (node {node_of.get(o, '–')}) · {STATUS_WORDS[self.annotations.status(o)]}": o
                               for o in order}
        other_labels = list(self._other_options) or ["(none)"]
        if tuple(self.other.options) != tuple(other_labels):
            self.other.options = other_labels
        place = self.annotations.place_of(s)
        preferred = next((o for o in order if place and o in place), order[0] if order else None)
        current = self._other_options.get(self.other.value)
        if current is None or current == s or self._compared_for != s:
            current = preferred  # a new submap starts from its own most likely candidate
        self._compared_for = s
        self.other.value = next(label for label, v in self._other_options.items() if v == current)
        self.this_sheet.image = self.ex.submap_sheet(s)
        last = self.store.who_labelled().get(s)
        said = (f" (by {last.get('who') or '?'}, {str(last.get('when', ''))[:16].replace('T', ' ')})"
                if last and self.annotations.status(s) is not None else "")
        self.this_sheet.label = f"submap {s} · {STATUS_WORDS[self.annotations.status(s)]}{said}"
        self._compare(current)

    def _compare(self, other: int | None) -> None:
        with self.ex._lock:
            if other is None:
                return
            self.other_sheet.image = self.ex.submap_sheet(other)
            self.other_sheet.label = f"candidate: submap {other}"
            self.same.label = f"Same place as submap {other}"

    def _node_selected(self, node: int | None) -> None:
        """Selecting a node proposes its first submap still to label (else keeps the current one)."""
        if node is None or (self.submap is not None and self.ex.node_of_submap(self.submap) == node):
            return
        members = self.ex.view.nodes[node]
        todo = [s for s in members if self.annotations.status(s) in (None, UNSURE)]
        self.submap = (todo or members)[0]
        self._refresh_submap()

