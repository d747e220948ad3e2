"""Per-tab views, why-texts and the node frame, without a browser (viser servers on port 0 at most)."""

from __future__ import annotations

import contextlib
import random
import threading
import time

import msgspec
import numpy as np
import pytest
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from colonslam.cli import build_parser
from colonslam.evaluation.maps import score_map
from colonslam.evaluation.metrics import evaluate_nodes, explain_outcome
from colonslam.io.labels import format_labels, read_labels
from colonslam.io.model import CovisibilityLabels
from colonslam.register.model import NodeRegistration, SubmapPlacement
from colonslam.topo.map import load_map
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer import facts, state
from colonslam_explorer.app import Explorer
from colonslam_explorer.command import prepare, serve_session
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.export import node_ply_bytes
from colonslam_explorer.frames import registration_for
from colonslam_explorer.layout import (
    CLOUD_HALF_SIZE,
    NODE_CLOUD_HALF_SIZE,
    detail_center,
    node_frame_placements,
    nodes_behind_detail,
    spiral_positions,
)


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("views"), 14, seed=11, points=40)


@pytest.fixture()
def server():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server
    finally:
        server.stop()


@contextlib.contextmanager
def tabs(server: viser.ViserServer, ex: Explorer, count: int):
    """``count`` connected tabs without a browser (websockets that report a camera, as a page does),
    each given its own view by the explorer; a thread per tab reads what the server sends."""
    sockets, views = [], []
    camera = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [0.0, 0.0, 5.0],
              "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 900, "image_width": 1400,
              "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]}

    def drain(ws) -> None:
        with contextlib.suppress(ConnectionClosed, OSError):
            while True:
                ws.recv()

    try:
        for _ in range(count):
            ws = connect(f"ws://127.0.0.1:{server.get_port()}/", subprotocols=[f"viser-v{viser.__version__}"],
                         open_timeout=10)
            sockets.append(ws)
            threading.Thread(target=drain, args=(ws,), daemon=True).start()
            before = set(ex.sessions)
            ws.send(msgspec.msgpack.encode(camera))
            deadline = time.monotonic() + 20
            while not set(ex.sessions) - before and time.monotonic() < deadline:
                time.sleep(0.02)
            (key,) = set(ex.sessions) - before
            views.append(ex.sessions[key])
        yield views
    finally:
        for ws in sockets:
            ws.close()


# ------------------------------------------------------------------------------ per-tab views

def test_client_views_are_values_each_tab_changes_its_own():
    a = b = state.ClientView()
    a = state.with_selection(a, 3, num_nodes=5)
    a = state.with_filter(a, True)
    a = state.at_step(a, 4, total=10)
    a = state.with_layer(a, "points", False)
    a = state.with_layer(a, "frame", state.OWN_FRAMES)
    assert (a.selected, a.only_false, a.step_of(10), a.points, a.frame) == (3, True, 4, False, state.OWN_FRAMES)
    assert b == state.ClientView() and b.step_of(10) == 10 and b.frame == state.NODE_FRAME
    # a browser's values are only taken when they are ones the widget offers
    assert state.with_layer(a, "point_colors", "evil") == a and state.with_layer(a, "frame", "x") == a
    assert state.with_layer(a, "points", "yes") == a and state.with_filter(a, "no") == a
    assert state.with_layer(a, "nonsense", True) == a
    # the last step means "the end": a tab there follows new corrections
    assert state.at_step(a, 10, total=10).step is None and state.at_step(a, 10, total=10).step_of(12) == 12
    assert state.at_step(a, 1e300, 10).step is None and state.at_step(a, -3, 10).step == 0
    assert state.with_selection(a, 9, num_nodes=5).selected is None


def test_two_sessions_share_the_map_not_the_view(tiny_map, server):
    ex = Explorer(server, load_explorer_data(tiny_map))
    with tabs(server, ex, 2) as (one, two):
        _share_the_map_not_the_view(ex, one, two)


