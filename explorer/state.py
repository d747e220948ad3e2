"""Every decision the explorer makes, as plain functions over plain data (no viser, no disk).

What is selected, what is painted red, which nodes the filter keeps, what the map looked like
after k submaps and what the panel says about a node are all decided here, so tests can check
them without a browser or a server.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.corrections import Correction
from colonslam.topo.map import Decision, TopologicalMap, corrected, replay

# Node and submap status: a node is "false" when it holds a false localization (FP), "missed"
# when it has none but starts where an earlier node already was (its first submap is FN).
CORRECT, FALSE, MISSED, UNLABELLED = "correct", "false", "missed", "unlabelled"
STATUS_COLORS: dict[str, tuple[int, int, int]] = {
    CORRECT: (46, 160, 67), FALSE: (214, 39, 40), MISSED: (245, 158, 11), UNLABELLED: (110, 140, 190)}
STATUS_TEXT = {
    CORRECT: "all submaps correct",
    FALSE: "holds a false localization",
    MISSED: "revisit missed (should have joined an earlier node)",
    UNLABELLED: "no ground truth",
}
OUTCOME_STATUS = {"TP": CORRECT, "TN": CORRECT, "FP": FALSE, "FN": MISSED}
OUTCOME_TEXT = {"TP": "correct localization (TP)", "TN": "correct new place (TN)",
                "FP": "false localization (FP)", "FN": "missed revisit (FN)"}


# ------------------------------------------------------------------------------ correctness

def evaluate(tmap: TopologicalMap, labels: CovisibilityLabels | None) -> Evaluation | None:
    return None if labels is None else evaluate_nodes(tmap.nodes, labels)


def evaluate_view(nodes: list[list[int]], labels: CovisibilityLabels | None,
                  labelled: set[int] | None = None) -> Evaluation | None:
    """The paper's outcomes for these nodes; with ``labelled`` (annotation in progress), only over
    the submaps labelled so far, as if the others were not in the map yet."""
    if labels is None:
        return None
    if labelled is not None:
        nodes = [[s for s in members if s in labelled] for members in nodes]
    return evaluate_nodes([m for m in nodes if m], labels)


def submap_status(outcome: dict[int, str] | None, submap: int) -> str:
    if not outcome or submap not in outcome:
        return UNLABELLED
    return OUTCOME_STATUS[outcome[submap]]


def node_status(members: list[int], outcome: dict[int, str] | None) -> str:
    """One colour per node: any false localization wins, then a missed revisit, else correct."""
    if not outcome or not members:
        return UNLABELLED
    statuses = {submap_status(outcome, s) for s in members}
    for status in (FALSE, MISSED, UNLABELLED):
        if status in statuses:
            return status
    return CORRECT


def node_radius(num_submaps: int) -> float:
    """Sphere radius in layout units (nodes sit about 1.6 apart): area grows with submap count."""
    return 0.16 + 0.07 * math.sqrt(max(num_submaps, 1))


# ------------------------------------------------------------------------------------ replay

@dataclass
class ReplayView:
    """The map as it stood after the first ``k`` decisions."""

    k: int
    nodes: list[list[int]]
    edges: list[tuple[int, int]]
    position: int | None
    last: Decision | Correction | None
    decisions: int = 0  # how many of the k steps are decisions (the rest are corrections)

    @property
    def node_ids(self) -> list[int]:
        return list(range(len(self.nodes)))

    @property
    def num_submaps(self) -> int:
        return sum(len(m) for m in self.nodes)


def clamp_step(value: object, total: int) -> int:
    """A replay step from anything (a browser's value): 0..total; non-numbers and NaN give total."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return total
    if isinstance(value, float) and not math.isfinite(value):
        return 0 if value == -math.inf else total
    return int(max(0, min(value, total)))


def replay_view(decisions: list[Decision], k: int | None = None,
                corrections: list[Correction] | tuple = ()) -> ReplayView:
    """The map after ``k`` steps: the decisions one by one, then the corrections one by one."""
    total = len(decisions) + len(corrections)
    k = total if k is None else clamp_step(k, total)
    if k <= len(decisions):
        tmap, last = replay(decisions, k), decisions[k - 1] if k else None
    else:
        j = k - len(decisions)
        tmap, last = corrected(decisions, list(corrections[:j])), corrections[j - 1]
    return ReplayView(k=k, nodes=[list(m) for m in tmap.nodes], edges=tmap.edges, position=tmap.position,
                      last=last, decisions=min(k, len(decisions)))


def final_view(tmap: TopologicalMap) -> ReplayView:
    """``replay_view`` at the last step, read off a map already replayed (a loaded map is)."""
    decisions, corrections = tmap.decisions, tmap.corrections
    last = corrections[-1] if corrections else (decisions[-1] if decisions else None)
    return ReplayView(k=len(decisions) + len(corrections), nodes=[list(m) for m in tmap.nodes], edges=tmap.edges,
                      position=tmap.position, last=last, decisions=len(decisions))


# ----------------------------------------------------------------------------------- filter

def nodes_with_false_localizations(nodes: list[list[int]], outcome: dict[int, str] | None) -> list[int]:
    if not outcome:
        return []
    return [n for n, members in enumerate(nodes) if any(outcome.get(s) == "FP" for s in members)]


def step_through(candidates: list[int], current: int | None, direction: int) -> int | None:
    """The candidate after (direction=+1) or before (-1) ``current``, wrapping around.

    When ``current`` is not a candidate, +1 gives the first candidate above it and -1 the last
    below it, so next/previous still walk through the map in order.
    """
    if not candidates:
        return None
    ordered = sorted(candidates)
    if current is None:
        return ordered[0] if direction > 0 else ordered[-1]
    if direction > 0:
        later = [c for c in ordered if c > current]
        return later[0] if later else ordered[0]
    earlier = [c for c in ordered if c < current]
    return earlier[-1] if earlier else ordered[-1]


def visible_nodes(view: ReplayView, outcome: dict[int, str] | None, only_false: bool) -> list[int]:
    if not only_false:
        return view.node_ids
    return nodes_with_false_localizations(view.nodes, outcome)


def visible_edges(view: ReplayView, shown: list[int]) -> list[tuple[int, int]]:
    keep = set(shown)
    return [(a, b) for a, b in view.edges if a in keep and b in keep]


# -------------------------------------------------------------------------------- selection

@dataclass(frozen=True)
class SelectionChange:
    previous: int | None
    current: int | None

    @property
    def changed(self) -> bool:
        return self.previous != self.current


def resolve_selection(requested: int | None, current: int | None, num_nodes: int) -> SelectionChange:
    """Selecting a node that does not exist (yet, in replay) clears the selection."""
    if requested is not None and not 0 <= requested < num_nodes:
        requested = None
    return SelectionChange(previous=current, current=requested)


def option_label(node: int, members: list[int], status: str) -> str:
    flag = {FALSE: " · false loc.", MISSED: " · missed"}.get(status, "")
    return f"Node {node} · {len(members)} submap{'s' if len(members) != 1 else ''}{flag}"


NO_SELECTION = "(none)"


def picker_options(nodes: list[list[int]], outcome: dict[int, str] | None, shown: list[int],
                   selected: int | None) -> tuple[dict[str, int], list[str], str]:
    """The node dropdown: label -> node for the shown nodes (plus the selection), all labels, the value."""
    if selected is not None and selected not in shown:
        shown = sorted(set(shown) | {selected})
    options = {option_label(n, nodes[n], node_status(nodes[n], outcome)): n for n in shown}
    value = next((label for label, n in options.items() if n == selected), NO_SELECTION)
    return options, [NO_SELECTION, *options], value


def node_from_option(option: str, options: dict[str, int]) -> int | None:
    """Browser strings are only ever looked up, never parsed into paths or ids."""
    return options.get(option)


# ------------------------------------------------------------------------- one client's view

POINT_COLOR_MODES = ("one colour per submap", "image colours", "correctness")  # the first is the default
NODE_FRAME, OWN_FRAMES = "node frame (registered)", "each submap in its own frame"
FRAMES = (NODE_FRAME, OWN_FRAMES)
LAYERS = ("points", "frustums", "edges", "labels", "chain")


@dataclass(frozen=True)
class ClientView:
    """What one browser tab looks at. Every tab has its own; nothing in it is shared, so one
    person's selection, filter, replay position or layers never change another's view (the map,
    its labels and its corrections are shared and live in the Explorer)."""

    selected: int | None = None
    only_false: bool = False
    step: int | None = None  # replay position; None: at the end, and following new corrections
    frame: str = NODE_FRAME
    point_colors: str = POINT_COLOR_MODES[0]
    points: bool = True
    frustums: bool = True
    edges: bool = True
    labels: bool = True
    chain: bool = False

    def step_of(self, total: int) -> int:
        return total if self.step is None else min(self.step, total)


def at_step(view: ClientView, value: object, total: int) -> ClientView:
    """The view moved to replay step ``value`` (clamped); the last step follows the map's end."""
    k = clamp_step(value, total)
    return replace(view, step=None if k >= total else k)


def with_layer(view: ClientView, layer: str, value: object) -> ClientView:
    """A layer toggled, the point colours or the frame chosen; anything else leaves the view as it is."""
    if layer in LAYERS and isinstance(value, bool):
        return replace(view, **{layer: value})
    if layer == "point_colors" and value in POINT_COLOR_MODES:
        return replace(view, point_colors=value)
    if layer == "frame" and value in FRAMES:
        return replace(view, frame=value)
    return view


def with_filter(view: ClientView, only_false: object) -> ClientView:
    return replace(view, only_false=bool(only_false) if isinstance(only_false, bool) else view.only_false)


def with_selection(view: ClientView, requested: int | None, num_nodes: int) -> ClientView:
    return replace(view, selected=resolve_selection(requested, view.selected, num_nodes).current)


def follow(anchor: int | None, nodes: list[list[int]]) -> int | None:
    """The node that now holds ``anchor`` (the selected node's first submap) after the map changed."""
    if anchor is None:
        return None
    return next((n for n, members in enumerate(nodes) if anchor in members), None)


def empty_view_reason(view: ReplayView, shown: list[int], only_false: bool, total_submaps: int,
                      has_labels: bool) -> str | None:
    """Why the graph shows no node at all (None when it shows some)."""
    if shown:
        return None
    if not view.nodes:
        return "the replay is at its start: no submap processed yet (move the Replay slider to the right)"
    at = (f"after {view.decisions} of {total_submaps} submaps" if view.decisions < total_submaps
          else "at the end of the replay")
    if only_false and has_labels:
        nodes = f"{len(view.nodes)} node{'s' if len(view.nodes) != 1 else ''}"
        return (f"'Only false loc.' keeps the nodes holding a false localization, and none of the {nodes} "
                f"{at} holds one: untick it, or move the Replay slider")
    return f"no node to show {at}"


def detail_notes(submaps: list[tuple[int, bool, bool]], points_on: bool, frustums_on: bool) -> list[str]:
    """What the selected node's 3D view cannot show and why; ``submaps`` are (id, has points, has poses)."""
    with_points = [s for s, points, _ in submaps if points]
    with_poses = [s for s, _, poses in submaps if poses]
    if not with_points and not with_poses:
        return ["no 3D points or poses in these submaps: images only (one card per submap, and the Keyframes below)"]
    notes = []
    if not with_points:
        notes.append("these submaps have no 3D points" + (": only their keyframes are drawn" if frustums_on else ""))
    elif len(with_points) < len(submaps):
        missing = [s for s, points, _ in submaps if not points]
        notes.append(f"no 3D points in submap{'s' if len(missing) != 1 else ''} {', '.join(map(str, missing))}")
    drawn_points = points_on and with_points
    drawn_frustums = frustums_on and with_poses
    if not drawn_points and not drawn_frustums:
        off = [name for name, on, has in (("Point clouds", points_on, with_points), ("Keyframes", frustums_on, with_poses))
               if has and not on]
        notes.append(f"nothing drawn in 3D: {' and '.join(off)} {'are' if len(off) > 1 else 'is'} off under Layers")
    return notes


DEFAULT_FOV, DEFAULT_ASPECT = math.radians(55.0), 1.6


def usable_view(fov: object, aspect: object) -> tuple[float, float]:
    """A browser's reported field of view and aspect, or defaults where they are not usable."""
    def number(v: object) -> float | None:
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None

    f, a = number(fov), number(aspect)
    f = f if f is not None and 0.05 < f < math.radians(170.0) else DEFAULT_FOV
    a = a if a is not None and 0.1 < a < 10.0 else DEFAULT_ASPECT
    return f, a


def palette_color(index: int) -> tuple[int, int, int]:
    """Distinct, deterministic colours (golden-ratio hues) for telling submaps apart."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((index * 0.618033988749895) % 1.0, 0.65, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)
