"""The Explorer on a real viser server (port 0), driven through a session's methods: no browser needed.

``Explorer.attach()`` gives a session drawn on the server's own GUI and scene, the same object a
browser tab gets on its client-scoped ones."""

from __future__ import annotations

import random
import threading

import numpy as np
import pytest
import viser

from colonslam.io.ply import decode_points_ply
from colonslam.io.sequence import read_sequence
from colonslam.topo.map import Decision, TopologicalMap, save_map
from colonslam.topo.synthetic import places_from_labels, write_synthetic_dataset, write_synthetic_map
from colonslam_explorer import state
from colonslam_explorer.app import Explorer
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.layout import CLOUD_HALF_SIZE

POINTS = 80


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("explorer_app"), 16, seed=7, points=POINTS)


@pytest.fixture()
def explorer(tiny_map):
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield Explorer(server, load_explorer_data(tiny_map)).attach()
    finally:
        server.stop()


def scene_bytes(ex: Explorer) -> int:
    """Size of everything a newly connecting browser would be sent for the 3D scene."""
    return len(ex.ex.server.get_scene_serializer().serialize())


def biggest_node(ex: Explorer) -> int:
    return max(range(len(ex.data.tmap.nodes)), key=lambda n: len(ex.data.tmap.nodes[n]))


def test_selected_node_is_sent_lazily_and_removed(explorer):
    ex = explorer
    baseline = scene_bytes(ex)
    node = biggest_node(ex)
    members = ex.data.tmap.nodes[node]
    ex.select(node)
    assert ex.selected == node and ex.panel.node.value.startswith(f"Node {node} ")
    assert sorted(ex.detail.clouds) == sorted(members)
    assert ex.detail.groups.keys() == {"base", "points", "frustums"}
    assert len(ex.panel.gallery_images) == len(members)
    assert all(f"| {s} (" in ex.panel.facts.content for s in members)
    assert not ex.panel.export.disabled
    heavy = scene_bytes(ex) - baseline
    assert heavy > len(members) * POINTS * 9  # float16 xyz + rgb per point, plus thumbnails

    other = next(n for n in range(len(ex.data.tmap.nodes)) if n != node)
    ex.select(other)
    assert sorted(ex.detail.clouds) == sorted(ex.data.tmap.nodes[other])
    assert len(ex.panel.gallery_images) == len(ex.data.tmap.nodes[other])
    ex.select(None)
    assert ex.detail is None and ex.panel.gallery_images == [] and ex.panel.export.disabled
    assert scene_bytes(ex) < baseline + 0.1 * heavy  # nothing of either node is left to send


def test_replay_filter_and_stepping_drive_the_graph(explorer):
    ex = explorer
    total = len(ex.ex.decisions)
    ex.set_replay(5)
    view = state.replay_view(ex.ex.decisions, 5)
    visible = sorted(n for n, look in ex.graph.looks.items() if look.visible)
    assert visible == list(range(len(view.nodes))) and len(view.nodes) < len(ex.data.tmap.nodes)
    for n, members in enumerate(view.nodes):
        assert ex.graph.looks[n].radius == round(state.node_radius(len(members)), 4)
    assert ex.chain.k == 5 and "after 5 of" in ex.panel.map_facts.content
    assert set(ex._options.values()) == set(range(len(view.nodes)))
    ex.select(len(view.nodes))  # a node that does not exist yet
    assert ex.selected is None
    ex.panel.replay.value = 7  # a late callback acts on the slider's current value, not its own
    ex._slider_changed()
    assert ex.view.k == 7 and ex.chain.k == 7

    ex.set_replay(total)
    false_nodes = state.nodes_with_false_localizations(ex.data.tmap.nodes, ex.data.outcome)
    assert false_nodes, "the synthetic map should hold false localizations"
    ex.set_only_false(True)
    assert sorted(n for n, look in ex.graph.looks.items() if look.visible) == false_nodes
    for n in false_nodes:
        assert ex.graph.looks[n].color == state.STATUS_COLORS[state.FALSE]
    seen = []
    for _ in range(len(false_nodes) + 1):
        ex.step(+1)
        seen.append(ex.selected)
    assert seen == [*false_nodes, false_nodes[0]]  # walks them in order, then wraps
    ex.step(-1)
    assert ex.selected == false_nodes[-1]
    ex.set_only_false(False)
    assert all(look.visible for look in ex.graph.looks.values())


def test_export_bytes_hold_the_node_cloud(explorer):
    ex = explorer
    assert ex.export_bytes() is None
    node = biggest_node(ex)
    ex.select(node)
    name, data, count = ex.export_bytes()
    points, colors, extra = decode_points_ply(data)
    members = ex.data.tmap.nodes[node]
    assert name == f"colonslam_node_{node:03d}.ply"
    assert len(points) == count == len(members) * POINTS
    assert sorted(np.unique(extra["submap"]).tolist()) == sorted(members)