def _share_the_map_not_the_view(ex, one, two) -> None:
    assert one.client is not None and two.client is not None and one.scene is not two.scene
    node = max(range(len(ex.data.tmap.nodes)), key=lambda n: len(ex.data.tmap.nodes[n]))
    one.select(node)
    one.set_only_false(True)
    one.set_layer("frustums", False)
    two.set_replay(3)
    assert one.selected == node and one.detail is not None and one.view.k == len(ex.decisions)
    assert two.selected is None and two.detail is None and not two.only_false and two.cv.frustums
    assert two.view.k == 3 and len(two.view.nodes) < len(one.view.nodes)
    assert one.panel.node.value.startswith(f"Node {node} ") and two.panel.node.value == state.NO_SELECTION
    # the shared labels change: both tabs recolour, each keeping its own view
    before = dict(one.outcome)
    ex.set_labels(CovisibilityLabels([list(range(len(ex.data.sequence)))]))
    assert one.outcome != before  # one place: every later member right, every other node a missed revisit
    assert one.outcome == {s: "TP" if i else ("TN" if n == 0 else "FN")
                           for n, m in enumerate(one.view.nodes) for i, s in enumerate(m)}
    assert one.selected == node and two.view.k == 3 and set(two.outcome) == {s for m in two.view.nodes for s in m}


def test_a_tab_mid_replay_keeps_its_step_when_another_corrects(tiny_map, server):
    from colonslam.topo.corrections import Correction

    ex = Explorer(server, load_explorer_data(tiny_map))
    with tabs(server, ex, 2) as (at_end, replaying):
        _keeps_its_step(ex, at_end, replaying, Correction)


def _keeps_its_step(ex, at_end, replaying, Correction) -> None:
    replaying.set_replay(4)
    members = ex.data.tmap.nodes[max(range(len(ex.data.tmap.nodes)), key=lambda n: len(ex.data.tmap.nodes[n]))]
    at_end.select(ex.data.tmap.nodes.index(members))
    ex.set_corrections([Correction("split", [members[-1]])], follow_submap=members[-1], by=at_end)
    assert at_end.view.k == ex.total_steps == len(ex.decisions) + 1
    assert at_end.selected == state.follow(members[-1], at_end.view.nodes)
    assert replaying.view.k == 4 and replaying.panel.replay.value == 4
    assert replaying.panel.replay._impl.props.max == ex.total_steps


# ---------------------------------------------------------------------------------- why-texts

def test_fp_reason_counts_covisible_earlier_members_pairs_and_partition():
    # the case of a node [4, 14, 19]: 19 is covisible with 4 only, a tie against 14
    pairs = CovisibilityLabels.from_pairs([(4, 19), (4, 14)], num_submaps=20)
    why = explain_outcome([4, 14, 19], 19, pairs)
    assert why.outcome == "FP" and why.covisible == (4,) and why.earlier == (4, 14)
    assert why.short == "1 of 2 covisible, a tie"
    assert why.text == ("1 of 2 earlier submaps of this node labelled covisible with it (4; not 14): "
                        "a tie is not a majority")
    four = CovisibilityLabels.from_pairs([(0, 9), (1, 9), (0, 1), (2, 3)], num_submaps=10)
    why = explain_outcome([0, 1, 2, 3, 9], 9, four)
    assert why.outcome == "FP" and why.text.startswith("2 of 4 earlier submaps of this node labelled covisible")
    assert why.text.endswith("a tie is not a majority")
    partition = CovisibilityLabels([[0, 5], [1, 2]])
    why = explain_outcome([0, 1, 2], 2, partition)
    assert why.outcome == "FP" and "labelled the same place (one line of labels.txt)" in why.text
    assert why.text.endswith(": a tie is not a majority")
    assert explain_outcome([0, 5], 5, partition).text.endswith(": a majority")
    missed = explain_outcome([5], 5, partition)
    assert missed.outcome == "FN" and missed.place_start == 0 and "starts at submap 0" in missed.text
    assert explain_outcome([1], 1, partition).outcome == "TN"


def test_explained_outcomes_are_the_evaluations_on_random_maps():
    rng = random.Random(3)
    for _ in range(40):
        n = rng.randint(2, 14)
        pairs = {(a, b) for a in range(n) for b in range(a + 1, n) if rng.random() < 0.3}
        as_pairs = CovisibilityLabels.from_pairs(pairs, n)
        for labels in (as_pairs, CovisibilityLabels(as_pairs.places)):
            order = list(range(n))
            nodes: list[list[int]] = []
            for s in order:
                if nodes and rng.random() < 0.6:
                    rng.choice(nodes).append(s)
                else:
                    nodes.append([s])
            truth = evaluate_nodes(nodes, labels).outcome
            for members in nodes:
                for s in members:
                    assert explain_outcome(members, s, labels).outcome == truth[s]


