"""Scoring map reuse: each submap of the second exploration against the first one's nodes.

Ground truth is cross-exploration covisibility: for each query submap, the map submaps that image
the same wall (from geometry when both explorations are simulated in the same colon). A
localization is TP when, among the node's map submaps, those covisible with the query outnumber
those that are not (the §5 rule, applied across explorations), else FP; a failure is FN when
the query sees some mapped place, else TN (the endoscope was somewhere the map never saw).
"""

from __future__ import annotations

from colonslam.evaluation.metrics import Evaluation
from colonslam.topo.map import Decision


def evaluate_reuse(decisions: list[Decision], nodes: list[list[int]], positives: dict[int, set[int]]
                   ) -> Evaluation:
    evaluation = Evaluation()
    for d in decisions:
        seen = positives.get(d.submap, set())
        if d.node is None:
            evaluation.outcome[d.submap] = "FN" if seen else "TN"
            continue
        members = nodes[d.node]
        covisible = sum(1 for s in members if s in seen)
        evaluation.outcome[d.submap] = "TP" if covisible > len(members) - covisible else "FP"
    return evaluation
