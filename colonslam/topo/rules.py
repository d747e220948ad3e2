"""The paper's decision rules, one function each (docs/algorithm.md walks through them in order).

- ``search_window``: the topological prior, the nodes within m hops of the current position;
- ``score_l``: the network's vote over the window, score_L and the most-voted node;
- ``trigger_a``: LightGlue finds more than th_LG matches for a candidate image pair;
- ``trigger_a_confirmed``: trigger a that wants more than one such pair in the same node (not in
  the paper: one pair over th_LG often means only "shared a strip of wall", docs/matching.md);
- ``trigger_b``: score_L is above th_sim;
- ``majority_agrees``: the place-level check (not in the paper): a node is accepted only when the
  submap agrees with most of its submaps, the rule the evaluation scores a localization by.

Node creation is ``TopologicalMap.apply`` (topo/map.py); the loop that composes these rules is
``ColonSLAM`` (topo/slam.py), and map reuse (topo/reuse.py) composes the same ones.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import networkx as nx
import numpy as np

from colonslam.topo.map import TopologicalMap
from colonslam.topo.scoring import Verdict, coverage, max_per_node, topk_mean_per_submap, vote

Image = TypeVar("Image")


@dataclass
class Window:
    """The nodes a submap is searched in, and the order LightGlue alone tries them in."""

    nodes: list[int]  # sorted node ids
    lightglue_order: list[int]  # with the prior: nearest first, then newest; without: newest first


def search_window(tmap: TopologicalMap, center: int | None, hops: int | None) -> Window:
    """Nodes within ``hops`` of ``center`` (inclusive); every node when ``hops`` or ``center`` is None."""
    if hops is None or center is None:
        nodes = list(range(len(tmap.nodes)))
        return Window(nodes, sorted(nodes, reverse=True))
    distance = nx.single_source_shortest_path_length(tmap.graph, center, cutoff=hops)
    return Window(sorted(distance), sorted(distance, key=lambda n: (distance[n], -n)))


def score_l(sim: np.ndarray, submap_lengths: Sequence[int], submaps_per_node: Sequence[int], top_k: int = 3,
            rule: str = "votes", fraction: float = 0.7) -> Verdict:
    """The network's answer for one submap over a window.

    ``sim`` is (query keyframes x map keyframes), the map keyframes laid out submap by submap and
    the submaps node by node. A keyframe's score against a submap is the mean of its top-k
    similarities; against a node, the best of the node's submaps; each keyframe votes for its best
    node and score_L is the median vote score of the most-voted node (ties: the higher median).
    ``rule="coverage"`` replaces the vote by ``scoring.coverage`` (not the paper's).
    """
    lengths, counts = np.asarray(submap_lengths, np.int64), np.asarray(submaps_per_node, np.int64)
    if rule == "coverage":
        return coverage(sim, lengths, counts, top_k, fraction)
    return vote(max_per_node(topk_mean_per_submap(sim, lengths, top_k), counts))


def trigger_a(pairs: Iterable[tuple[Image, Image]], count: Callable[[Image, Image], int], th_lg: int
              ) -> tuple[int, int] | None:
    """Trigger a: the index of the first (query, map) image pair with more than ``th_lg`` matches,
    and its count; pairs are tried in the given order and the search stops at the first success."""
    for index, (query, reference) in enumerate(pairs):
        matches = int(count(query, reference))
        if matches > th_lg:
            return index, matches
    return None


def trigger_a_confirmed(pairs: Sequence[tuple[Image, Image]], nodes: Sequence[int],
                        count: Callable[[Image, Image], int], th_lg: int, min_pairs: int = 1,
                        budget: int | None = None, accept: Callable[[int], bool] | None = None
                        ) -> tuple[int, int] | None:
    """Trigger a, where a node needs ``min_pairs`` image pairs over ``th_lg``, not one.

    ``pairs`` are every candidate pair in the order they are tried and ``nodes[i]`` the node of
    pair i. The first ``budget`` pairs (None: all) are tried as by ``trigger_a``. When one passes,
    its node alone is then checked further: its other pairs in order, those inside the budget
    first, then up to ``budget`` more beyond it, until ``min_pairs`` have passed (the node wins:
    the first passing pair's index and count) or the node cannot reach it (it is dropped and the
    search goes on with the next node). So the extra LightGlue calls are spent only on a node
    that already has one pair over th_LG. ``min_pairs = 1`` is ``trigger_a`` itself. ``accept``
    (given the index of the node's first passing pair) has the last word on a node that passed; a
    refused node is dropped like one that could not reach ``min_pairs``.
    """
    limit = len(pairs) if budget is None else min(budget, len(pairs))
    extra = len(pairs) if budget is None else budget
    dropped: set[int] = set()
    for index in range(limit):
        node = nodes[index]
        if node in dropped:
            continue
        matches = int(count(*pairs[index]))
        if matches <= th_lg:
            continue
        passed, spent = 1, 0
        for other in range(index + 1, len(pairs)):
            if passed >= min_pairs or (other >= limit and spent >= extra):
                break
            if nodes[other] != node:
                continue
            spent += other >= limit
            passed += int(count(*pairs[other])) > th_lg
        if passed >= min_pairs and (accept is None or accept(index)):
            return index, matches
        dropped.add(node)
    return None


def trigger_b(score: float | np.ndarray | None, th_sim: float) -> bool | np.ndarray:
    """Trigger b: score_L strictly above th_sim (elementwise for an array of scores)."""
    if score is None:
        return False
    return np.asarray(score) > th_sim


def member_scores(sim: np.ndarray, submap_lengths: Sequence[int], top_k: int = 3) -> np.ndarray:
    """(S,): score_L of the query against each window submap alone (median over its keyframes of
    their top-k means), which is what the vote gives for a node of that one submap."""
    per = topk_mean_per_submap(sim, np.asarray(submap_lengths, np.int64), top_k)
    return np.median(per, axis=0) if per.shape[0] else np.zeros(per.shape[1], np.float32)


def majority_agrees(members: Sequence[int], agrees: Callable[[int], bool]) -> bool:
    """True when ``agrees`` holds for more than half of ``members`` (asked in order, stopping as
    soon as the answer is certain, so costly checks run only while they can change it)."""
    need = len(members) // 2 + 1
    yes = 0
    for asked, member in enumerate(members, start=1):
        yes += bool(agrees(member))
        if yes >= need:
            return True
        if yes + len(members) - asked < need:
            return False
    return False
