"""The paper's P/R protocol (docs/evaluation.md) on hand-built labels and results, worked out by hand."""

from __future__ import annotations

import math

import pytest

from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.labels import parse_labels


def test_correct_later_member_and_single_submap_nodes():
    labels = parse_labels("0-3\n1\n")  # place {0, 3}; 1 alone; 2 on no line
    ev = evaluate_nodes([[0, 3], [1], [2]], labels)
    assert ev.outcome == {0: "TN", 3: "TP", 1: "TN", 2: "TN"}
    assert (ev.precision, ev.recall) == (1.0, 1.0) and ev.f05 == pytest.approx(1.0)


def test_false_merge_is_fp():
    labels = parse_labels("0-3")
    ev = evaluate_nodes([[0, 3, 1], [2]], labels)
    assert ev.outcome[1] == "FP" and ev.outcome[3] == "TP"
    assert ev.precision == 0.5 and ev.recall == 1.0
    assert ev.f05 == pytest.approx(1.25 * 0.5 * 1.0 / (0.25 * 0.5 + 1.0))
    assert ev.false_localizations([[0, 3, 1], [2]]) == {0: [1]}


def test_missed_revisit_is_fn_and_precision_undefined_without_claims():
    labels = parse_labels("0-3")
    ev = evaluate_nodes([[0], [1], [2], [3]], labels)
    assert ev.outcome[3] == "FN" and ev.fn == 1 and ev.tn == 3
    assert math.isnan(ev.precision) and ev.recall == 0.0


def test_merged_unlabelled_submap_is_fp_not_a_crash():
    labels = parse_labels("0-3")
    ev = evaluate_nodes([[0, 3, 4], [1], [2]], labels)  # 4 is on no line
    assert ev.outcome[4] == "FP" and ev.tp == 1 and ev.fp == 1


def test_majority_of_earlier_members_decides_and_ties_are_fp():
    labels = parse_labels("0-3-6\n1-5")
    # node [0, 5, 3, 6]: 5 vs [0] -> FP; 3 vs [0, 5]: 1 covisible, 1 not -> tie -> FP;
    # 6 vs [0, 5, 3]: 2 covisible, 1 not -> TP. Node [1]: TN. 2, 4 alone: TN.
    ev = evaluate_nodes([[0, 5, 3, 6], [1], [2], [4]], labels)
    assert [ev.outcome[s] for s in (0, 5, 3, 6, 1, 2, 4)] == ["TN", "FP", "FP", "TP", "TN", "TN", "TN"]
    assert ev.precision == pytest.approx(1 / 3) and ev.recall == 1.0


def test_node_started_by_a_revisit_is_fn_even_if_later_members_are_right():
    labels = parse_labels("0-3-6")
    # 3 starts its own node (should have joined 0): FN; 6 joins 3's node: TP (3 is covisible).
    ev = evaluate_nodes([[0], [3, 6], [1], [2], [4], [5]], labels)
    assert ev.outcome[3] == "FN" and ev.outcome[6] == "TP"
    assert ev.precision == 1.0 and ev.recall == 0.5
    assert ev.summary() == {"TP": 1, "FP": 0, "TN": 5, "FN": 1, "precision": 1.0, "recall": 0.5,
                            "f05": pytest.approx(1.25 * 0.5 / (0.25 + 0.5))}


def test_reuse_outcomes():
    from colonslam.evaluation.reuse import evaluate_reuse
    from colonslam.topo.map import Decision

    nodes = [[0, 3], [1], [2, 4, 5]]
    positives = {0: {0, 3}, 1: {2}, 2: {5}, 3: set(), 4: {1}}
    decisions = [Decision(0, 0, False, "network"),  # both members covisible: TP
                 Decision(1, 2, False, "network"),  # 1 of 3 members: FP
                 Decision(2, None, False, "none"),  # sees mapped wall but not localized: FN
                 Decision(3, None, False, "none"),  # sees nothing mapped: TN
                 Decision(4, 1, False, "lightglue")]  # TP
    ev = evaluate_reuse(decisions, nodes, positives)
    assert ev.outcome == {0: "TP", 1: "FP", 2: "FN", 3: "TN", 4: "TP"}
    assert ev.precision == pytest.approx(2 / 3) and ev.recall == pytest.approx(2 / 3)
