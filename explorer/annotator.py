"""Labelling places in the browser (``colonslam explore MAP --labels FILE --annotate``).

Pick a submap (its image in the 3D view, the list, or a node: its first unlabelled submap), look
at its keyframes above those of a candidate submap (by default an earlier submap of the node the
map put it in: the claim to confirm or reject), and say "same place", "new place" or "unsure".
Every click is written to the labels file at once (``annotate.LabelStore``) and recolours the
map in every tab: node colours, the false-localization list and P/R over the submaps labelled so
far. Each tab picks and compares on its own; the labels file is one for all of them. Another
explorer writing the same file is noticed within a second and its version is loaded (the last
write wins).
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

from colonslam_explorer.annotate import NEW, SAME, UNSURE, Act, Annotations, LabelStore, undo

if TYPE_CHECKING:
    from colonslam_explorer.app import Explorer
    from colonslam_explorer.client import ClientSession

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
    """The shared part of labelling: the labels on disk, the clicks' history, the file watcher.
    Each tab gets its own ``AnnotatePanel`` (which submap it is labelling, against which candidate);
    a click in any tab writes the one labels file and recolours every tab."""

    def __init__(self, explorer: Explorer, store: LabelStore, who: str, poll_s: float = POLL_S):
        self.ex, self.store, self.who = explorer, store, who
        self.num_submaps = len(explorer.data.sequence)
        self.annotations = store.load()
        self.history: list[Annotations] = []
        self.panels: dict[int, AnnotatePanel] = {}
        self._stop = threading.Event()
        explorer.add_extension(self._attach)
        self._publish()
        self._watcher = threading.Thread(target=self._watch, args=(poll_s,), daemon=True)
        self._watcher.start()

    def _attach(self, session: ClientSession) -> None:
        key = id(session)
        self.panels[key] = AnnotatePanel(self, session)
        session.on_close.append(lambda: self.panels.pop(key, None))

    def stop(self) -> None:
        self._stop.set()

    @property
    def submap(self) -> int | None:
        """The submap the most recently active tab is labelling (tests and scripts with one tab)."""
        chosen = [p for p in self.panels.values() if p.submap is not None]
        return max(chosen, key=lambda p: p.touched).submap if chosen else None

    # ------------------------------------------------------------------------- actions
    def label(self, submap: int, choice: str, target: int | None = None) -> None:
        with self.ex.lock:
            if choice == SAME and target is None:
                return
            self._reload_if_changed()
            self.history.append(self.annotations)
            self.annotations = self.annotations.assign(submap, choice, target)
            self.store.save(self.annotations, Act(submap, choice, target, self.who))
            self._publish()

    def undo(self, submap: int | None = None) -> None:
        with self.ex.lock:
            if not self.history:
                return
            self._reload_if_changed()
            self.annotations, self.history = undo(self.history, self.annotations)
            self.store.save(self.annotations, Act(submap if submap is not None else -1, "undo", None, self.who))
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
                with self.ex.lock:
                    if self._reload_if_changed():
                        self._publish()
                        self.ex.notify("Labels reloaded", f"{self.store.path.name} changed on disk")
            except Exception as exc:  # a broken file must not kill the watcher: say so, keep serving
                self.ex.notify("Cannot reload labels", str(exc), color="red")

    def _publish(self) -> None:
        """Everything that follows from the annotations: colours and P/R in every tab, each panel."""
        a = self.annotations
        self.ex.set_labels(a.labels(), a.labelled)
        for panel in list(self.panels.values()):
            panel.publish()


class AnnotatePanel:
    """One tab's Annotate folder: the submap it labels, the candidate it compares with, the buttons."""

    def __init__(self, annotator: Annotator, session: ClientSession):
        self.an, self.session = annotator, session
        self.submap: int | None = None
        self.touched = 0.0
        self._compared_for: int | None = None
        gui = session.gui
        with annotator.ex.lock:
            with gui.add_folder("Annotate", order=session.panel.order_after_node(0)):
                self.summary = gui.add_markdown("")
                self.pick = gui.add_dropdown("Submap", ["(none)"], hint="or click a submap's image in the 3D view")
                self.walk = gui.add_button_group("Go to", [PREVIOUS, NEXT])
                self.this_sheet = gui.add_image(_blank(), label="this submap", format="jpeg")
                self.other = gui.add_dropdown("Compare with", ["(none)"])
                self.other_sheet = gui.add_image(_blank(), label="candidate", format="jpeg")
                self.same = gui.add_button("Same place as the candidate", color="green", disabled=True)
                self.new = gui.add_button("New place", disabled=True)
                self.unsure = gui.add_button("Unsure", color="yellow", disabled=True)
                self.undo_button = gui.add_button("Undo", disabled=True)
            self._options: dict[str, int] = {}
            self._other_options: dict[str, int] = {}
            self._wire()
            session.on_select.append(self._node_selected)
            session.on_submap_click.append(lambda s, client: self.choose(s))
            self.publish()

    def _wire(self) -> None:
        def from_browser(handler):
            return lambda event: handler() if event.client is not None else None

        self.pick.on_update(from_browser(lambda: self.choose(self._options.get(self.pick.value))))
        self.other.on_update(from_browser(lambda: self._compare(self._other_options.get(self.other.value))))
        self.walk.on_click(lambda e: self.step(+1 if e.target.value == NEXT else -1))
        self.same.on_click(lambda e: self.label(SAME))
        self.new.on_click(lambda e: self.label(NEW))
        self.unsure.on_click(lambda e: self.label(UNSURE))
        self.undo_button.on_click(lambda e: self.an.undo(self.submap))

    def choose(self, submap: int | None) -> None:
        """Make ``submap`` the one this tab labels (and select its node in this tab)."""
        with self.an.ex.lock:
            if submap is None or not 0 <= submap < self.an.num_submaps:
                return
            self.submap, self.touched = submap, time.monotonic()
            node = self.session.node_of_submap(submap)
            if node is not None and node != self.session.selected:
                self.session.select(node)
            self._refresh_submap()

    def step(self, direction: int) -> None:
        with self.an.ex.lock:
            target = next_unlabelled(self.an.annotations, self.submap, self.an.num_submaps, direction)
            if target is not None:
                self.choose(target)

    def label(self, choice: str) -> None:
        with self.an.ex.lock:
            if self.submap is None:
                return
            target = self._other_options.get(self.other.value) if choice == SAME else None
            self.touched = time.monotonic()
            self.an.label(self.submap, choice, target)

    def publish(self) -> None:
        a, n = self.an.annotations, self.an.num_submaps
        self.summary.content = (f"**{len(a.labelled)}** of {n} submaps labelled in "
                                f"{len(a.places)} place{'s' if len(a.places) != 1 else ''} · {len(a.unsure)} unsure  \n"
                                f"_saved to {self.an.store.path.name} after every click_")
        options = {f"submap {s} · {STATUS_WORDS[a.status(s)]}": s for s in range(n)}
        self._options = options
        labels = ["(none)", *options]
        if tuple(self.pick.options) != tuple(labels):
            self.pick.options = labels
        self.undo_button.disabled = not self.an.history
        self._refresh_submap()

    def _refresh_submap(self) -> None:
        s, an = self.submap, self.an
        for button in (self.same, self.new, self.unsure):
            button.disabled = s is None
        if s is None:
            return
        value = next(label for label, v in self._options.items() if v == s)
        if self.pick.value != value:
            self.pick.value = value
        decision = an.ex.data.decision_of.get(s)
        order = candidates_for(s, self.session.view.nodes, decision.candidates if decision else [], an.num_submaps)
        node_of = self.session.nodes_by_submap()
        self._other_options = {f"submap {o} (node {node_of.get(o, '–')}) · {STATUS_WORDS[an.annotations.status(o)]}": o
                               for o in order}
        other_labels = list(self._other_options) or ["(none)"]
        if tuple(self.other.options) != tuple(other_labels):
            self.other.options = other_labels
        place = an.annotations.place_of(s)
        preferred = next((o for o in order if place and o in place), order[0] if order else None)
        current = self._other_options.get(self.other.value)
        if current is None or current == s or self._compared_for != s:
            current = preferred  # a new submap starts from its own most likely candidate
        self._compared_for = s
        self.other.value = next(label for label, v in self._other_options.items() if v == current)
        self.this_sheet.image = self.session.submap_sheet(s)
        last = an.store.who_labelled().get(s)
        said = (f" (by {last.get('who') or '?'}, {str(last.get('when', ''))[:16].replace('T', ' ')})"
                if last and an.annotations.status(s) is not None else "")
        self.this_sheet.label = f"submap {s} · {STATUS_WORDS[an.annotations.status(s)]}{said}"
        self._compare(current)

    def _compare(self, other: int | None) -> None:
        with self.an.ex.lock:
            if other is None:
                return
            self.other_sheet.image = self.session.submap_sheet(other)
            self.other_sheet.label = f"candidate: submap {other}"
            self.same.label = f"Same place as submap {other}"

    def _node_selected(self, node: int | None) -> None:
        """Selecting a node proposes its first submap still to label (else keeps the current one)."""
        if node is None or (self.submap is not None and self.session.node_of_submap(self.submap) == node):
            return
        members = self.session.view.nodes[node]
        todo = [s for s in members if self.an.annotations.status(s) in (None, UNSURE)]
        self.submap = (todo or members)[0]
        self._refresh_submap()


def _blank():
    import numpy as np

    return np.full((8, 8, 3), 255, np.uint8)
