"""Scoring map reuse: each submap of the second exploration against the first one's nodes.

Ground truth is cross-exploration covisibility: for each query submap, the map submaps that image
the same wall (from geometry when both explorations are simulated in the same colon). A
localization is TP when, among the node's map submaps, those covisible with the query outnumber
those that are not (the §5 rule applied across explorations, ``topo.rules.majority_agrees`` as in
``metrics``), else FP; a failure is FN when the query sees some mapped place, else TN (the
endoscope was somewhere the map never saw).
"""

from __future__ import annotations

from colonslam.evaluation.metrics import Evaluation
from colonslam.topo.map import Decision
from colonslam.topo.rules import majority_agrees


def evaluate_reuse(decisions: list[Decision], nodes: list[list[int]], positives: dict[int, set[int]]
                   ) -> Evaluation:
    evaluation = Evaluation()
    for d in decisions:
        seen = positives.get(d.submap, set())
        if d.node is None:
            evaluation.outcome[d.submap] = "FN" if seen else "TN"
            continue
        evaluation.outcome[d.submap] = "TP" if majority_agrees(nodes[d.node], seen.__contains__) else "FP"
    return evaluation
