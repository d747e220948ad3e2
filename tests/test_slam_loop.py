"""Each rule of the loop (docs/algorithm.md) on constructed similarities and match counts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from topo_fakes import TableMatcher, TableScorer, make_submap

from colonslam.errors import ConfigError
from colonslam.topo.config import SLAMConfig
from colonslam.topo.scoring import (
    coverage,
    largest_covisible_set,
    max_per_node,
    reached_by,
    sample_indices,
    topk_mean_per_submap,
    vote,
    voting_scores,
)
from colonslam.topo.settings import unbudgeted
from colonslam.topo.slam import ColonSLAM
from colonslam.topo.store import MatchMemo, SimilarityMemo


def places_sim(place_of: dict[int, int], same: float = 0.99, other: float = 0.1):
    """Keyframes of submaps labelled with the same place are similar; unlabelled submaps are unique."""
    return lambda q, r: same if place_of.get(q[0], ("q", q[0])) == place_of.get(r[0], ("r", r[0])) else other


def run(config, scorer, matcher=None, n=None, sizes=None):
    """The loop over made-up submaps; a table matcher is asked every pair (no profile's budgets)."""
    slam = ColonSLAM(dataclasses.replace(config, **unbudgeted(config)), scorer, matcher)
    n = n if n is not None else len(sizes)
    for i in range(n):
        slam.process(make_submap(i, sizes[i] if sizes else 5))
    return slam


# --- pure scoring functions, numbers worked out by hand
def test_topk_mean_uses_top_three_and_short_submaps_average_what_they_have():
    sim = np.array([[0.9, 0.1, 0.8, 0.7, 0.2, 0.5, 0.3]], np.float32)
    scores = topk_mean_per_submap(sim, np.array([5, 2]), k=3)
    assert scores[0, 0] == pytest.approx((0.9 + 0.8 + 0.7) / 3)
    assert scores[0, 1] == pytest.approx((0.5 + 0.3) / 2)


def test_node_score_is_max_over_its_submaps():
    per_submap = np.array([[0.2, 0.9, 0.4], [0.7, 0.1, 0.3]], np.float32)
    np.testing.assert_allclose(max_per_node(per_submap, np.array([2, 1])), [[0.9, 0.4], [0.7, 0.3]])


def test_vote_median_of_most_voted_and_tie_goes_to_higher_median():
    scores = np.array([[0.9, 0.1], [0.8, 0.2], [0.5, 0.1], [0.1, 0.99]], np.float32)
    verdict = vote(scores)
    assert verdict.best == 0 and verdict.score_l == pytest.approx(0.8)  # median of 0.9, 0.8, 0.5
    tie = vote(np.array([[0.6, 0.1], [0.7, 0.2], [0.1, 0.9], [0.2, 0.97]], np.float32))
    assert tie.best == 1 and tie.score_l == pytest.approx((0.9 + 0.97) / 2)
    assert [c.votes for c in tie.ranking] == [2, 2]


def test_reached_by_is_the_score_that_a_fraction_of_entries_reach():
    scores = np.array([0.9, 0.5, 0.7, 0.6, 0.8], np.float32)
    assert reached_by(scores, 0.7) == pytest.approx(0.6)  # 3.5 of 5 asked: the 4th best
    assert reached_by(scores, 0.0) == pytest.approx(0.9) and reached_by(scores, 1.0) == pytest.approx(0.5)
    np.testing.assert_allclose(reached_by(np.array([[0.1, 1.0], [0.3, 0.2]]), 0.5), [0.3, 1.0])


def test_coverage_rejects_a_shared_strip_that_the_vote_accepts():
    # Two query keyframes saw submap A's wall (0.99); the other two saw B a little (0.6), A hardly.
    sim = np.array([[0.99] * 4 + [0.05] * 4, [0.99] * 4 + [0.05] * 4,
                    [0.1] * 4 + [0.6] * 4, [0.1] * 4 + [0.6] * 4], np.float32)
    lengths, nodes = np.array([4, 4]), np.array([1, 1])
    paper = vote(max_per_node(topk_mean_per_submap(sim, lengths, 3), nodes))
    assert paper.best == 0 and paper.score_l == pytest.approx(0.99)  # 2 votes each: the higher median wins
    covered = coverage(sim, lengths, nodes, top_k=3, fraction=0.7)
    assert covered.best == 0 and covered.score_l == pytest.approx(0.1)  # 3 of 4 query keyframes must agree
    assert [c.votes for c in covered.ranking] == [2, 2] and covered.ranking[1].score == pytest.approx(0.05)


def test_coverage_asks_the_map_submap_too():
    # Both query keyframes see the first two of submap C's six keyframes; the other four see nothing.
    sim = np.array([[0.99, 0.99, 0.05, 0.05, 0.05, 0.05]] * 2, np.float32)
    assert vote(topk_mean_per_submap(sim, np.array([6]), 1)).score_l == pytest.approx(0.99)
    assert coverage(sim, np.array([6]), np.array([1]), top_k=1, fraction=0.7).score_l == pytest.approx(0.05)


def test_coverage_of_a_node_is_its_best_submap_and_ranks_nodes_by_score():
    # Node 0 = submaps E (unrelated) and D (the same wall, one weak pair); node 1 = submap F (0.5).
    d = np.full((3, 3), 0.97, np.float32)
    d[0, 1] = 0.2
    sim = np.concatenate([np.full((3, 2), 0.1, np.float32), d, np.full((3, 3), 0.5, np.float32)], axis=1)
    verdict = coverage(sim, np.array([2, 3, 3]), np.array([2, 1]), top_k=1, fraction=0.7)
    assert verdict.best == 0 and verdict.score_l == pytest.approx(0.97)
    assert [(c.node, round(c.score, 2)) for c in verdict.ranking] == [(0, 0.97), (1, 0.5)]


def test_voting_scores_are_fractions_of_pairs_above_threshold():
    sim = np.array([[0.96, 0.2, 0.99], [0.97, 0.96, 0.1]], np.float32)
    assert voting_scores(sim, np.array([2, 1]), 0.95).tolist() == pytest.approx([3 / 4, 1 / 2])


def test_largest_mutually_covisible_set_and_samples():
    sim = np.full((5, 5), 0.99, np.float32)
    sim[4, :] = sim[:, 4] = 0.1  # keyframe 4 sees nothing
    sim[0, 3] = 0.5  # one direction only breaks mutual covisibility of 0 and 3
    assert largest_covisible_set(sim, 0.95).tolist() in ([0, 1, 2], [1, 2, 3])
    assert sample_indices(15) == [0, 7, 14] and sample_indices(2) == [0, 1] and sample_indices(1) == [0]


# --- the loop
def test_the_coverage_rule_in_the_loop_keeps_a_shared_strip_apart():
    # Submap 2's first three keyframes saw submap 0's wall, its last two nothing known; submap 3 is
    # all of submap 0's place. The vote merges 2 (most keyframes vote node 0, median 0.99).
    def sim(q, r):
        if r[0] == 0 and (q[0] == 3 or (q[0] == 2 and q[1] < 3)):
            return 0.99
        return 0.1
    paper = run(SLAMConfig(mode="network", th_sim=0.95, acceptance="best"), TableScorer(sim), n=4)
    assert paper.map.nodes == [[0, 2, 3], [1]]
    covered = run(SLAMConfig(mode="network", th_sim=0.95, score_rule="coverage"), TableScorer(sim), n=4)
    assert covered.map.nodes == [[0, 3], [1], [2]]
    assert covered.map.decisions[3].score_l == pytest.approx(0.99)
    for bad in ({"score_rule": "median"}, {"coverage_fraction": 1.5}):
        with pytest.raises(ConfigError):
            SLAMConfig(**bad)


def test_first_submap_creates_node_zero_and_new_places_chain_with_edges():
    slam = run(SLAMConfig(mode="network"), TableScorer(places_sim({})), n=4)
    assert slam.map.nodes == [[0], [1], [2], [3]]
    assert slam.map.edges == [(0, 1), (1, 2), (2, 3)]
    first = slam.map.decisions[0]
    assert first.trigger == "first" and first.new_node and first.previous_position is None
    assert [d.trigger for d in slam.map.decisions[1:]] == ["none"] * 3
    assert all(d.elapsed_ms > 0 and d.cpu_ms > 0 for d in slam.map.decisions)


def test_window_limits_search_to_m_hops_and_no_prior_searches_everything():
    place_of = {0: 0, 8: 0}  # submap 8 revisits the place of submap 0, 7 hops back along the chain
    with_prior = run(SLAMConfig(mode="network", m=5), TableScorer(places_sim(place_of)), n=9)
    last = with_prior.map.decisions[-1]
    assert last.window == [2, 3, 4, 5, 6, 7] and last.new_node
    no_prior = run(SLAMConfig(mode="network", prior=False), TableScorer(places_sim(place_of)), n=9)
    last = no_prior.map.decisions[-1]
    assert last.window == list(range(8)) and last.node == 0 and last.trigger == "network"
    assert (0, 7) in no_prior.map.edges


def test_window_radius_m_is_inclusive():
    place_of = {0: 0, 3: 0}
    slam = run(SLAMConfig(mode="network", m=2), TableScorer(places_sim(place_of)), n=4)
    assert slam.map.decisions[-1].window == [0, 1, 2] and slam.map.decisions[-1].node == 0


def test_top3_mean_not_max_decides():
    def sim(q, r):  # submap 1's keyframes match only two of submap 0's keyframes well
        if q[0] == 1 and r[0] == 0:
            return 0.99 if r[1] < good else 0.1
        return 0.1
    good = 2
    assert run(SLAMConfig(mode="network"), TableScorer(sim), n=2).map.nodes == [[0], [1]]
    good = 3
    slam = run(SLAMConfig(mode="network"), TableScorer(sim), n=2)
    assert slam.map.nodes == [[0, 1]] and slam.map.decisions[1].score_l == pytest.approx(0.99)


def test_max_over_submaps_of_a_node():
    # Submaps 0 and 2 are place A, 1 is B; 3 matches only submap 2 of node A (not submap 0).
    def sim(q, r):
        pair = {q[0], r[0]}
        return 0.99 if pair in ({0, 2}, {2, 3}) else 0.1
    slam = run(SLAMConfig(mode="network", acceptance="best"), TableScorer(sim), n=4)
    assert slam.map.nodes == [[0, 2, 3], [1]]
    # the place check asks node A's other member too: 3 does not look like 0, so it starts a node
    assert run(SLAMConfig(mode="network", acceptance="majority"), TableScorer(sim), n=4).map.nodes == [[0, 2], [1], [3]]


def test_most_voted_node_and_median_decide_score_l():
    # Submap 2: three keyframes vote node 0 (scores 0.96, 0.97, 0.98), two vote node 1 (0.99 each).
    table = {0: 0.96, 1: 0.97, 2: 0.98}
    def sim(q, r):
        if q[0] != 2:
            return 0.1
        if q[1] < 3:
            return table[q[1]] if r[0] == 0 else 0.05
        return 0.99 if r[0] == 1 else 0.05
    slam = run(SLAMConfig(mode="network", th_sim=0.95), TableScorer(sim), n=3)
    decision = slam.map.decisions[2]
    assert decision.node == 0 and decision.score_l == pytest.approx(0.97)
    assert decision.candidates[0] == {"node": 0, "score": pytest.approx(0.97), "votes": 3}
    assert decision.candidates[1]["node"] == 1 and decision.candidates[1]["votes"] == 2
    slam = run(SLAMConfig(mode="network", th_sim=0.975), TableScorer(sim), n=3)
    assert slam.map.decisions[2].new_node  # node 1's higher 0.99 does not count: it got fewer votes


def test_trigger_a_alone_lightglue_strictly_above_threshold():
    scorer = TableScorer(lambda q, r: 0.1)
    for count, localized in ((100, False), (101, True)):
        matcher = TableMatcher(lambda a, b, c=count: c if {a[0], b[0]} == {0, 2} else 0)
        slam = run(SLAMConfig(mode="full", prior=False), scorer, matcher, n=3)
        last = slam.map.decisions[-1]
        assert (last.node == 0) is localized
        if localized:
            assert last.trigger == "lightglue" and last.lg_matches == 101 and last.score_l == pytest.approx(0.1)


def test_trigger_b_alone():
    slam = run(SLAMConfig(mode="full"), TableScorer(places_sim({0: 0, 2: 0})), TableMatcher(lambda a, b: 5), n=3)
    last = slam.map.decisions[-1]
    assert last.node == 0 and last.trigger == "network" and last.lg_matches is None


def test_lightglue_preferred_when_triggers_disagree():
    scorer = TableScorer(places_sim({0: 0, 3: 0}))  # network says node 0
    matcher = TableMatcher(lambda a, b: 300 if {a[0], b[0]} == {1, 3} else 0)  # LightGlue says node 1
    slam = run(SLAMConfig(mode="full"), scorer, matcher, n=4)
    assert slam.map.decisions[-1].node == 1 and slam.map.decisions[-1].trigger == "lightglue"


def test_lightglue_follows_network_ranking_and_stops_at_first_success():
    # Network ranks node 1 best, then node 0; LightGlue would succeed on both.
    def sim(q, r):
        return {(3, 1): 0.9, (3, 0): 0.6}.get((q[0], r[0]), 0.1)
    matcher = TableMatcher(lambda a, b: 500 if a[0] == 3 and b[0] in (0, 1) else 0)
    slam = run(SLAMConfig(mode="full"), TableScorer(sim), matcher, n=4)
    decision = slam.map.decisions[-1]
    assert decision.node == 1 and decision.trigger == "lightglue"
    later = [p for p in matcher.pairs if p[0][0] == 3]
    assert len(later) == 1 and later[0][1][0] == 1  # first pair tried hit node 1: nothing else matched


def test_lightglue_mode_tries_first_middle_last_only():
    matcher = TableMatcher(lambda a, b: 0)
    slam = run(SLAMConfig(mode="lightglue"), None, matcher, sizes=[7, 9])
    pairs = set(matcher.pairs)
    assert pairs == {((1, i), (0, j)) for i in (0, 4, 8) for j in (0, 3, 6)}
    assert slam.map.decisions[1].score_l is None and slam.map.decisions[1].new_node


def test_lightglue_mode_without_prior_reaches_beyond_the_window():
    matcher = TableMatcher(lambda a, b: 200 if {a[0], b[0]} == {0, 8} else 0)
    assert run(SLAMConfig(mode="lightglue", m=5), None, matcher, n=9).map.decisions[-1].new_node
    assert run(SLAMConfig(mode="lightglue", prior=False), None, matcher, n=9).map.decisions[-1].node == 0


def test_no_self_edge_and_edge_to_distant_node():
    # 0 A, 1 B, 2 B (stays in node 1: no new edge), 3 A (edge 1-0 already exists), 4 C, 5 B: edge 4-1.
    place_of = {0: 0, 1: 1, 2: 1, 3: 0, 5: 1}
    slam = run(SLAMConfig(mode="network"), TableScorer(places_sim(place_of)), n=6)
    assert slam.map.nodes == [[0, 3], [1, 2, 5], [4]]
    assert slam.map.edges == [(0, 1), (0, 2), (1, 2)]
    assert all(a != b for a, b in slam.map.edges)
    assert [d.previous_position for d in slam.map.decisions] == [None, 0, 1, 1, 0, 2]


def test_voting_needs_votes_and_lightglue_verification():
    place_of = {0: 0, 2: 0}
    ok = TableMatcher(lambda a, b: 200)
    slam = run(SLAMConfig(mode="voting"), TableScorer(places_sim(place_of, same=0.99)), ok, n=3)
    assert slam.map.decisions[-1].node == 0 and slam.map.decisions[-1].score_l == pytest.approx(1.0)
    refuse = TableMatcher(lambda a, b: 10)
    slam = run(SLAMConfig(mode="voting"), TableScorer(places_sim(place_of, same=0.99)), refuse, n=3)
    assert slam.map.decisions[-1].new_node
    few_votes = TableScorer(lambda q, r: 0.99 if q[0] == 2 and r[0] == 0 and r[1] < 2 else 0.1)
    ok = TableMatcher(lambda a, b: 200)
    slam = run(SLAMConfig(mode="voting", vote_threshold=0.5), few_votes, ok, n=3)
    assert slam.map.decisions[-1].new_node  # 2 of 5 keyframes above th_sim: 0.4 of pairs <= 0.5
    assert not [p for p in ok.pairs if p[0][0] == 2]  # below the vote threshold LightGlue never runs


def test_covisibility_filter_drops_outlier_keyframes():
    # Keyframe 4 of every submap is junk (say, blurred): unlike its own submap's other keyframes,
    # but similar to every keyframe of other submaps.
    def sim(q, r):
        junk = q[1] == 4 or r[1] == 4
        if q[0] == r[0]:
            return 0.1 if junk else 0.99
        return 0.99 if junk else 0.1
    plain = SLAMConfig(mode="network", th_sim=0.95, top_k=1)
    assert run(plain, TableScorer(sim), n=2).map.nodes == [[0, 1]]  # fooled by the junk keyframe
    filtered = SLAMConfig(mode="network", th_sim=0.95, top_k=1, covisibility_filter=True)
    slam = run(filtered, TableScorer(sim), n=2)
    assert slam.map.nodes == [[0], [1]]
    assert slam.store.length(0) == 4


def test_descriptors_computed_once_and_one_similarity_call_per_submap():
    scorer = TableScorer(places_sim({0: 0, 5: 0}))
    slam = run(SLAMConfig(mode="network"), scorer, n=8)
    assert sorted(scorer.describe_calls) == sorted({(s, k) for s in range(8) for k in range(5)})
    assert scorer.similarity_calls == 7  # one batched call per submap after the first
    assert len(slam.store) == 40


def test_memos_reproduce_decisions_and_save_work():
    scorer = TableScorer(places_sim({0: 0, 4: 0, 1: 1, 6: 1}))
    memo = SimilarityMemo()
    runs = [ColonSLAM(SLAMConfig(mode="network", th_sim=t), scorer, memo=memo) for t in (0.95, 0.5)]
    for slam in runs:
        for i in range(8):
            slam.process(make_submap(i))
    plain = run(SLAMConfig(mode="network", th_sim=0.95), TableScorer(places_sim({0: 0, 4: 0, 1: 1, 6: 1})), n=8)
    assert runs[0].map.nodes == plain.map.nodes and memo.hits > 0
    matcher = TableMatcher(lambda a, b: 150 if {a[0], b[0]} in ({0, 4}, {1, 6}) else 0)
    plain = run(SLAMConfig(mode="lightglue"), None, matcher, n=8)
    shared = MatchMemo()
    maps = []
    for _ in range(2):
        matcher.pairs.clear()
        again = ColonSLAM(SLAMConfig(mode="lightglue", lg_max_pairs=0, lg_min_pairs=1), None, matcher,
                          match_memo=shared)
        for i in range(8):
            again.process(make_submap(i))
        maps.append(again.map.nodes)
    assert maps[0] == maps[1] == plain.map.nodes == [[0, 4], [1, 6], [2], [3], [5], [7]]
    assert matcher.pairs == []  # the second run matched nothing anew


def test_missing_models_are_config_errors():
    with pytest.raises(ConfigError):
        ColonSLAM(SLAMConfig(mode="full"), TableScorer(lambda q, r: 0.0), None)
    with pytest.raises(ConfigError):
        ColonSLAM(SLAMConfig(mode="network"), None, None)
    with pytest.raises(ConfigError):
        SLAMConfig(mode="nope")


def test_lightglue_pairs_most_similar_first_and_budgets():
    # Submap 2 vs node 0: its keyframe 4 is most similar to keyframe 2 of submap 0 (the middle one).
    def sim(q, r):
        if q[0] == 2 and r[0] == 0:
            return 0.9 if (q[1], r[1]) == (4, 2) else 0.5
        return 0.1
    matcher = TableMatcher(lambda a, b: 0)
    run(SLAMConfig(mode="full"), TableScorer(sim), matcher, n=3)
    tried = [p for p in matcher.pairs if p[0][0] == 2]
    assert tried[0] == ((2, 4), (0, 2)) and len(tried) == 2 * 9  # every sampled pair of both nodes
    matcher.pairs.clear()
    run(SLAMConfig(mode="full", lg_max_pairs=4), TableScorer(sim), matcher, n=3)
    assert len([p for p in matcher.pairs if p[0][0] == 2]) == 4
    matcher.pairs.clear()
    run(SLAMConfig(mode="full", lg_max_nodes=1), TableScorer(sim), matcher, n=3)
    assert {p[1][0] for p in matcher.pairs if p[0][0] == 2} == {0}  # only the best-ranked node
    matcher.pairs.clear()
    run(SLAMConfig(mode="lightglue", lg_max_pairs=5), None, matcher, n=3)
    tried = [p for p in matcher.pairs if p[0][0] == 2]
    assert len(tried) == 5 and {p[1][0] for p in tried} == {1}  # the nearest node's pairs, then the cap



def test_screen_cap_keeps_the_most_similar_pairs_of_the_window_in_node_order():
    top = {((2, 4), (0, 2)): 0.9, ((2, 2), (1, 4)): 0.8, ((2, 0), (0, 0)): 0.7, ((2, 0), (1, 0)): 0.6}

    def sim(q, r):
        if q[0] == 2:
            return top.get((q, r), 0.2)
        return 0.1
    matcher = TableMatcher(lambda a, b: 0)
    slam = run(SLAMConfig(mode="full", lg_max_screened=4), TableScorer(sim), matcher, n=3)
    tried = [p for p in matcher.pairs if p[0][0] == 2]
    assert set(tried) == set(top)  # 4 of the 18 candidate pairs: the most similar ones
    nodes = [p[1][0] for p in tried]
    assert nodes == sorted(nodes, key=nodes.index)  # grouped by node, as the ranking orders them
    for node in (0, 1):
        mine = [top[p] for p in tried if p[1][0] == node]
        assert mine == sorted(mine, reverse=True)
    assert slam.recorded_config()["lg_max_screened_used"] == 4
    matcher.pairs.clear()
    run(SLAMConfig(mode="full", lg_max_screened=0), TableScorer(sim), matcher, n=3)
    assert len([p for p in matcher.pairs if p[0][0] == 2]) == 18  # 0: no cap, as in the paper
    lightglue = run(SLAMConfig(mode="lightglue", lg_max_screened=4), None, TableMatcher(lambda a, b: 0), n=3)
    assert len([p for p in lightglue.matcher.pairs if p[0][0] == 2]) == 9 * 2  # no similarity: no cap
    assert lightglue.recorded_config()["lg_max_screened_used"] is None

def test_rules_by_name():
    from colonslam.topo.map import Decision, TopologicalMap
    from colonslam.topo.rules import search_window, trigger_a, trigger_b

    tmap = TopologicalMap()
    for submap in range(4):  # a chain 0-1-2-3, then submap 4 back in node 1
        tmap.apply(Decision(submap=submap, node=None, new_node=True, trigger="first" if submap == 0 else "none"))
    tmap.apply(Decision(submap=4, node=1, new_node=False, trigger="network"))
    assert tmap.nodes == [[0], [1, 4], [2], [3]] and tmap.edges == [(0, 1), (1, 2), (1, 3), (2, 3)]
    window = search_window(tmap, 0, 1)
    assert window.nodes == [0, 1] and window.lightglue_order == [0, 1]
    assert search_window(tmap, 0, 2).lightglue_order == [0, 1, 3, 2]  # nearest first, then newest
    assert search_window(tmap, 0, None).lightglue_order == [3, 2, 1, 0]
    tried = []
    counts = {("q", "a"): 100, ("q", "b"): 101, ("q", "c"): 500}
    found = trigger_a([("q", "a"), ("q", "b"), ("q", "c")], lambda a, b: tried.append(b) or counts[a, b], 100)
    assert found == (1, 101) and tried == ["a", "b"]
    assert not trigger_b(0.95, 0.95) and trigger_b(0.951, 0.95) and not trigger_b(None, 0.5)
    assert trigger_b(np.array([0.9, 0.99]), 0.95).tolist() == [False, True]


# --- trigger a with several pairs per node (lg_min_pairs; the cpu profile's rule, not the paper's)
def test_confirmed_trigger_a_needs_pairs_in_one_node_and_spends_extra_pairs_only_there():
    from colonslam.topo.rules import trigger_a, trigger_a_confirmed

    counts = {"a1": 150, "a2": 20, "a3": 30, "b1": 120, "b2": 101, "c1": 500}
    pairs = [(k, None) for k in ("a1", "a2", "b1", "a3", "b2", "c1")]
    nodes = [0, 0, 1, 0, 1, 2]
    asked: list[str] = []

    def count(a, _):
        asked.append(a)
        return counts[a]

    assert trigger_a_confirmed(pairs, nodes, count, 100, 1) == trigger_a(pairs, count, 100) == (0, 150)
    asked.clear()
    # node 0 has one pair over 100 (a1) and is dropped after its own pairs; node 1 has two: it wins
    assert trigger_a_confirmed(pairs, nodes, count, 100, 2) == (2, 120)
    assert asked == ["a1", "a2", "a3", "b1", "b2"]  # node 0's pairs, then node 1's; c1 never asked
    asked.clear()
    # budget 3: a1 passes and node 0 may look up to 3 pairs further (a2, a3: not enough); b1
    # passes inside the budget and node 1 confirms with b2 beyond it
    assert trigger_a_confirmed(pairs, nodes, count, 100, 2, budget=3) == (2, 120)
    asked.clear()
    # budget 1: the one budgeted pair passes, node 0 gets one more pair of its own, and that is all
    assert trigger_a_confirmed(pairs, nodes, count, 100, 2, budget=1) is None
    assert asked == ["a1", "a2"]
    assert trigger_a_confirmed(pairs, nodes, count, 100, 3) is None  # no node has three


def test_a_submap_sharing_one_strip_of_wall_is_not_localized_a_revisit_is():
    """Submap 2 shares only its first image with the last one of submap 1 (the strip of wall two
    consecutive submaps see around a tracking loss): one pair over th_LG. Submap 3 revisits
    submap 0: every pair of their first/middle/last images matches. The paper's rule (one pair)
    puts submap 2 in node 1; two pairs per node keep it out and still localize submap 3."""
    def count(q, r):
        if (q, r) == ((2, 0), (1, 4)):
            return 250
        return 180 if {q[0], r[0]} == {0, 3} else 10
    for min_pairs, expected in ((1, [True, True]), (2, [False, True])):
        matcher = TableMatcher(count)
        slam = run(SLAMConfig(mode="lightglue", lg_min_pairs=min_pairs), None, matcher, n=4)
        two, three = slam.map.decisions[2], slam.map.decisions[3]
        assert [two.node == 1, three.node == 0] == expected, min_pairs
        assert three.trigger == "lightglue" and three.lg_matches == 180
        if min_pairs == 2:
            assert two.new_node and two.trigger == "none"
            assert slam.map.config["lg_min_pairs_used"] == 2
            # submap 2: all 9 pairs of node 1 (one passes, its 8 others cannot confirm), then node 0's
            assert len([p for p in matcher.pairs if p[0][0] == 2]) == 18
