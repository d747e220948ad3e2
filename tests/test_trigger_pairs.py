"""Trigger a with several image pairs per node (``lg_min_pairs``) on the tiny colon, with the
simulator's ground truth as LightGlue, so the right answer of every pair is known."""

from __future__ import annotations

import numpy as np

from colonslam.evaluation.oracle import GroundTruthMatcher, Knowledge
from colonslam.io.sequence import read_sequence
from colonslam.sim.groundtruth import read_ground_truth
from colonslam.topo.config import SLAMConfig
from colonslam.topo.scoring import sample_indices
from colonslam.topo.slam import map_sequence


def decisions(sequence, knowledge, level, min_pairs):
    # per image: a matcher that fires on any common wall (not at the measured rates), and the
    # paper's acceptance, so that only the trigger's pair rule is under test
    matcher = GroundTruthMatcher(knowledge, level, rates=((0.0, 0.0), (knowledge.keyframe_threshold, 1.0)))
    config = SLAMConfig(mode="lightglue", lg_min_pairs=min_pairs, acceptance="best")
    tmap = map_sequence(sequence, config, None, matcher)
    return tmap, [(d.node, d.new_node, d.trigger) for d in tmap.decisions]


def test_a_real_place_passes_either_way_a_single_shared_view_does_not(tiny_sequence):
    sequence = read_sequence(tiny_sequence)
    knowledge = Knowledge.from_ground_truth(read_ground_truth(tiny_sequence))
    # LightGlue that fires on every pair of one place: two pairs are there whenever one is
    assert decisions(sequence, knowledge, "submap", 1)[1] == decisions(sequence, knowledge, "submap", 2)[1]

    # LightGlue that fires when two images saw common wall: a node is taken only with two such pairs
    sampled = {s.id: [knowledge.keyframe_index(s.keyframes[i]) for i in sample_indices(len(s.keyframes))]
               for s in sequence.submaps}

    def passing(submap, node_submaps):
        rows = sampled[submap]
        cols = [k for s in node_submaps for k in sampled[s]]
        return int((knowledge.keyframe_overlap[np.ix_(rows, cols)] >= knowledge.keyframe_threshold).sum())

    one_map, one = decisions(sequence, knowledge, "keyframe", 1)
    two_map, two = decisions(sequence, knowledge, "keyframe", 2)
    assert any(t == "lightglue" for _, _, t in two)  # the colon does exercise trigger a
    members: dict[int, list[int]] = {}
    for d in two_map.decisions:
        if d.trigger == "lightglue":
            assert passing(d.submap, members[d.node]) >= 2, d
        members.setdefault(d.node, []).append(d.submap)
    differ = [k for k, (a, b) in enumerate(zip(one, two)) if a != b]
    if differ:  # the first decision that changed was a node with a single covisible pair
        first = one_map.decisions[differ[0]]
        earlier = [d.submap for d in one_map.decisions[:differ[0]] if d.node == first.node]
        assert first.trigger == "lightglue" and passing(first.submap, earlier) == 1