def test_layers_and_colours_change_only_the_detail(explorer):
    ex = explorer
    node = biggest_node(ex)
    ex.select(node)
    ex.set_layer("frustums", False)
    assert "frustums" not in ex.detail.groups
    ex.set_layer("frustums", True)
    assert "frustums" in ex.detail.groups
    ex.set_layer("point_colors", "correctness")
    for view in ex.detail.views:
        colors = ex.detail.clouds[view.submap.id].colors
        assert (colors == np.array(state.STATUS_COLORS[view.status], np.uint8)).all()
    ex.set_layer("points", False)
    assert ex.detail.clouds == {} and "points" not in ex.detail.groups
    ex.select(None)
    ex.select(node)  # the toggle is remembered for the next selection
    assert ex.detail.clouds == {}


def test_concurrent_selections_leave_one_consistent_state(explorer):
    ex = explorer
    nodes = list(range(len(ex.data.tmap.nodes)))

    def hammer(seed: int) -> None:
        rng = random.Random(seed)
        for _ in range(12):
            ex.select(rng.choice(nodes + [None]))

    threads = [threading.Thread(target=hammer, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ex.select(3)
    ex.select(None)
    reference = scene_bytes(ex)
    ex.select(3)
    assert [v.submap.id for v in ex.detail.views] == ex.data.tmap.nodes[3]
    assert len(ex.panel.gallery_images) == len(ex.data.tmap.nodes[3])
    ex.select(None)
    assert scene_bytes(ex) == reference  # no detail left behind by interleaved callbacks


def test_real_keyframes_without_poses_or_points(endomapper, tmp_path):
    root = endomapper / "seq_a"
    sequence = read_sequence(root)
    assert not any(s.has_poses or s.has_points for s in sequence.submaps)
    tmap = TopologicalMap(sequence_root=root)
    tmap.apply(Decision(0, 0, True, "first"))
    tmap.apply(Decision(1, 0, False, "lightglue", lg_matches=180, score_l=0.91))
    tmap.apply(Decision(2, 1, True, "none", score_l=0.3, lg_matches=12))
    save_map(tmap, tmp_path / "map")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        ex = Explorer(server, load_explorer_data(tmp_path / "map")).attach()
        ex.select(0)
        assert len(ex.panel.gallery_images) == 2 and ex.detail.clouds == {}
        assert ex.panel.export.disabled and "images only" in ex.panel.gallery_note.content
        assert "LightGlue, 180 matches" in ex.panel.facts.content
        assert ex.ex.thumbs.failures == {}
        assert "unlabelled" not in ex.panel.legend.content or ex.data.labels is None
        name, data, count = ex.export_bytes()
        assert count == 0
    finally:
        server.stop()


def test_simulated_sequence(tiny_sequence, tmp_path):
    """The simulator's output (fisheye camera, hundreds of points per submap, ground truth),
    with decisions made up from its labels: every node opens with clouds, frustums and thumbnails."""
    sequence = read_sequence(tiny_sequence)
    places = places_from_labels(sequence.labels, len(sequence))
    write_synthetic_map(tmp_path / "map", tiny_sequence, places, seed=8)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        ex = Explorer(server, load_explorer_data(tmp_path / "map")).attach()
        assert ex.data.labels is not None and ex.data.labels_source == tiny_sequence.resolve() / "covisible_pairs.csv"
        for node, members in enumerate(ex.data.tmap.nodes):
            ex.select(node)
            assert sorted(ex.detail.clouds) == sorted(members)
            assert len(ex.panel.gallery_images) == len(members)
            for view in ex.detail.views:
                local = view.placement.local(view.submap.points)
                assert np.percentile(np.linalg.norm(local, axis=1), 85) == pytest.approx(CLOUD_HALF_SIZE)
            _, data, count = ex.export_bytes()
            assert len(decode_points_ply(data)[0]) == count == sum(len(sequence[s].points) for s in members)
        assert ex.ex.thumbs.failures == {}
    finally:
        server.stop()


def test_replay_to_before_the_selected_node_exists(explorer):
    """Selecting the last node, then a replay step where it does not exist yet, clears the selection
    (it used to raise IndexError and wedge the state), and out-of-range values are clamped."""
    ex = explorer
    total = len(ex.ex.decisions)
    ex.select(len(ex.data.tmap.nodes) - 1)
    for k, expected in [(-5, 0), (0, 0), (1e300, total), (float("nan"), total), ("3", total), (2, 2)]:
        ex.set_replay(k)
        assert ex.view.k == expected, k
        assert ex.selected is None and ex.detail is None
    ex.panel.replay.value = -5  # a value that got past the gate is clamped and corrected for everyone
    ex._slider_changed()
    assert ex.view.k == 0 and ex.panel.replay.value == 0
    ex.set_replay(total)
    ex.select(0)
    assert ex.selected == 0 and ex.detail is not None


def test_degenerate_camera_still_draws():
    from colonslam.io.model import Camera
    from colonslam_explorer.scene import _fov_aspect

    fov, aspect = _fov_aspect(Camera("pinhole", 640, 480, 500.0, 0.0, 320, 240))
    assert np.isfinite(fov) and np.isfinite(aspect) and 0 < fov < np.pi
    fov, aspect = _fov_aspect(Camera("pinhole", 640, 0, 500.0, 500.0, 320, 240))
    assert np.isfinite(fov) and aspect == 1.0
    assert state.usable_view(float("nan"), 0.0) == (state.DEFAULT_FOV, state.DEFAULT_ASPECT)
