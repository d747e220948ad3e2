"""Each false localization gets the cause it has on a constructed map whose answer is known."""

from __future__ import annotations

import numpy as np

from colonslam.evaluation.diagnosis import error_causes, placed_with
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.map import Decision, TopologicalMap


def test_error_causes_on_a_constructed_map():
    places = [[0, 2, 4], [1, 3, 6], [5]]
    overlap = np.zeros((7, 7))
    overlap[5, 0] = overlap[0, 5] = 0.6  # 5 shares the wall of 0 but was linked to no place
    overlap[3, 2] = overlap[2, 3] = 0.2
    tmap = TopologicalMap()
    for d in [Decision(0, 0, True, "first"),
              Decision(1, 1, True, "none", window=[0]),
              Decision(2, 1, False, "network", window=[0, 1]),  # place A into B's node: no wall shared
              Decision(3, 1, False, "lightglue", window=[0, 1]),  # B into [1 (B), 2 (A)]: not the majority
              Decision(4, 2, True, "none", window=[1]),  # A's node 0 not in the window
              Decision(5, 0, False, "network", window=[0, 1, 2]),
              Decision(6, 3, True, "none", window=[1, 2])]:  # B's node 1 in the window, nothing fired
        tmap.apply(d)
    causes = error_causes(tmap, CovisibilityLabels([p for p in places if len(p) > 1]), places, overlap, 0.5)
    assert causes == {("FP", "network", "other place, no wall"): 1, ("FP", "lightglue", "mixed node"): 1,
                      ("FN", "", "right node outside the window"): 1, ("FP", "network", "other place, same wall"): 1,
                      ("FN", "", "right node in the window"): 1}


def test_placed_with_compares_decisions_by_their_members_not_node_ids():
    one = [Decision(0, 0, True, "first"), Decision(1, 1, True, "none"), Decision(2, 0, False, "network"),
           Decision(3, 1, False, "lightglue")]
    # the same grouping under other node ids, except submap 3 (put with 0 and 2, not with 1)
    two = [Decision(0, 1, True, "first"), Decision(1, 0, True, "none"), Decision(2, 1, False, "network"),
           Decision(3, 1, False, "lightglue")]
    a, b = placed_with(one), placed_with(two)
    assert a == [frozenset(), frozenset(), {0}, {1}]
    assert [x == y for x, y in zip(a, b)] == [True, True, True, False]  # 3 joined {0, 2} in the second

