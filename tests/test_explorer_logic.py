"""The explorer's decisions without a browser or a server: selection, colours, replay, filter, PLY."""

from __future__ import annotations

import json

import numpy as np
import pytest

from colonslam.errors import MapError
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.labels import parse_labels
from colonslam.io.ply import decode_points_ply
from colonslam.topo.map import Decision, TopologicalMap, replay
from colonslam.topo.synthetic import synthetic_decisions, visit_order, write_synthetic_dataset
from colonslam_explorer import facts, layout, state
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.export import export_filename, node_cloud, node_ply_bytes


def decisions_for(assignments: list[int]) -> list[Decision]:
    """assignments[s] = node of submap s; a node id equal to the number of nodes so far is new."""
    decisions, count = [], 0
    for s, node in enumerate(assignments):
        new = node == count
        count += new
        decisions.append(Decision(submap=s, node=node, new_node=new,
                                  trigger="first" if s == 0 else ("none" if new else "network"),
                                  score_l=None if new else 0.97))
    return decisions


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A synthetic 14-submap map on disk (seed 3), loaded as the explorer loads it."""
    map_dir = write_synthetic_dataset(tmp_path_factory.mktemp("explorer_logic"), 14, seed=3, points=50)
    return load_explorer_data(map_dir)


# ---------------------------------------------------------------------------- correctness

def test_node_and_submap_status_from_labels():
    # places: {0, 3} and {1, 4}; submap 2 alone. Node 0 holds 0, 3 (TP) and 2 (FP: not covisible).
    labels = parse_labels("0-3\n1-4\n2\n")
    nodes = [[0, 3, 2], [1], [4]]  # 4 should have joined node 1: FN
    outcome = evaluate_nodes(nodes, labels).outcome
    assert outcome == {0: "TN", 3: "TP", 2: "FP", 1: "TN", 4: "FN"}
    assert [state.node_status(m, outcome) for m in nodes] == [state.FALSE, state.CORRECT, state.MISSED]
    assert state.submap_status(outcome, 2) == state.FALSE
    assert state.submap_status(outcome, 3) == state.CORRECT
    assert state.node_status([0, 3], None) == state.UNLABELLED
    assert state.STATUS_COLORS[state.FALSE][0] > 200 > state.STATUS_COLORS[state.FALSE][1]  # red
    assert state.node_radius(9) > state.node_radius(4) > state.node_radius(1)


# ----------------------------------------------------------------------------------- replay

def test_replay_view_is_the_map_after_k_submaps():
    decisions = decisions_for([0, 1, 2, 0, 3, 1])
    full = state.replay_view(decisions)
    assert full.nodes == [[0, 3], [1, 5], [2], [4]]
    assert full.k == 6 and full.position == 1
    after4 = state.replay_view(decisions, 4)
    assert after4.nodes == [[0, 3], [1], [2]]
    assert after4.edges == [(0, 1), (0, 2), (1, 2)]  # 0->1->2->0
    assert after4.position == 0 and after4.last.submap == 3
    assert state.replay_view(decisions, 0).nodes == [] and state.replay_view(decisions, 0).last is None
    assert state.replay_view(decisions, 99).k == 6
    for k in range(7):  # the view agrees with the engine's replay at every step
        assert state.replay_view(decisions, k).edges == replay(decisions, k).edges
    assert "node 0" in facts.replay_caption(after4)
    new = state.ReplayView(k=1, nodes=[[0]], edges=[], position=0, last=Decision(6, 4, True, "none", score_l=0.41))
    assert facts.replay_caption(new) == "submap 6 → new node 4 (best score_L 0.410)"
    bare = state.ReplayView(k=1, nodes=[[0]], edges=[], position=0, last=Decision(6, 4, True, "none"))
    assert facts.replay_caption(bare) == "submap 6 → new node 4 (no match in the map)"


def test_map_facts_follow_replay_and_labels():
    decisions = decisions_for([0, 1, 0])
    labels = parse_labels("0-2\n1\n")
    tmap = replay(decisions)
    evaluation = state.evaluate(tmap, labels)
    summary = facts.map_facts(state.replay_view(decisions), evaluation, 3)
    assert (summary["nodes"], summary["submaps"], summary["edges"], summary["TP"], summary["precision"]) == (
        2, 3, 1, 1, 1.0)
    partial = facts.map_facts(state.replay_view(decisions, 2), evaluation, 3)
    assert partial["TP"] == 0 and partial["submaps"] == 2  # submap 2 not yet placed
    assert "after 2 of 3" in facts.map_facts_markdown(partial)
    assert "no ground truth" in facts.map_facts_markdown(facts.map_facts(state.replay_view(decisions), None, 3))


# ---------------------------------------------------------------------- filter and selection

def test_false_localization_filter_and_stepping():
    outcome = {0: "TN", 1: "TN", 2: "FP", 3: "TP", 4: "TN", 5: "FP", 6: "FN"}
    nodes = [[0, 2], [1, 3], [4, 5], [6]]
    assert state.nodes_with_false_localizations(nodes, outcome) == [0, 2]
    assert state.nodes_with_false_localizations(nodes, None) == []
    assert state.step_through([0, 2], None, +1) == 0
    assert state.step_through([0, 2], 0, +1) == 2
    assert state.step_through([0, 2], 2, +1) == 0  # wraps
    assert state.step_through([0, 2], 0, -1) == 2
    assert state.step_through([0, 2], 1, +1) == 2 and state.step_through([0, 2], 1, -1) == 0
    assert state.step_through([], 1, +1) is None
    view = state.ReplayView(k=7, nodes=nodes, edges=[(0, 1), (1, 2), (2, 3)], position=3, last=None)
    shown = state.visible_nodes(view, outcome, only_false=True)
    assert shown == [0, 2] and state.visible_edges(view, shown) == []
    assert state.visible_nodes(view, outcome, only_false=False) == [0, 1, 2, 3]


def test_selection_resolution_and_untrusted_options():
    assert state.resolve_selection(2, None, 5) == state.SelectionChange(None, 2)
    assert not state.resolve_selection(2, 2, 5).changed
    assert state.resolve_selection(7, 2, 5).current is None  # node absent (e.g. replay): cleared
    assert state.resolve_selection(-1, None, 5).current is None
    options = {state.option_label(3, [1, 4], state.FALSE): 3}
    (label,) = options
    assert "Node 3" in label and "2 submaps" in label and "false" in label
    assert state.node_from_option(label, options) == 3
    for hostile in ("../../etc/passwd", "Node 3; rm -rf /", "", "3"):
        assert state.node_from_option(hostile, options) is None


def test_decision_descriptions():
    assert facts.describe_decision(Decision(0, 0, True, "first")) == "first submap of the map"
    assert facts.describe_decision(Decision(5, 1, False, "lightglue", lg_matches=143)).startswith(
        "LightGlue, 143 matches")
    assert "score_L 0.971" in facts.describe_decision(Decision(5, 1, False, "network", score_l=0.9712))
    assert facts.describe_decision(Decision(5, 2, True, "none", score_l=0.4)).startswith("new node")
    assert "not localized" in facts.describe_decision(Decision(5, None, False, "none"))


def test_node_facts_say_frames_times_and_how(tiny):
    node = max(range(len(tiny.tmap.nodes)), key=lambda n: len(tiny.tmap.nodes[n]))
    members = tiny.tmap.nodes[node]
    rows = facts.node_facts(members, tiny.decision_of, tiny.sequence, tiny.outcome)
    assert [f.submap for f in rows] == members
    for f in rows:
        kfs = tiny.sequence[f.submap].keyframes
        assert f.frames == (kfs[0].frame, kfs[-1].frame)
        assert f.time_span == (kfs[0].frame / 25.0, kfs[-1].frame / 25.0)
        assert f.outcome == tiny.outcome[f.submap] and f.num_points == 50
    text = facts.facts_markdown(node, rows, state.node_status(members, tiny.outcome))
    assert all(f"| {s} (" in text for s in members)


# ------------------------------------------------------------------------------------ export

def test_node_ply_merges_submaps_with_a_submap_attribute(tiny):
    members = tiny.tmap.nodes[0]
    data = node_ply_bytes(tiny.sequence, members, "image")
    points, colors, extra = decode_points_ply(data)
    assert len(points) == sum(len(tiny.sequence[s].points) for s in members)
    assert sorted(set(extra["submap"].tolist())) == sorted(members)
    first = members[0]
    np.testing.assert_allclose(points[extra["submap"] == first], tiny.sequence[first].points, atol=1e-6)
    np.testing.assert_array_equal(colors[extra["submap"] == first], tiny.sequence[first].colors)
    _, by_submap, ids = node_cloud(tiny.sequence, members, "submap")
    for s in members:  # one colour per submap, different between submaps
        assert len(np.unique(by_submap[ids == s], axis=0)) == 1
    assert len({tuple(by_submap[ids == s][0]) for s in members}) == len(members)
    with pytest.raises(ValueError):
        node_cloud(tiny.sequence, members, "../evil")
    assert export_filename(7) == "colonslam_node_007.ply"


def test_node_without_points_gives_an_empty_cloud(tiny):
    submap = tiny.sequence[0]
    saved, submap.points = submap.points, None
    try:
        points, colors, ids = node_cloud(tiny.sequence, [0], "image")
        assert points.shape == (0, 3) and colors.shape == (0, 3) and ids.shape == (0,)
    finally:
        submap.points = saved


# ------------------------------------------------------------------------------------ layout

def test_node_layout_unrolls_creation_order_without_overlaps():
    decisions = synthetic_decisions(visit_order(120, np.random.default_rng(5)), seed=5)
    tmap = replay(decisions)
    pos = layout.node_layout(len(tmap.nodes), tmap.edges, seed=0)
    assert pos.shape == (len(tmap.nodes), 3)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.median(step) < 2 * layout.NODE_SPACING  # consecutive nodes stay neighbours
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=2) + np.eye(len(pos)) * 1e9
    biggest = state.node_radius(max(len(m) for m in tmap.nodes))
    assert dist.min() > 2 * biggest  # no two spheres intersect
    radius = np.linalg.norm(pos[:, :2], axis=1)
    assert np.corrcoef(np.arange(len(pos)), radius)[0, 1] > 0.9  # the spiral unrolls outwards
    np.testing.assert_array_equal(pos, layout.node_layout(len(tmap.nodes), tmap.edges, seed=0))


def test_submap_placement_normalises_and_turns_towards_the_viewer(tiny):
    node_position = np.array([3.0, -2.0, 0.5])
    submaps = [tiny.sequence[s] for s in range(3)]
    geometry = [(s.points, [kf.pose for kf in s.keyframes]) for s in submaps]
    places = layout.placements(geometry, node_position)
    offsets = np.stack([p.offset for p in places])
    assert len({tuple(np.round(o, 6)) for o in offsets}) == 3
    assert np.allclose(np.linalg.norm(offsets - offsets.mean(0), axis=1), layout.ring_radius(3))
    for s, p in zip(submaps, places):
        local = p.local(s.points)
        spread = np.percentile(np.linalg.norm(local, axis=1), 85)
        assert abs(spread - layout.CLOUD_HALF_SIZE) < 1e-6  # every submap shown at the same size
        np.testing.assert_allclose(p.apply(s.points), local + p.offset)
        forward = np.mean([p.pose(kf.pose)[0][:, 2] for kf in s.keyframes], axis=0)
        assert forward @ -layout.VIEW_DIR > 0.95  # the endoscope looks where the viewer looks
        rotation, position = p.pose(s.keyframes[0].pose)
        np.testing.assert_allclose(position, p.local(s.keyframes[0].pose[None, :3, 3])[0])
        assert np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9)
    image_only = layout.placements([(None, [])], node_position)[0]
    assert image_only.scale == 1.0 and np.allclose(image_only.rotation, np.eye(3))


# -------------------------------------------------------------------------------------- data

def test_moved_sequence_folder_is_a_clear_error(tmp_path):
    map_dir = write_synthetic_dataset(tmp_path, 4, seed=4, points=10)
    (tmp_path / "sequence").rename(tmp_path / "elsewhere")
    with pytest.raises(MapError) as info:
        load_explorer_data(map_dir)
    assert str(tmp_path / "sequence") in str(info.value) and "does not exist" in str(info.value)


def test_map_of_another_sequence_is_refused(tmp_path):
    map_dir = write_synthetic_dataset(tmp_path / "a", 6, seed=5, points=10)
    small = write_synthetic_dataset(tmp_path / "b", 3, seed=6, points=10)
    data = json.loads((map_dir / "map.json").read_text())
    data["sequence"] = "../../b/sequence"
    (map_dir / "map.json").write_text(json.dumps(data))
    assert small.exists()
    with pytest.raises(MapError, match="only 3 submaps"):
        load_explorer_data(map_dir)


def test_synthetic_map_has_every_kind_of_outcome():
    tmap = TopologicalMap()
    places = visit_order(60, np.random.default_rng(11))
    for d in synthetic_decisions(places, seed=11):
        tmap.apply(d)
    labels = parse_labels("\n".join("-".join(str(s) for s, p in enumerate(places) if p == q)
                                    for q in sorted(set(places))))
    summary = state.evaluate(tmap, labels).summary()
    assert min(summary["TP"], summary["FP"], summary["TN"], summary["FN"]) > 0


def test_the_node_picker_keeps_the_selection_even_when_the_filter_hides_it():
    from colonslam_explorer.state import NO_SELECTION, picker_options

    nodes, outcome = [[0, 3], [1], [2, 4]], {3: "FP", 4: "TP"}
    options, labels, value = picker_options(nodes, outcome, [0], selected=2)
    assert sorted(options.values()) == [0, 2] and labels[0] == NO_SELECTION
    assert options[value] == 2 and "false loc." in next(k for k, n in options.items() if n == 0)
    assert picker_options(nodes, outcome, [0, 1], selected=None)[2] == NO_SELECTION


def test_spheres_beyond_the_map_stay_hidden():
    from colonslam_explorer.scene import node_looks

    looks = node_looks([[0, 1], [2]], None, shown={0}, spheres=4)
    assert [looks[n].visible for n in range(4)] == [True, False, False, False]
    assert looks[0].radius > looks[1].radius and looks[3].text == "3"
