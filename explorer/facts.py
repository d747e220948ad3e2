"""What the panel says: node and map facts, outcome reasons, the legend, replay captions.

Plain functions from plain data to text (markdown or a little HTML), so every sentence a person
reads can be checked without a browser. What is *decided* (selection, filter, replay) is in
``state``; this module only words it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from colonslam.evaluation.metrics import Evaluation, OutcomeReason, explain_outcome
from colonslam.io.model import CovisibilityLabels, Sequence
from colonslam.topo.corrections import Correction, describe
from colonslam.topo.map import Decision
from colonslam_explorer.state import (
    CORRECT,
    FALSE,
    MISSED,
    STATUS_COLORS,
    STATUS_TEXT,
    UNLABELLED,
    ReplayView,
)

JOIN = "\u2060"  # word joiner: a browser never breaks a line next to it
SPAN = f"{JOIN}–{JOIN}"  # a time span (m:ss.s–m:ss.s) stays on one line in a table cell
RESULT_TEXT = {"TP": "✓ TP", "TN": "✓ new", "FP": "✗ **FP**", "FN": "✗ FN"}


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
    reason: str | None = None  # why the outcome (FP, FN), in the labels' own terms
    short: str | None = None  # the same in a few words, for the table cell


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


def outcome_reasons(members: list[int], labels: CovisibilityLabels | None,
                    labelled: set[int] | None = None) -> dict[int, OutcomeReason]:
    """Why each wrong outcome (FP, FN) of a node is wrong, scored as the map is scored (with
    ``labelled``: over the labelled submaps only, as during annotation)."""
    if labels is None:
        return {}
    scored = [s for s in members if labelled is None or s in labelled]
    reasons = {}
    for s in scored:
        why = explain_outcome(scored, s, labels)
        if why.outcome in ("FP", "FN"):
            reasons[s] = why
    return reasons


def node_facts(members: list[int], decisions: dict[int, Decision], sequence: Sequence,
               outcome: dict[int, str] | None, corrections: list[Correction] | tuple = (),
               reasons: dict[int, OutcomeReason] | None = None) -> list[SubmapFact]:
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
        why = (reasons or {}).get(s)
        if why is not None:
            facts[-1] = replace(facts[-1], reason=why.text, short=why.short)
    return facts


def clock(t: float) -> str:
    minutes, seconds = divmod(t, 60.0)
    return f"{int(minutes)}:{seconds:04.1f}"


def time_span(span: tuple[float, float] | None) -> str:
    return f"{clock(span[0])}{SPAN}{clock(span[1])}" if span else "–"


def facts_markdown(node: int, facts: list[SubmapFact], status: str, notes: list[str] = ()) -> str:
    """The node's table, then ``notes`` (what the 3D view cannot show, and why)."""
    spans = [f.time_span for f in facts if f.time_span]
    seen = (f"seen {clock(min(s[0] for s in spans))}{SPAN}{clock(max(s[1] for s in spans))}, "
            if spans and len(spans) == len(facts) else "")
    lines = [f"**Node {node}** — {len(facts)} submap{'s' if len(facts) != 1 else ''}, {seen}{STATUS_TEXT[status]}", "",
             "| submap | frames | time | placed by | result |", "|---|---|---|---|---|"]
    for f in facts:
        result = RESULT_TEXT.get(f.outcome or "", "–") + (f" ({f.short})" if f.short else "")
        lines.append(f"| {f.submap} ({f.name}) | {f.frames[0]}{SPAN}{f.frames[1]} | {time_span(f.time_span)} "
                     f"| {f.how} | {result} |")
    why = [f"{RESULT_TEXT[f.outcome]} submap {f.submap}: {f.reason}" for f in facts if f.reason]
    lines += ["", *(f"{w}  " for w in why)] if why else []
    lines += ["", *(f"_{n}_  " for n in notes)] if notes else []
    return "\n".join(lines).rstrip()


def map_facts(view: ReplayView, evaluation: Evaluation | None, total_submaps: int, corrections: int = 0,
              labelled: int | None = None, file_evaluation: Evaluation | None = None) -> dict:
    """Counts for the panel; with ``file_evaluation`` (annotation), what ``colonslam evaluate`` says
    of the labels file as it is on disk, beside the figures over the submaps labelled so far."""
    facts = {"nodes": len(view.nodes), "submaps": view.num_submaps, "edges": len(view.edges),
             "total_submaps": total_submaps, "k": view.k, "decisions": view.decisions,
             "corrections": corrections, "applied": view.k - view.decisions, "labelled": labelled}
    seen = {s for m in view.nodes for s in m}
    if evaluation is not None:
        facts.update(Evaluation({s: o for s, o in evaluation.outcome.items() if s in seen}).summary())
    if file_evaluation is not None:
        facts["file"] = Evaluation({s: o for s, o in file_evaluation.outcome.items() if s in seen}).summary()
    return facts


def _pr(summary: dict) -> str:
    fmt = lambda v: "–" if math.isnan(v) else f"{v:.2f}"  # noqa: E731
    return (f"P **{fmt(summary['precision'])}** · R **{fmt(summary['recall'])}** · F0.5 {fmt(summary['f05'])}  \n"
            f"TP {summary['TP']} · FP {summary['FP']} · TN {summary['TN']} · FN {summary['FN']}")


def map_facts_markdown(facts: dict) -> str:
    def count(n: int, noun: str) -> str:
        return f"**{n}** {noun}{'s' if n != 1 else ''}"

    head = f"{count(facts['nodes'], 'node')} · {count(facts['submaps'], 'submap')} · {count(facts['edges'], 'edge')}"
    if facts.get("decisions", facts["k"]) < facts["total_submaps"]:
        head += f"  \n_replay: after {facts.get('decisions', facts['k'])} of {facts['total_submaps']} submaps_"
    if facts.get("corrections"):
        head += f"  \n{facts['applied']} of {facts['corrections']} corrections applied"
    if "precision" not in facts:
        return head + "  \nno ground truth (pass `--labels`)"
    labelled = facts.get("labelled")
    if labelled is None or labelled == facts["total_submaps"]:
        same = "  \n_every submap labelled: as `colonslam evaluate` scores this file_" if labelled is not None else ""
        return head + "  \n" + _pr(facts) + same
    text = head + f"  \n_labelled so far: {labelled} of {facts['total_submaps']} submaps; over those:_  \n" + _pr(facts)
    if "file" in facts:
        text += ("  \n_`colonslam evaluate` on the file as it is (a submap on no line is a place of its own):_  \n"
                 + _pr(facts["file"]))
    return text


def swatch(rgb: tuple[int, int, int]) -> str:
    return (f"<span style='display:inline-block;width:0.8em;height:0.8em;border-radius:50%;"
            f"background:rgb{tuple(rgb)};margin-right:0.4em'></span>")


def legend_html(has_labels: bool, annotating: bool = False) -> str:
    """One row per colour the graph can show (blue-grey too, while labels are being made)."""
    rows = [CORRECT, FALSE, MISSED] + ([UNLABELLED] if annotating else []) if has_labels else [UNLABELLED]
    text = dict(STATUS_TEXT, **({UNLABELLED: "not labelled yet"} if annotating else {}))

    items = [f"<div>{swatch(STATUS_COLORS[s])}{text[s]}</div>" for s in rows]
    items.append("<div style='opacity:0.75'>size: number of submaps · lines: traversability · "
                 "yellow cage: position after the last submap (replay) · black cage: selected</div>")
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
