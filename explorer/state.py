"""Every decision the explorer makes, as plain functions over plain data (no viser, no disk).

What is selected, what is painted red, which nodes the filter keeps, what the map looked like
after k submaps and what the panel says about a node are all decided here, so tests can check
them without a browser or a server.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from colonslam.evaluation.metrics import Evaluation, evaluate_nodes
from colonslam.io.model import CovisibilityLabels, Sequence
from colonslam.topo.corrections import Correction, describe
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


# ------------------------------------------------------------------------------------ facts

@dataclass(frozen=True)
class SubmapFact:
    submap: int
    name: str
    frames: tuple[int, int]
    time_span: tuple[float, float] | None
    num_keyframes: int
    num_points: int
    how: str
    outcome: str | None


def describe_decision(decision: Decision | None) -> str:
    """How the submap was placed, in the terms of the paper: first / LightGlue / network."""
    if decision is None:
        return "no decision recorded"
    if decision.node is None:
        return "not localized (map reuse)"
    if decision.trigger == "first":
        return "first submap of the map"
    if decision.trigger == "lightglue":
        text = f"LightGlue, {decision.lg_matches} matches" if decision.lg_matches is not None else "LightGlue"
        return text + (f" (score_L {decision.score_l:.3f})" if decision.score_l is not None else "")
    if decision.trigger == "network":
        text = f"network, score_L {decision.score_l:.3f}" if decision.score_l is not None else "network"
        return text + (f" ({decision.lg_matches} LG matches)" if decision.lg_matches is not None else "")
    parts = []
    if decision.score_l is not None:
        parts.append(f"best score_L {decision.score_l:.3f}")
    if decision.lg_matches is not None:
        parts.append(f"{decision.lg_matches} LG matches")
    return "new node" + (f" ({', '.join(parts)})" if parts else "")


def node_facts(members: list[int], decisions: dict[int, Decision], sequence: Sequence,
               outcome: dict[int, str] | None, corrections: list[Correction] | tuple = ()) -> list[SubmapFact]:
    """Per submap; a submap a person moved says so, and what the algorithm had decided."""
    moved_by = {s: c for c in corrections for s in c.submaps}
    facts = []
    for s in members:
        submap = sequence[s]
        how = describe_decision(decisions.get(s))
        if s in moved_by:
            c = moved_by[s]
            how = f"**corrected** ({', '.join(x for x in (c.who, c.when[:16]) if x) or 'by hand'}); was: {how}"
        facts.append(SubmapFact(
            submap=s, name=submap.name, frames=submap.frame_range, time_span=submap.time_span,
            num_keyframes=len(submap.keyframes), num_points=len(submap.points) if submap.has_points else 0,
            how=how, outcome=(outcome or {}).get(s)))
    return facts


def _seconds(t: float) -> str:
    minutes, seconds = divmod(t, 60.0)
    return f"{int(minutes)}:{seconds:04.1f}"


def facts_markdown(node: int, facts: list[SubmapFact], status: str) -> str:
    spans = [f.time_span for f in facts if f.time_span]
    seen = (f"seen {_seconds(min(s[0] for s in spans))}–{_seconds(max(s[1] for s in spans))}, "
            if spans and len(spans) == len(facts) else "")
    lines = [f"**Node {node}** — {len(facts)} submap{'s' if len(facts) != 1 else ''}, {seen}{STATUS_TEXT[status]}", "",
             "| submap | frames | time | placed by | result |", "|---|---|---|---|---|"]
    for f in facts:
        time = f"{_seconds(f.time_span[0])}–{_seconds(f.time_span[1])}" if f.time_span else "–"
        result = {"TP": "✓ TP", "TN": "✓ new", "FP": "✗ **FP**", "FN": "✗ FN"}.get(f.outcome or "", "–")
        lines.append(f"| {f.submap} ({f.name}) | {f.frames[0]}–{f.frames[1]} | {time} | {f.how} | {result} |")
    return "\n".join(lines)


def map_facts(view: ReplayView, evaluation: Evaluation | None, total_submaps: int, corrections: int = 0,
              labelled: int | None = None) -> dict:
    facts = {"nodes": len(view.nodes), "submaps": view.num_submaps, "edges": len(view.edges),
             "total_submaps": total_submaps, "k": view.k, "decisions": view.decisions,
             "corrections": corrections, "applied": view.k - view.decisions, "labelled": labelled}
    if evaluation is not None:
        seen = {s for m in view.nodes for s in m}
        partial = Evaluation({s: o for s, o in evaluation.outcome.items() if s in seen})
        facts.update(partial.summary())
    return facts


def map_facts_markdown(facts: dict) -> str:
    def count(n: int, noun: str) -> str:
        return f"**{n}** {noun}{'s' if n != 1 else ''}"

    head = f"{count(facts['nodes'], 'node')} · {count(facts['submaps'], 'submap')} · {count(facts['edges'], 'edge')}"
    if facts.get("decisions", facts["k"]) < facts["total_submaps"]:
        head += f"  \n_replay: after {facts.get('decisions', facts['k'])} of {facts['total_submaps']} submaps_"
    if facts.get("corrections"):
        head += f"  \n{facts['applied']} of {facts['corrections']} corrections applied"
    if facts.get("labelled") is not None:
        head += f"  \n_labelled so far: {facts['labelled']} of {facts['total_submaps']} submaps (P/R over those)_"
    if "precision" not in facts:
        return head + "  \nno ground truth (pass `--labels`)"
    p, r, f = (facts[k] for k in ("precision", "recall", "f05"))
    fmt = lambda v: "–" if math.isnan(v) else f"{v:.2f}"  # noqa: E731
    return (head + f"  \nP **{fmt(p)}** · R **{fmt(r)}** · F0.5 {fmt(f)}  \n"
            f"TP {facts['TP']} · FP {facts['FP']} · TN {facts['TN']} · FN {facts['FN']}")


def legend_html(has_labels: bool) -> str:
    rows = [CORRECT, FALSE, MISSED] if has_labels else [UNLABELLED]

    def swatch(rgb: tuple[int, int, int]) -> str:
        return (f"<span style='display:inline-block;width:0.8em;height:0.8em;border-radius:50%;"
                f"background:rgb{rgb};margin-right:0.4em'></span>")

    items = [f"<div>{swatch(STATUS_COLORS[s])}{STATUS_TEXT[s]}</div>" for s in rows]
    items.append("<div style='opacity:0.75'>size: number of submaps · lines: traversability · "
                 "yellow cage: position after the last submap (replay)</div>")
    return "<div style='font-size:0.8em;line-height:1.5em;padding:0 0.5em'>" + "".join(items) + "</div>"


def replay_caption(view: ReplayView) -> str:
    if view.last is None:
        return "_empty map_"
    if isinstance(view.last, Correction):
        node_of = {s: n for n, members in enumerate(view.nodes) for s in members}
        return f"correction {view.k - view.decisions}: {describe(view.last, node_of)}"
    d = view.last
    how = describe_decision(d)
    if d.new_node and how.startswith("new node"):  # not "new node 6: new node (...)"
        return f"submap {d.submap} → new node {d.node}{how[len('new node'):] or ' (no match in the map)'}"
    where = "not localized" if d.node is None else (f"new node {d.node}" if d.new_node else f"node {d.node}")
    return f"submap {d.submap} → {where}: {how}"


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
