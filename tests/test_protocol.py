"""The paper's protocol with pair labels: majority rule on a non-transitive relation, the FN rule,
both label formats, and the loop's place-level acceptance on constructed scores."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from topo_fakes import TableMatcher, TableScorer, make_submap

from colonslam.errors import ConfigError, SequenceError
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.labels import format_pairs, parse_labels, read_labels
from colonslam.io.model import CovisibilityLabels, places_from_pairs
from colonslam.topo.config import SLAMConfig
from colonslam.topo.rules import majority_agrees
from colonslam.topo.slam import ColonSLAM


def test_majority_with_a_non_transitive_relation():
    # 1 shares wall with 0 and with 2, but 0 and 2 share none: a chain, not a place
    labels = CovisibilityLabels.from_pairs({(0, 1), (1, 2)}, 3)
    assert labels.covisible(0, 1) and labels.covisible(2, 1) and not labels.covisible(0, 2)
    outcome = evaluate_nodes([[0, 1, 2]], labels).outcome
    assert outcome == {0: "TN", 1: "TP", 2: "FP"}  # 2 agrees with one of two earlier members: a tie
    assert evaluate_nodes([[1, 2, 0]], labels).outcome == {1: "FN", 2: "TP", 0: "FP"}


def test_first_member_fn_follows_the_place_a_perfect_localizer_builds():
    labels = CovisibilityLabels.from_pairs({(0, 2), (1, 3), (2, 3)}, 4)
    # 3 shares wall with 1 and 2, but no earlier place has it in its majority except 1's own
    assert places_from_pairs(labels.pairs, 4) == [[0, 2], [1, 3]]
    ev = evaluate_nodes([[0], [1], [2], [3]], labels)
    assert ev.outcome == {0: "TN", 1: "TN", 2: "FN", 3: "FN"}
    # a submap covisible with an earlier one that no place could take by majority starts a node rightly
    chain = CovisibilityLabels.from_pairs({(0, 1), (1, 2)}, 3)
    assert chain.places == [[0, 1]] and chain.is_place_start(2)
    assert evaluate_nodes([[0, 1], [2]], chain).outcome == {0: "TN", 1: "TP", 2: "TN"}


def test_a_partition_scores_as_before():
    labels = parse_labels("0-2-4\n1-3\n")
    assert not labels.pairwise and labels.pair_list() == [(0, 2), (0, 4), (1, 3), (2, 4)]
    ev = evaluate_nodes([[0, 2, 3], [1], [4]], labels)
    assert ev.outcome == {0: "TN", 2: "TP", 3: "FP", 1: "TN", 4: "FN"}
    # the same relation given as pairs scores identically
    pairs = parse_labels(format_pairs(labels))
    assert pairs.pairwise and evaluate_nodes([[0, 2, 3], [1], [4]], pairs).outcome == ev.outcome


def test_the_partition_export_never_contradicts_its_pairs():
    pairs = {(0, 3), (1, 3), (2, 5), (3, 6), (0, 6), (4, 7), (1, 6)}
    labels = CovisibilityLabels.from_pairs(pairs, 8)
    ev = evaluate_nodes(labels.places + [[s] for s in range(8) if labels.place_of(s) is None], labels)
    assert ev.fp == 0 and ev.fn == 0


def test_both_label_files_load_and_bad_ones_name_the_line(tmp_path):
    partition = tmp_path / "labels.txt"
    partition.write_text("0-3\n1 - 4 - 5\n\n")
    assert read_labels(partition, 6).places == [[0, 3], [1, 4, 5]]
    pairs = tmp_path / "covisible_pairs.csv"
    pairs.write_text("submap_a,submap_b\n3,0\n4, 1\n\n5,4\n")
    loaded = read_labels(pairs, 6)
    assert loaded.pair_list() == [(0, 3), (1, 4), (4, 5)] and not loaded.covisible(1, 5)
    for text, problem in (("submap_a,submap_b\n1,9\n", "submap 9 is not in the sequence"),
                          ("submap_a,submap_b\n1,1\n", "paired with itself"),
                          ("submap_a,submap_b\n1,2,3\n", "expected two submap ids"),
                          ("submap_a,submap_b\n1,x2\n", "is not a submap id"),
                          ("0-1\n1-2\n", "listed twice")):
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(SequenceError) as caught:
            read_labels(bad, 6)
        assert problem in str(caught.value) and "line" in str(caught.value) and str(bad) in str(caught.value)
    with pytest.raises(SequenceError, match="is a folder"):
        read_labels(tmp_path, 6)


def test_a_sequence_keeps_its_pairs_and_their_partition(tmp_path):
    from hostile import sequence as make_sequence

    from colonslam.io.model import Sequence
    from colonslam.io.sequence import read_sequence, write_sequence

    root = make_sequence(tmp_path / "src", submaps=3)
    seq = read_sequence(root)
    seq.labels = CovisibilityLabels.from_pairs({(0, 1), (1, 2)}, 3)
    out = write_sequence(Sequence(seq.name, seq.root, seq.submaps, labels=seq.labels), tmp_path / "seq")
    assert (tmp_path / "seq" / "covisible_pairs.csv").read_text().splitlines() == ["submap_a,submap_b", "0,1", "1,2"]
    assert (tmp_path / "seq" / "labels.txt").read_text() == "0-1\n"
    again = read_sequence(out.root)
    assert again.labels.pairwise and again.labels.pair_list() == [(0, 1), (1, 2)]


# --- the loop's place-level acceptance on constructed scores
def _run(config, scorer, matcher=None, n=4):
    slam = ColonSLAM(config, scorer, matcher)
    for i in range(n):
        slam.process(make_submap(i))
    return slam


def _chain_scores(q, r):
    """0 and 1 are one place; 2 looks like 1 alone; 3 looks like 0 and 1."""
    pair = {q[0], r[0]}
    return 0.99 if pair in ({0, 1}, {1, 2}, {0, 3}, {1, 3}) else 0.1


def test_the_place_check_refuses_a_node_whose_majority_disagrees():
    best = _run(SLAMConfig(mode="network", th_sim=0.95, acceptance="best"), TableScorer(_chain_scores))
    assert best.map.nodes == [[0, 1, 2, 3]]  # the paper's rule: the best member decides
    majority = _run(SLAMConfig(mode="network", th_sim=0.95, acceptance="majority"), TableScorer(_chain_scores))
    assert majority.map.nodes == [[0, 1, 3], [2]]
    assert majority.map.decisions[2].new_node and majority.map.decisions[3].node == 0
    assert majority.recorded_config()["acceptance_used"] == "majority"


def test_lightglue_confirms_a_member_that_l_does_not():
    # L sees 2 like 0 but hardly like 1 (one keyframe of 1 at 0.5); LightGlue matches 2 with that
    # keyframe of 1, which trigger a never tries (it takes first, middle and last keyframes)
    def sim(q, r):
        pair = {q[0], r[0]}
        if pair in ({0, 1}, {0, 2}):
            return 0.99
        return 0.5 if q[0] == 2 and r == (1, 1) else 0.1
    matcher = TableMatcher(lambda q, r: 150 if q[0] == 2 and r == (1, 1) else 0, threshold=100)
    config = SLAMConfig(mode="full", th_sim=0.95, acceptance="majority", check_pairs=2, lg_min_pairs=1)
    slam = _run(config, TableScorer(sim), matcher, n=3)
    assert slam.map.nodes == [[0, 1, 2]] and slam.map.decisions[2].trigger == "network"
    assert sum(1 for q, r in matcher.pairs if r == (1, 1)) == 1  # the member's most similar pair, once
    without = _run(dataclasses.replace(config, check_pairs=0), TableScorer(sim), matcher, n=3)
    assert without.map.nodes == [[0, 1], [2]]


def test_lightglue_alone_goes_on_to_the_next_node_when_one_is_refused():
    # 3 matches 2 (node 1, alone) and 0 (node 0 = [0, 1], where 1 does not match): node 1 wins
    def count(q, r):
        return 150 if {q[0], r[0]} in ({0, 1}, {2, 3}, {0, 3}) else 0
    slam = _run(SLAMConfig(mode="lightglue", prior=False, acceptance="majority", lg_min_pairs=1, lg_max_pairs=0,
                           check_pairs=3), None, TableMatcher(count, threshold=100))
    assert slam.map.nodes == [[0, 1], [2, 3]]


def test_majority_agrees_stops_as_soon_as_the_answer_is_certain():
    asked = []

    def agrees(m):
        asked.append(m)
        return m != 1
    assert majority_agrees([0, 2, 3, 1], agrees) and asked == [0, 2, 3]
    asked.clear()
    assert not majority_agrees([1, 1, 0], agrees) and asked == [1, 1]
    assert not majority_agrees([], agrees)


def test_paper_profile_keeps_the_papers_rule():
    assert ColonSLAM(SLAMConfig(mode="network", profile="paper", th_sim=0.9), TableScorer(_chain_scores)
                     ).acceptance == "best"
    with pytest.raises(ConfigError):
        SLAMConfig(acceptance="sometimes")


def test_the_image_level_lightglue_oracle_passes_at_the_measured_rates():
    import numpy as np

    from colonslam.evaluation.oracle import PASS_RATE, GroundTruthMatcher, Knowledge, pass_rate

    assert pass_rate(0.0) == PASS_RATE[0][1] and pass_rate(0.95) == PASS_RATE[-1][1]
    assert all(a[1] <= b[1] for a, b in zip(PASS_RATE, PASS_RATE[1:]))  # more shared wall, more passes
    n = 400
    overlap = np.zeros((n, n))
    overlap[:, : n // 2] = 0.9  # half the pairs share most of their wall, half share none
    knowledge = Knowledge({("s", f"{k}.png"): k for k in range(n)}, np.zeros(n, int), np.ones((1, 1)), overlap,
                          0.5, 0.1)
    matcher = GroundTruthMatcher(knowledge, "keyframe", seed=1)
    frames = [make_submap(0, n).keyframes[k] for k in range(n)]
    for k, kf in enumerate(frames):
        kf.image_path = Path("s") / "KeyFrames" / f"{k}.png"
    high = np.mean([matcher.same(frames[i], frames[j]) for i in range(0, n, 7) for j in range(0, n // 2, 5)])
    low = np.mean([matcher.same(frames[i], frames[j]) for i in range(0, n, 7) for j in range(n // 2, n, 5)])
    assert abs(high - pass_rate(0.9)) < 0.05 and low < 0.02
    assert matcher.same(frames[3], frames[10]) == GroundTruthMatcher(knowledge, "keyframe", seed=1).same(
        frames[3], frames[10])  # one draw per image pair, the same every time


def test_the_band_spends_more_lightglue_pairs_where_l_is_unsure():
    # 1 scores 0.9 against 0 (below th_sim 0.95, inside a 0.1 band); LightGlue passes only on the
    # pairs with keyframe 4 of submap 0, the least similar (pairs 21-25 of 25), which the first 6 never reach
    def sim(q, r):
        return (0.9 if r[1] < 4 else 0.85) if {q[0], r[0]} == {0, 1} else 0.1
    matcher = TableMatcher(lambda q, r: 150 if q[0] == 1 and r == (0, 4) else 0, threshold=100)
    config = SLAMConfig(mode="full", th_sim=0.95, lg_images="all", lg_max_pairs=6, lg_min_pairs=1,
                        acceptance="majority", check_pairs=0)
    assert _run(config, TableScorer(sim), matcher, n=2).map.nodes == [[0], [1]]
    first = len(matcher.pairs)
    banded = _run(dataclasses.replace(config, lg_band=0.1, band_pairs=19), TableScorer(sim), matcher, n=2)
    assert banded.map.nodes == [[0, 1]] and banded.map.decisions[1].trigger == "lightglue"
    asked = matcher.pairs[first:]
    assert len(asked) == 6 + 15 and len(set(asked)) == len(asked)  # pairs 7-21 in the band, none twice
    short = _run(dataclasses.replace(config, lg_band=0.1, band_pairs=6), TableScorer(sim), matcher, n=2)
    assert short.map.nodes == [[0], [1]]  # pairs 7-12 do not reach keyframe 4
    outside = _run(dataclasses.replace(config, lg_band=0.01), TableScorer(sim), matcher, n=2)
    assert outside.map.nodes == [[0], [1]]  # 0.9 is not within 0.01 of th_sim: no extra pairs