def test_node_table_says_why_each_fp_and_keeps_times_whole():
    labels = CovisibilityLabels([[0, 5], [1, 2]])
    reasons = facts.outcome_reasons([0, 1, 2], labels)
    assert set(reasons) == {1, 2} and reasons[2].text.endswith("a tie is not a majority")  # 1: FP, 0 of 1
    assert reasons[2].short == "1 of 2 same place, a tie" and reasons[1].short == "0 of 1 same place"
    row = facts.SubmapFact(submap=2, name="002", frames=(10, 40), time_span=(29.0, 32.7), num_keyframes=5,
                           num_points=0, how="network, score_L 0.970", outcome="FP", reason=reasons[2].text,
                           short=reasons[2].short)
    text = facts.facts_markdown(1, [row], state.FALSE, ["no 3D points in submap 2"])
    assert facts.clock(61.5).split(":") == ["1", "01.5"] and facts.SPAN.strip(facts.JOIN) == "–"
    assert f"{facts.clock(29.0)}{facts.SPAN}{facts.clock(32.7)}" in text and f"10{facts.SPAN}40" in text
    assert "| ✗ **FP** (1 of 2 same place, a tie) |" in text  # in the table, in a few words
    assert "✗ **FP** submap 2: 1 of 2 earlier submaps of this node labelled the same place" in text  # and in full
    assert text.endswith("_no 3D points in submap 2_")


def test_empty_views_say_why():
    view = state.ReplayView(k=9, nodes=[[0], [1, 2]], edges=[(0, 1)], position=1, last=None, decisions=9)
    reason = state.empty_view_reason(view, [], only_false=True, total_submaps=35, has_labels=True)
    assert "Only false loc." in reason and "2 nodes after 9 of 35 submaps" in reason
    assert state.empty_view_reason(view, [1], True, 35, True) is None
    start = state.ReplayView(k=0, nodes=[], edges=[], position=None, last=None)
    assert "no submap processed yet" in state.empty_view_reason(start, [], False, 35, True)
    assert state.detail_notes([(0, True, True)], points_on=True, frustums_on=True) == []
    assert "images only" in state.detail_notes([(0, False, False)], True, True)[0]
    assert state.detail_notes([(0, False, True), (1, False, True)], True, True) == [
        "these submaps have no 3D points: only their keyframes are drawn"]
    off = state.detail_notes([(0, True, True), (3, False, True)], points_on=False, frustums_on=False)
    assert off == ["no 3D points in submap 3", "nothing drawn in 3D: Point clouds and Keyframes are off under Layers"]


def test_a_session_says_why_its_view_is_empty(tiny_map, server):
    ex = Explorer(server, load_explorer_data(tiny_map))
    view = ex.attach()
    k = next(k for k in range(1, len(ex.decisions) + 1)
             if not state.nodes_with_false_localizations(state.replay_view(ex.decisions, k).nodes,
                                                         evaluate_nodes(state.replay_view(ex.decisions, k).nodes,
                                                                        ex.labels).outcome))
    view.set_replay(k)
    view.set_only_false(True)
    assert "Nothing to show" in view.panel.filter_status.content and "Only false loc." in view.panel.filter_status.content
    assert view._empty_label is not None and view._empty_label.visible
    view.set_only_false(False)
    assert "Nothing to show" not in view.panel.filter_status.content and not view._empty_label.visible


def test_legend_lists_unlabelled_while_annotating():
    assert "not labelled yet" in facts.legend_html(True, annotating=True)
    assert "not labelled yet" not in facts.legend_html(True) and "no ground truth" in facts.legend_html(False)
    assert f"rgb{state.STATUS_COLORS[state.UNLABELLED]}" in facts.legend_html(True, annotating=True)


# --------------------------------------------------------------- annotate scores as evaluate does

