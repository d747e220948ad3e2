"""The map folder: save/load round trip, replay, GraphML export, and clear errors on bad files."""

from __future__ import annotations

import json

import networkx as nx
import pytest
from topo_fakes import TableScorer, make_submap

from colonslam.errors import MapError
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import export_graphml, load_map, replay, save_map
from colonslam.topo.slam import ColonSLAM


@pytest.fixture()
def built_map():
    place_of = {0: 0, 3: 0, 1: 1, 5: 1}
    scorer = TableScorer(lambda q, r: 0.99 if place_of.get(q[0], -1 - q[0]) == place_of.get(r[0], -100 - r[0])
                         else 0.1)
    slam = ColonSLAM(SLAMConfig(mode="network"), scorer)
    slam.run(make_submap(i) for i in range(7))
    return slam.map


def test_save_load_round_trip_is_identical(built_map, tmp_path):
    save_map(built_map, tmp_path / "map")
    loaded = load_map(tmp_path / "map")
    assert loaded.nodes == built_map.nodes == [[0, 3], [1, 5], [2], [4], [6]]
    assert loaded.edges == built_map.edges
    assert loaded.decisions == built_map.decisions
    assert loaded.config == built_map.config and loaded.config["mode"] == "network"
    assert loaded.config["th_sim_used"] == pytest.approx(0.95)
    assert (tmp_path / "map" / "results.txt").read_text().splitlines()[:2] == ["0: [0, 3]", "1: [1, 5]"]
    save_map(loaded, tmp_path / "again")
    first = json.loads((tmp_path / "map" / "map.json").read_text())
    second = json.loads((tmp_path / "again" / "map.json").read_text())
    assert first == second


def test_replay_gives_the_map_after_k_submaps(built_map):
    assert replay(built_map.decisions, 4).nodes == [[0, 3], [1], [2]]
    assert replay(built_map.decisions).edges == built_map.edges


def test_graphml_export(built_map, tmp_path):
    export_graphml(built_map, tmp_path / "map.graphml")
    graph = nx.read_graphml(tmp_path / "map.graphml")
    assert graph.number_of_nodes() == 5 and graph.number_of_edges() == len(built_map.edges)
    assert graph.nodes["1"]["submaps"] == "1,5" and graph.nodes["1"]["num_submaps"] == 2


@pytest.mark.parametrize("edit, reason", [
    (lambda d: d.update(format="other"), "not a ColonSLAM map"),
    (lambda d: d.update(version=99), "version 99"),
    (lambda d: d["nodes"][0]["submaps"].append(99), "disagree"),
    (lambda d: d["nodes"][0]["submaps"].append(6), "exactly one node"),
    (lambda d: d["decisions"][1].update(trigger="magic"), "unknown trigger"),
    (lambda d: d.pop("decisions"), "malformed"),
])
def test_bad_map_files_raise_map_error(built_map, tmp_path, edit, reason):
    save_map(built_map, tmp_path / "map")
    data = json.loads((tmp_path / "map" / "map.json").read_text())
    edit(data)
    (tmp_path / "map" / "map.json").write_text(json.dumps(data))
    with pytest.raises(MapError, match=reason):
        load_map(tmp_path / "map")


def test_missing_and_garbled_maps(tmp_path):
    with pytest.raises(MapError, match="does not exist"):
        load_map(tmp_path / "none")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "map.json").write_text("{not json")
    with pytest.raises(MapError, match="not valid JSON"):
        load_map(tmp_path / "bad")
