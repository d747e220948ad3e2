"""Map corrections: a person's move / split / merge, replayed after the decisions, saved and reloaded."""

from __future__ import annotations

import json
import random

import pytest

from colonslam.errors import MapError
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.corrections import Correction, describe
from colonslam.topo.map import Decision, corrected, load_map, replay, save_map


def random_decisions(seed: int, n: int = 30) -> list[Decision]:
    rng = random.Random(seed)
    decisions, nodes = [], 0
    for s in range(n):
        if s == 0 or rng.random() < 0.4:
            decisions.append(Decision(s, nodes, True, "first" if s == 0 else "none"))
            nodes += 1
        elif rng.random() < 0.1:
            decisions.append(Decision(s, None, False, "none", adds_edge=False))  # lost (map reuse)
        else:
            decisions.append(Decision(s, rng.randrange(nodes), False, "lightglue", lg_matches=rng.randrange(300),
                                      adds_edge=rng.random() < 0.9))
    return decisions


@pytest.mark.parametrize("seed", range(5))
def test_no_corrections_is_the_replay(seed):
    decisions = random_decisions(seed)
    a, b = replay(decisions), corrected(decisions, [])
    assert (a.nodes, a.edges, a.position) == (b.nodes, b.edges, b.position)
    # and the generic placement reproduces replay too (a correction list that changes nothing)
    first = a.nodes[0][0]
    noop = Correction("move", [a.nodes[0][-1]], target=first) if len(a.nodes[0]) > 1 else None
    if noop:
        c = corrected(decisions, [noop])
        assert (c.nodes, c.edges, c.position) == (a.nodes, a.edges, a.position)


def example() -> list[Decision]:
    # places: A = {0, 3}, B = {1, 4}, C = {2}; the algorithm put 4 into A (a false localization)
    return [Decision(0, 0, True, "first"), Decision(1, 1, True, "none"), Decision(2, 2, True, "none"),
            Decision(3, 0, False, "lightglue", lg_matches=200), Decision(4, 0, False, "network", score_l=0.7)]


def test_move_split_merge_renumber_and_recompute_edges():
    decisions = example()
    base = replay(decisions)
    assert base.nodes == [[0, 3, 4], [1], [2]] and base.edges == [(0, 1), (0, 2), (1, 2)]

    moved = corrected(decisions, [Correction("move", [4], target=1)])
    assert moved.nodes == [[0, 3], [1, 4], [2]]
    assert moved.edges == [(0, 1), (0, 2), (1, 2)] and moved.position == 1

    labels = CovisibilityLabels([[0, 3], [1, 4], [2]])
    assert evaluate_nodes(base.nodes, labels).fp == 1 and evaluate_nodes(moved.nodes, labels).fp == 0

    split = corrected(decisions, [Correction("split", [3, 4])])
    assert split.nodes == [[0], [1], [2], [3, 4]]  # the new node is numbered by its first submap
    merged = corrected(decisions, [Correction("merge", [2], target=1)])
    assert merged.nodes == [[0, 3, 4], [1, 2]] and merged.edges == [(0, 1)]
    # corrections compose, in submap ids: split 1's node... then merge it back
    both = corrected(decisions, [Correction("split", [3, 4]), Correction("merge", [3, 4], target=0)])
    assert both.nodes == base.nodes and both.edges == base.edges
    new_node = corrected(decisions, [Correction("move", [1])])  # a node of one submap, moved anew
    assert new_node.nodes == base.nodes


@pytest.mark.parametrize("bad, message", [
    (Correction("move", [9], target=0), "submap 9 is not in the map"),
    (Correction("move", [3], target=3), "cannot join its own node"),
    (Correction("split", [3, 1]), "one node"),
    (Correction("split", [0, 3, 4]), "leave at least one"),
    (Correction("merge", [3], target=1), "every submap"),
    (Correction("merge", [0, 3, 4], target=4), "own node"),
    (Correction("merge", [1, 2], target=0), "two different"),
])
def test_corrections_that_do_not_fit_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        corrected(example(), [bad])


def test_saved_with_version_2_and_reloaded(tmp_path):
    decisions = example()
    plain = replay(decisions)
    save_map(plain, tmp_path / "plain")
    assert json.loads((tmp_path / "plain" / "map.json").read_text())["version"] == 1
    assert "corrections" not in json.loads((tmp_path / "plain" / "map.json").read_text())

    fix = Correction("move", [4], target=1, who="alice", when="2026-01-01T10:00:00+00:00",
                     overrides=[{"submap": 4, "node": 0, "trigger": "network", "score_l": 0.7}])
    tmap = corrected(decisions, [fix])
    save_map(tmap, tmp_path / "fixed")
    document = json.loads((tmp_path / "fixed" / "map.json").read_text())
    assert document["version"] == 2 and document["corrections"][0]["who"] == "alice"
    assert (tmp_path / "fixed" / "results.txt").read_text() == "0: [0, 3]\n1: [1, 4]\n2: [2]\n"
    again = load_map(tmp_path / "fixed")
    assert again.nodes == tmap.nodes and again.corrections == [fix] and again.decisions == decisions
    assert "moved submap 4 into node 1 (alice, 2026-01-01" in describe(fix, {4: 0, 1: 1})

    document["corrections"][0]["target"] = 99  # a correction that no longer fits: one-line error
    (tmp_path / "fixed" / "map.json").write_text(json.dumps(document))
    with pytest.raises(MapError, match="submap 99 is not in the map"):
        load_map(tmp_path / "fixed")
    document["corrections"][0] = {"kind": "move", "submaps": [4], "target": 1, "by": "x"}
    (tmp_path / "fixed" / "map.json").write_text(json.dumps(document))
    with pytest.raises(MapError, match="unknown correction field 'by'"):
        load_map(tmp_path / "fixed")
