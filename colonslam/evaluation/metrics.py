"""Precision and recall of a topological map, with the paper's protocol (docs/evaluation.md).

For each estimated node, its submaps in join order: the first is TN when it starts a ground-truth
place, else FN (it should have been localized); each later one is TP when, among the node's
earlier submaps, those labelled covisible with it outnumber those that are not, else FP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from colonslam.io.model import CovisibilityLabels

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


def evaluate_nodes(nodes: list[list[int]], labels: CovisibilityLabels) -> Evaluation:
    """Score estimated nodes (each a list of submap ids in join order) against the labels."""
    evaluation = Evaluation()
    for members in nodes:
        for position, submap in enumerate(members):
            if position == 0:
                evaluation.outcome[submap] = "TN" if labels.is_place_start(submap) else "FN"
                continue
            earlier = members[:position]
            covisible = sum(1 for s in earlier if labels.covisible(submap, s))
            evaluation.outcome[submap] = "TP" if covisible > len(earlier) - covisible else "FP"
    return evaluation
