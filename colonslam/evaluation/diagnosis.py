"""Why a map's localizations are wrong: each false positive and false negative given a cause.

The paper's metric scores a submap against the majority of the node it joined, so one wrong
merge also turns later, locally right, localizations into that node into false positives. Before
tuning a trigger it helps to know which errors it makes itself and which it inherits. Causes:

- false positive (``trigger`` is the one that fired):
  ``mixed node``: some earlier member of the node is of the submap's place, but not the majority;
  ``other place, same wall``: no member is of its place, yet one shares at least the place
  relation's wall overlap with it (places are a chronological linkage, not every overlapping pair);
  ``other place, some wall``: a member shares some wall, less than the place relation asks;
  ``other place, no wall``: no member shares any wall with it;
- false negative: ``right node in the window`` (no trigger fired) or ``right node outside the
  window`` (the topological prior hid it), the right node being the one holding most submaps of its
  place when it was decided.

Part of the evaluation, not of a benchmark: it scores a saved map against the simulator's ground
truth with the protocol's own outcomes, and the benchmarks that need it (``bench/false_localizations.py``,
``bench/slam.py``, ``bench/profiles_agree.py``) share it from here.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.map import TopologicalMap


def error_causes(tmap: TopologicalMap, labels: CovisibilityLabels, places: list[list[int]], overlap: np.ndarray,
                 place_threshold: float) -> Counter:
    """Counts keyed by (outcome, trigger or "", cause) over the map's decisions in the order taken."""
    outcome = evaluate_nodes(tmap.nodes, labels).outcome
    place_of = {s: i for i, place in enumerate(places) for s in place}
    members: dict[int, list[int]] = {}
    causes: Counter = Counter()
    for d in tmap.decisions:
        result = outcome.get(d.submap)
        earlier = members.get(d.node, []) if d.node is not None else []
        if result == "FP":
            causes[("FP", d.trigger, _false_positive_cause(d.submap, earlier, place_of, overlap, place_threshold))] += 1
        elif result == "FN":
            right = _right_node(d.submap, members, place_of)
            where = "right node in the window" if right in d.window else "right node outside the window"
            causes[("FN", "", where if right is not None else "right node unknown")] += 1
        if d.node is not None:
            members.setdefault(d.node, []).append(d.submap)
    return causes


def _false_positive_cause(submap: int, earlier: list[int], place_of: dict[int, int], overlap: np.ndarray,
                          place_threshold: float) -> str:
    if any(place_of.get(s) == place_of.get(submap) for s in earlier):
        return "mixed node"
    shared = max((overlap[submap, s] for s in earlier), default=0.0)
    if shared >= place_threshold:
        return "other place, same wall"
    return "other place, some wall" if shared > 0 else "other place, no wall"


def _right_node(submap: int, members: dict[int, list[int]], place_of: dict[int, int]) -> int | None:
    counts = {node: sum(place_of.get(s) == place_of.get(submap) for s in subs) for node, subs in members.items()}
    best = max(counts, key=counts.get, default=None)
    return best if best is not None and counts[best] > 0 else None


def placed_with(decisions) -> list[frozenset[int]]:
    """Per decision, the earlier submaps of the node it joined (empty: it started a node).

    What a decision means independently of node ids, which shift after the first disagreement:
    two runs decided a submap alike when they put it with the same earlier submaps.
    """
    members: dict[int, set[int]] = {}
    out = []
    for d in decisions:
        out.append(frozenset() if d.new_node else frozenset(members.get(d.node, set())))
        members.setdefault(d.node, set()).add(d.submap)
    return out