def test_annotate_scores_a_labels_file_exactly_as_evaluate(tmp_path, server):
    """Simulated labels.txt files list only places seen by more than one submap; a submap on no
    line is a place of its own. Annotating over such a file must give evaluate's numbers."""
    map_dir = write_synthetic_dataset(tmp_path / "data", 14, seed=23, points=20)
    truth = read_labels(tmp_path / "data" / "sequence" / "labels.txt")
    labels_file = tmp_path / "labels.txt"
    labels_file.write_text(format_labels(CovisibilityLabels([p for p in truth.places if len(p) > 1])))
    assert any(len(p) == 1 for p in truth.places)  # some submaps are on no line of the file
    expected = score_map(map_dir, labels_file).evaluation

    session = prepare(build_parser().parse_args(["explore", str(map_dir), "--labels", str(labels_file), "--annotate",
                                                 "--user", "tester"]))
    explorer, annotator = serve_session(server, session)
    try:
        view = explorer.attach()
        assert view.evaluation.outcome == expected.outcome
        assert view.file_evaluation.outcome == expected.outcome
        text = view.panel.map_facts.content
        assert f"TP {expected.tp} · FP {expected.fp} · TN {expected.tn} · FN {expected.fn}" in text
        assert "every submap labelled" in text and "blue-grey" not in text
        # one "unsure" click: the panel scores the labelled ones and still shows evaluate's figures
        unsure = load_map(map_dir).nodes[0][0]
        annotator.label(unsure, "unsure")
        assert unsure not in view.evaluation.outcome
        on_file = score_map(map_dir, labels_file).evaluation
        assert view.file_evaluation.outcome == on_file.outcome
        assert f"TP {on_file.tp} · FP {on_file.fp} · TN {on_file.tn} · FN {on_file.fn}" in view.panel.map_facts.content
    finally:
        annotator.stop()


def test_annotate_refuses_a_pairs_file(tmp_path):
    from colonslam.errors import SequenceError

    map_dir = write_synthetic_dataset(tmp_path / "data", 6, seed=2, points=10)
    pairs = tmp_path / "covisible_pairs.csv"
    pairs.write_text("submap_a,submap_b\n0,3\n")
    with pytest.raises(SequenceError, match="pair labels"):
        prepare(build_parser().parse_args(["explore", str(map_dir), "--labels", str(pairs), "--annotate"]))
    assert pairs.read_text() == "submap_a,submap_b\n0,3\n"


# ------------------------------------------------------------------------------- node frame

