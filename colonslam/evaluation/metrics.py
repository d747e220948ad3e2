"""Precision and recall of a topological map, with the paper's protocol (docs/evaluation.md).

For each estimated node, its submaps in join order: the first is TN when it starts a ground-truth
place, else FN (it should have been localized); each later one is TP when, among the node's
earlier submaps, those labelled covisible with it outnumber those that are not, else FP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from colonslam.io.model import CovisibilityLabels
from colonslam.topo.rules import majority_agrees

OUTCOMES = ("TP", "FP", "TN", "FN")


def precision(tp: int, fp: int) -> float:
    """TP / (TP + FP); NaN when nothing was localized (no claim made, none to be right or wrong about).

    The one convention for an empty precision: the evaluation reports it and threshold calibration
    chooses under it (training/calibration.py, training/threshold.py), printed as '–'.
    """
    return tp / (tp + fp) if tp + fp else math.nan


def recall(tp: int, fn: int) -> float:
    """TP / (TP + FN); NaN when there was no revisit to find."""
    return tp / (tp + fn) if tp + fn else math.nan


def f_beta(p: float, r: float, beta: float = 0.5) -> float:
    """F_beta of a precision and a recall: NaN when either is undefined, 0 when both are 0."""
    if math.isnan(p) or math.isnan(r):
        return math.nan
    if p + r == 0:
        return 0.0
    b2 = beta * beta
    return (1 + b2) * p * r / (b2 * p + r)


def ranking_score(value: float) -> float:
    """A figure to maximise when choosing among settings: an undefined one ranks as 0."""
    return 0.0 if math.isnan(value) else value


@dataclass
class Evaluation:
    outcome: dict[int, str] = field(default_factory=dict)  # submap id -> TP / FP / TN / FN

    def count(self, kind: str) -> int:
        return sum(1 for v in self.outcome.values() if v == kind)

    @property
    def tp(self) -> int:
        return self.count("TP")

    @property
    def fp(self) -> int:
        return self.count("FP")

    @property
    def tn(self) -> int:
        return self.count("TN")

    @property
    def fn(self) -> int:
        return self.count("FN")

    @property
    def precision(self) -> float:
        return precision(self.tp, self.fp)

    @property
    def recall(self) -> float:
        return recall(self.tp, self.fn)

    def f_beta(self, beta: float = 0.5) -> float:
        return f_beta(self.precision, self.recall, beta)

    @property
    def f05(self) -> float:
        return self.f_beta(0.5)

    def false_localizations(self, nodes: list[list[int]]) -> dict[int, list[int]]:
        """Per node, the submaps wrongly merged into it (the ones the explorer paints red)."""
        return {n: [s for s in members if self.outcome.get(s) == "FP"] for n, members in enumerate(nodes)
                if any(self.outcome.get(s) == "FP" for s in members)}

    def summary(self) -> dict:
        return {"TP": self.tp, "FP": self.fp, "TN": self.tn, "FN": self.fn, "precision": self.precision,
                "recall": self.recall, "f05": self.f05}


def _judge(members: list[int], position: int, labels: CovisibilityLabels) -> tuple[str, list[int]]:
    """The rule for one submap of a node: its outcome and the earlier members covisible with it."""
    submap = members[position]
    if position == 0:
        return ("TN" if labels.is_place_start(submap) else "FN"), []
    earlier = members[:position]
    covisible = [s for s in earlier if labels.covisible(submap, s)]
    return ("TP" if majority_agrees(earlier, set(covisible).__contains__) else "FP"), covisible


def evaluate_nodes(nodes: list[list[int]], labels: CovisibilityLabels) -> Evaluation:
    """Score estimated nodes (each a list of submap ids in join order) against the labels."""
    evaluation = Evaluation()
    for members in nodes:
        for position, submap in enumerate(members):
            evaluation.outcome[submap] = _judge(members, position, labels)[0]
    return evaluation


@dataclass(frozen=True)
class OutcomeReason:
    """Why one submap of a node got its outcome, in the terms of the labels it was scored with."""

    submap: int
    outcome: str
    earlier: tuple[int, ...]  # the node's submaps that joined before it
    covisible: tuple[int, ...]  # those of them labelled covisible with it
    place_start: int | None  # first submap of its place in the partition (FN: where it belonged)
    text: str
    short: str = ""  # the same in a few words, for a table cell


def _ids(submaps: list[int] | tuple[int, ...]) -> str:
    return ", ".join(map(str, submaps[:6])) + (", ..." if len(submaps) > 6 else "")


def explain_outcome(members: list[int], submap: int, labels: CovisibilityLabels) -> OutcomeReason:
    """The outcome ``evaluate_nodes`` gives ``submap`` in the node ``members``, and a sentence saying why.

    Pair labels say "covisible"; a partition (labels.txt) says "the same place" (one line), since
    that is all it can say. A tie is not a majority: the rule needs more covisible earlier submaps
    than not.
    """
    position = members.index(submap)
    outcome, covisible = _judge(members, position, labels)
    earlier = members[:position]
    place = labels.place_of(submap)
    start = None if place is None else labels.places[place][0]
    relation = "labelled covisible with it" if labels.pairwise else "labelled the same place (one line of labels.txt)"
    if position == 0:
        if outcome == "TN":
            text = ("first of its node, and no earlier submap is labelled with it" if start in (None, submap)
                    and not any(labels.covisible(submap, s) for s in range(submap)) else
                    "first of its node; no earlier place takes it by the majority rule")
        elif labels.pairwise:
            text = (f"first of its node, but the places the pair labels form put it with submap {start}: "
                    f"it should have been localized there")
        else:
            text = f"first of its node, but its labelled place starts at submap {start}: it should have joined it"
        short = "" if outcome == "TN" else f"belongs with {start}"
    else:
        c, n = len(covisible), len(earlier)
        which = f" ({_ids(covisible)}; not {_ids([s for s in earlier if s not in covisible])})" if 0 < c < n else ""
        noun = "earlier submap" if n == 1 else "earlier submaps"
        verdict = "a majority" if outcome == "TP" else ("a tie is not a majority" if 2 * c == n else "not a majority")
        text = f"{c} of {n} {noun} of this node {relation}{which}: {verdict}"
        short = f"{c} of {n} {'covisible' if labels.pairwise else 'same place'}" + (", a tie" if 2 * c == n else "")
    return OutcomeReason(submap=submap, outcome=outcome, earlier=tuple(earlier), covisible=tuple(covisible),
                         place_start=start, text=text, short=short)
