"""The explorer loads, replays and evaluates a map once at start-up, and every tab shares that pass."""

from __future__ import annotations

import pytest
import viser

import colonslam.topo.map as map_module
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer import shared, state
from colonslam_explorer.app import Explorer
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.shared import SharedMap


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("single_load"), 12, seed=3, points=20)


@pytest.fixture()
def counted(monkeypatch):
    """Calls of the map replay and of the evaluation, wherever the explorer reaches them from."""
    calls = {"replay": 0, "evaluate": 0}

    def counting(name, function):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)
        return wrapper

    replay = counting("replay", map_module.replay)
    for module in (map_module, state, shared):
        monkeypatch.setattr(module, "replay", replay)
    evaluate = counting("evaluate", evaluate_nodes)
    for module in (state, shared):
        monkeypatch.setattr(module, "evaluate_nodes", evaluate)
    return calls


def test_start_up_replays_and_evaluates_once_for_every_tab(tiny_map, counted):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        data = load_explorer_data(tiny_map)
        assert data.labels is not None and counted == {"replay": 1, "evaluate": 0}  # load_map's check
        explorer = Explorer(server, data)
        tabs = [explorer.attach(), explorer.attach()]
        assert counted == {"replay": 1, "evaluate": 1}
        expected = evaluate_nodes(data.tmap.nodes, data.labels)
        for tab in tabs:
            assert tab.evaluation is data.evaluation and tab.evaluation.outcome == expected.outcome
            assert tab.view == state.replay_view(data.tmap.decisions)  # what a replay would have given
            assert tab.view.nodes == data.tmap.nodes and tab.file_evaluation is None
    finally:
        server.stop()


def test_an_earlier_step_and_new_labels_are_computed_not_reused(tiny_map, counted):
    data = load_explorer_data(tiny_map)
    ex = SharedMap(data)
    full = ex.replay_at(None)
    assert ex.evaluate(full.nodes)[0] is data.evaluation and counted["evaluate"] == 1
    earlier = ex.replay_at(4)
    assert earlier.nodes == state.replay_view(data.tmap.decisions, 4).nodes and counted["replay"] == 3
    shown, _ = ex.evaluate(earlier.nodes)
    assert shown.outcome == evaluate_nodes(earlier.nodes, data.labels).outcome
    assert ex.evaluate(earlier.nodes)[0] is shown  # a second tab at the same step shares it
    n = len(data.sequence)
    apart = CovisibilityLabels.from_pairs(set(), n)  # every submap a place of its own
    ex._labels_changed(apart, None)
    again, _ = ex.evaluate(full.nodes)
    assert again is not data.evaluation and again.outcome == evaluate_nodes(full.nodes, apart).outcome


def test_annotation_in_progress_scores_the_labelled_submaps_and_the_file_whole(tiny_map, counted):
    data = load_explorer_data(tiny_map)
    labelled = set(range(5))
    ex = SharedMap(data, labelled=labelled)
    shown, on_file = ex.evaluate(ex.replay_at(None).nodes)
    assert on_file is data.evaluation
    assert shown.outcome == state.evaluate_view(data.tmap.nodes, data.labels, labelled).outcome
    assert set(shown.outcome) <= labelled