def _sim3(rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return float(np.exp(rng.normal())), q, rng.normal(size=3) * 5


def test_registered_submaps_share_the_node_frame_unregistered_ones_stay_apart():
    rng = np.random.default_rng(5)
    wall = rng.normal(size=(200, 3)) * [3, 1, 1]  # the place, in the reference's frame
    pose = np.eye(4)
    truth = _sim3(rng)  # submap 1's frame -> the reference's
    s, r, t = truth
    in_one = ((wall - t) @ r) / s  # the same wall as submap 1 saw it
    other = rng.normal(size=(150, 3)) * 40  # a submap that could not be registered
    geometry = [(wall, [pose]), (in_one, []), (other, [])]
    node = np.zeros(3)
    places, extent = node_frame_placements(geometry, [(1.0, np.eye(3), np.zeros(3)), truth, None], node)
    a, b, c = (p.apply(g[0]) for p, g in zip(places, geometry))
    assert np.allclose(a, b, atol=1e-9)  # the same wall lands on the same display points
    front = detail_center(node)
    assert np.percentile(np.linalg.norm(a - front, axis=1), 85) == pytest.approx(NODE_CLOUD_HALF_SIZE)
    gap = np.linalg.norm(c.mean(axis=0) - front)
    assert gap > NODE_CLOUD_HALF_SIZE + CLOUD_HALF_SIZE and extent >= gap  # beside the node's cloud
    rotation, position = places[1].pose(np.eye(4))  # a camera of submap 1 at its origin
    assert np.allclose(position + places[1].offset, places[1].apply(np.zeros((1, 3)))[0])
    assert np.allclose(rotation @ rotation.T, np.eye(3))


def test_registration_is_used_only_for_the_members_it_was_made_for():
    placements_ = {3: SubmapPlacement.identity(3, "reference", registered=True),
                   8: SubmapPlacement(8, True, 0.5, np.eye(3), np.ones(3), inliers=40, residual=0.01)}
    registrations = {4: NodeRegistration(node=4, reference=3, members=[3, 8], placements=placements_)}
    found, why = registration_for(registrations, [3, 8])
    assert found is registrations[4] and why == ""
    found, why = registration_for(registrations, [3, 8, 12])
    assert found is None and "its registration was made for 3, 8" in why
    assert "not in the map's registration" in registration_for(registrations, [5, 6])[1]
    assert "has no registration" in registration_for({}, [3, 8])[1]
    assert registration_for(registrations, [3], "registration.json cannot be used (bad)")[1].startswith(
        "registration.json cannot be used")


def test_nodes_behind_the_detail_are_those_it_covers_on_screen():
    positions = spiral_positions(12)
    selected = 5
    center = detail_center(positions[selected])
    camera = center + np.array([0.0, -0.55, 1.0]) / np.linalg.norm([0.0, -0.55, 1.0]) * 8
    hidden = nodes_behind_detail(positions, selected, camera, extent=1.4)
    assert selected not in hidden and hidden
    for n in range(len(positions)):
        ray = positions[n] - camera
        normal = center - camera
        hit = camera + ray * (normal @ normal) / (ray @ normal)
        assert (n in hidden) == (n != selected and np.linalg.norm(hit - center) <= 1.4 + 0.45)
    assert nodes_behind_detail(positions, selected, camera, extent=0.0, margin=0.0) == []


def test_a_session_draws_a_registered_node_in_its_frame_and_says_so(tiny_map, server, tmp_path):
    """The registration model of colonslam.register, written as a map would hold it: the largest
    node's second submap registered, the others (if any) not; a toggle shows each in its own frame."""
    from colonslam.register.store import write_registration

    data = load_explorer_data(tiny_map)
    node = max(range(len(data.tmap.nodes)), key=lambda n: len(data.tmap.nodes[n]))
    members = data.tmap.nodes[node]
    assert len(members) >= 2
    placements_ = {s: SubmapPlacement.identity(s, "too few matches") for s in members}
    placements_[members[0]] = SubmapPlacement.identity(members[0], "reference", registered=True)
    placements_[members[1]] = SubmapPlacement(members[1], True, 2.0, np.eye(3), np.ones(3), inliers=77,
                                              residual=0.012)
    write_registration(tiny_map, {node: NodeRegistration(node, members[0], list(members), placements_)})
    try:
        ex = Explorer(server, load_explorer_data(tiny_map))
        view = ex.attach()
        view.select(node)
        joined = {v.submap.id for v in view.detail.views if v.joined}
        assert joined == {members[0], members[1]}
        assert {v.submap.id for v in view.detail.views if v.note == "not registered"} == set(members[2:])
        note = view.panel.frame_note.content
        assert f"2 of {len(members)} submaps registered into submap {members[0]}" in note
        assert "77 inliers, residual 1.2 %" in note
        first, second = (next(v for v in view.detail.views if v.submap.id == s) for s in members[:2])
        x = np.array([[0.3, -0.2, 1.0]])
        assert np.allclose(second.placement.apply(x), first.placement.apply(2.0 * x + 1.0))  # its Sim(3)
        registration = ex.registrations[node]
        _, ply, count = view.export_bytes()  # the browser's export: as `colonslam export`, in the node frame
        assert ply == node_ply_bytes(ex.data.sequence, members, "image", registration) and count
        view.set_layer("frame", state.OWN_FRAMES)
        assert not any(v.joined for v in view.detail.views) and "own frame" in view.panel.frame_note.content
        assert view.export_bytes()[1] == node_ply_bytes(ex.data.sequence, members, "image")  # --frame submap
        view.set_layer("frame", state.NODE_FRAME)
        other = next((n for n, m in enumerate(view.view.nodes) if len(m) >= 2 and n != node), None)
        if other is not None:
            view.select(other)
            assert "not in the map's registration" in view.panel.frame_note.content
            assert not any(v.joined for v in view.detail.views)
    finally:
        (tiny_map / "registration.json").unlink()


def test_a_bad_registration_file_is_a_notice_not_a_stop(tiny_map, server):
    (tiny_map / "registration.json").write_text("{not json")
    try:
        data = load_explorer_data(tiny_map)
        assert data.registrations == {} and "registration.json cannot be used" in data.registration_note
        view = Explorer(server, data).attach()
        view.select(max(range(len(data.tmap.nodes)), key=lambda n: len(data.tmap.nodes[n])))
        assert "registration.json cannot be used" in view.panel.frame_note.content
    finally:
        (tiny_map / "registration.json").unlink()


def test_selecting_hides_the_nodes_behind_the_detail_with_their_edges(tiny_map, server):
    view = Explorer(server, load_explorer_data(tiny_map)).attach()
    node = max(range(len(view.view.nodes)), key=lambda n: len(view.view.nodes[n]))
    view.select(node)
    hidden = view.graph.hidden
    assert hidden and node not in hidden
    assert all(not view.graph.spheres[n].visible and not view.graph.labels[n].visible for n in hidden)
    assert all(a not in hidden and b not in hidden for a, b in view.graph.drawn_edges)
    view.select(None)
    assert not view.graph.hidden and all(view.graph.spheres[n].visible for n in range(len(view.view.nodes)))
    assert view.graph.drawn_edges == state.visible_edges(view.view, view._shown())
