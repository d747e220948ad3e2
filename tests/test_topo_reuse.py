"""Map reuse on constructed inputs: window growth and reset, lost state, edges, no new nodes."""

from __future__ import annotations

from pathlib import Path

import pytest
from topo_fakes import TableMatcher, TableScorer, make_submap

from colonslam.errors import MapError
from colonslam.io.model import Sequence, Submap
from colonslam.topo.config import SLAMConfig
from colonslam.topo.reuse import load_localization, localize, save_localization
from colonslam.topo.slam import ColonSLAM


def sequence(ids: list[int], name: str) -> Sequence:
    return Sequence(name=name, root=Path(name), submaps=[Submap(i, str(i), make_submap(k).keyframes)
                                                          for i, k in enumerate(ids)])


def chain_map(n: int):
    scorer = TableScorer(lambda q, r: 0.99 if q[0] == r[0] else 0.1)
    slam = ColonSLAM(SLAMConfig(mode="network"), scorer)
    seq = sequence(list(range(n)), "first")
    slam.run(seq.submaps)
    return slam.map, seq, scorer


def test_reuse_window_grows_resets_and_lost_state_adds_no_edge():
    tmap, first, scorer = chain_map(10)  # nodes 0..9 in a chain
    # Second exploration: image keys 100+ ; q0 sees place 2, q1 place 3, q2..q6 nothing (5 failures),
    # q7 sees place 8 (lost: no edge), q8 nothing, q9 place 6 (2 hops from 8, window m+1: edge 8-6).
    same = {100: 2, 101: 3, 107: 8, 109: 6}
    scorer.sim = lambda q, r: 0.99 if same.get(q[0]) == r[0] or q[0] == r[0] else 0.1
    second = sequence([100, 101, 102, 103, 104, 105, 106, 107, 108, 109], "second")
    result = localize(tmap, first, second, scorer, None, SLAMConfig(mode="network", m=1, lost_after=4))
    nodes = [d.node for d in result.decisions]
    assert nodes == [2, 3, None, None, None, None, None, 8, None, 6]
    d = result.decisions
    assert d[0].window == list(range(10)) and not d[0].adds_edge  # starts lost: whole map, no edge
    assert d[1].window == [1, 2, 3] and d[1].adds_edge
    assert [len(x.window) for x in d[2:7]] == [3, 5, 7, 8, 9]  # grows by one hop per failure
    assert not d[7].adds_edge and result.lost_events == 1  # more than 4 failures: lost
    assert d[8].window == [7, 8, 9]  # reset after the success
    assert d[9].window == [6, 7, 8, 9] and d[9].adds_edge
    assert result.edges_added == [(6, 8)]
    assert all(not x.new_node for x in d) and len(tmap.nodes) == 10  # saved map untouched
    assert result.results_text().splitlines()[:3] == ["0: 2", "1: 3", "2: -1"]


def test_reuse_with_start_node_and_extension_by_localized_submaps():
    tmap, first, scorer = chain_map(4)
    # q0 sees place 1; q1 is only similar to q0 (not to any map submap): found through q0's node.
    scorer.sim = lambda q, r: 0.99 if (q[0], r[0]) in ((100, 1), (101, 100)) else 0.1
    second = sequence([100, 101], "second")
    result = localize(tmap, first, second, scorer, None, SLAMConfig(mode="network", acceptance="best"), start_node=1)
    assert [d.node for d in result.decisions] == [1, 1] and result.decisions[0].adds_edge
    with pytest.raises(MapError):
        localize(tmap, first, second, scorer, None, SLAMConfig(mode="network"), start_node=7)


def test_reuse_lightglue_mode_and_output_round_trip(tmp_path):
    tmap, first, _ = chain_map(3)
    matcher = TableMatcher(lambda a, b: 400 if (a[0], b[0]) == (100, 2) else 0)
    result = localize(tmap, first, sequence([100, 101], "second"), None, matcher, SLAMConfig(mode="lightglue"))
    assert [d.node for d in result.decisions] == [2, None]
    assert result.decisions[0].trigger == "lightglue" and result.decisions[0].lg_matches == 400
    out = save_localization(result, tmp_path / "loc", tmp_path / "map", tmp_path / "seq")
    data, decisions = load_localization(out)
    assert decisions == result.decisions and data["summary"]["localized"] == 1
    assert (out / "results.txt").read_text() == "0: 2\n1: -1\n"
    with pytest.raises(MapError):
        load_localization(tmp_path / "nothing")
