"""The second round's decisions without a browser: labels model and file, candidates, the
follow-up's walk, positions of nodes made by corrections, the snapshot's data and escaping."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from colonslam.errors import SequenceError
from colonslam.io.labels import format_labels, read_labels
from colonslam.io.model import CovisibilityLabels
from colonslam.topo.map import Decision
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.annotate import NEW, SAME, UNSURE, Act, Annotations, LabelStore
from colonslam_explorer.annotator import candidates_for, next_unlabelled
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.followup import caption, walk
from colonslam_explorer.layout import AnchoredLayout
from colonslam_explorer.snapshot import render, snapshot_document
from colonslam_explorer.state import evaluate_view


def test_annotations_assign_same_new_unsure():
    a = Annotations()
    a = a.assign(3, SAME, 0)  # 0 was not labelled: the two make a place
    assert a.labels().places == [[0, 3]] and a.status(0) == a.status(3) == SAME
    a = a.assign(5, SAME, 3).assign(7, NEW).assign(8, UNSURE)
    assert a.labels().places == [[0, 3, 5], [7]] and a.unsure == {8} and a.status(7) == NEW
    a = a.assign(3, NEW)  # 3 leaves its place; 0 and 5 stay together
    assert a.labels().places == [[0, 5], [3], [7]]
    a = a.assign(8, SAME, 7)  # unsure no more
    assert a.unsure == frozenset() and a.labels().places == [[0, 5], [3], [7, 8]]
    a = a.assign(0, UNSURE)
    assert a.labels().places == [[3], [5], [7, 8]] and a.labelled == {3, 5, 7, 8}
    with pytest.raises(ValueError):
        a.assign(1, SAME, 1)
    with pytest.raises(ValueError):
        a.assign(1, "maybe")


def test_refused_labels_leave_no_lock_file(tmp_path):
    """`explore --annotate --labels MAP/map.json`: refused, and nothing is left beside that file."""
    path = tmp_path / "map.json"
    path.write_text('{"format": "colonslam-map"}\n')
    with pytest.raises(SequenceError):
        LabelStore(path, 10).load()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.json"]
    labels = tmp_path / "labels.txt"
    store = LabelStore(labels, 10)
    store.save(Annotations().assign(2, SAME, 1), None)
    labels.write_text("1-2-77\n")
    with pytest.raises(SequenceError):
        store.load()
    assert store.lock_path.exists()  # not ours to remove: an earlier, successful call made it


def test_label_store_round_trip_lock_and_foreign_writes(tmp_path):
    path = tmp_path / "labels.txt"
    store = LabelStore(path, 10)
    assert store.load() == Annotations() and not path.exists()
    a = Annotations().assign(2, SAME, 1).assign(4, UNSURE)
    store.save(a, Act(2, SAME, 1, "alice"))
    assert path.read_text() == "1-2\n" and read_labels(path, 10).places == [[1, 2]]
    assert not store.changed_on_disk()
    assert LabelStore(path, 10).load() == a  # a restart resumes, unsure included
    fresh = LabelStore(path, 10)
    fresh.load()
    assert fresh.who_labelled()[2]["who"] == "alice"
    path.write_text("1-2-3\n")  # another program
    assert store.changed_on_disk() and store.load().labels().places == [[1, 2, 3]]
    path.write_text("1-2-77\n")
    with pytest.raises(SequenceError, match="submap 77 is not in the sequence"):
        store.load()
    store.sidecar.write_text("{broken")
    path.write_text("1-2\n")
    with pytest.raises(SequenceError, match="annotation record"):
        store.load()

    # two writers at once: the file is always a whole labels.txt of one of them
    store.sidecar.unlink()
    writers = [LabelStore(path, 10) for _ in range(4)]
    versions = [Annotations().assign(i + 1, SAME, 0) for i in range(4)]

    def write(i: int) -> None:
        for _ in range(20):
            writers[i].save(versions[i], None)

    threads = [threading.Thread(target=write, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert path.read_text() in {format_labels(v.labels()) for v in versions}


def test_partial_labels_score_only_labelled_submaps():
    nodes = [[0, 3, 5], [1], [2, 4]]
    labels = CovisibilityLabels([[0, 3], [2, 4]])
    full = evaluate_view(nodes, labels)
    assert full.outcome[5] == "FP"  # unlabelled 5 counts as a new place when all are scored
    partial = evaluate_view(nodes, labels, labelled={0, 3, 2, 4})
    assert 5 not in partial.outcome and partial.fp == 0 and partial.tp == 2


def test_candidates_and_next_unlabelled():
    nodes = [[0, 4, 9], [1, 6], [2]]
    order = candidates_for(9, nodes, [{"node": 1, "score": 0.8}, {"node": 7}], 10)
    assert order[:2] == [4, 0] and order[2:4] == [1, 6] and sorted(order) == [s for s in range(10) if s != 9]
    a = Annotations().assign(0, NEW).assign(1, UNSURE)
    assert next_unlabelled(a, None, 4, +1) == 1  # unsure still needs a look
    assert next_unlabelled(a, 1, 4, +1) == 2 and next_unlabelled(a, 3, 4, +1) == 1
    assert next_unlabelled(a, 2, 4, -1) == 1


def test_followup_walk():
    decisions = [Decision(0, 2, False, "lightglue", lg_matches=120), Decision(1, None, False, "none", adds_edge=False),
                 Decision(2, 2, False, "network", score_l=0.9), Decision(3, 5, False, "network", score_l=0.95)]
    w = walk(decisions)
    assert w.visits == {2: 2, 5: 1} and w.path == [(2, 5)] and w.position == 5 and w.lost == 1
    assert walk(decisions, 2).visits == {2: 1} and walk(decisions, 2).lost == 1
    assert "lost" in caption(walk(decisions, 2)) and "node 5" in caption(w)
    assert walk(decisions, 1e300).k == 4 and walk(decisions, -3).k == 0


def test_nodes_made_by_corrections_do_not_sit_on_others():
    base = [[0, 3], [1], [2, 4, 5]]
    positions = np.array([[0.0, 0, 0], [1.6, 0, 0], [3.2, 0, 0]])
    layout = AnchoredLayout.of(base, positions)
    after = [[0, 3], [1], [2, 5], [4]]  # 4 split off node 2
    placed = layout.positions(after)
    assert np.allclose(placed[:3], positions)  # the others keep their place
    assert min(np.linalg.norm(placed[3] - p) for p in placed[:3]) >= 1.0
    merged = [[0, 1, 3], [2, 4, 5]]  # node 1 merged into node 0: node 2 is now node 1, same place
    assert np.allclose(layout.positions(merged), positions[[0, 2]])


def test_snapshot_data_is_inert_html(tmp_path):
    data = load_explorer_data(write_synthetic_dataset(tmp_path, 6, seed=11, points=10))
    data.sequence.name = "</script><script>alert(1)</script>"
    document = snapshot_document(data, 1, 64, 60)
    assert len(document["nodes"]) == len(data.tmap.nodes) and document["selected"] is not None
    assert all(len(s["thumbs"]) == 1 and s["thumbs"][0].startswith("data:image/jpeg;base64,")
               for s in document["submaps"].values())
    html = render(document)
    assert "<script>alert" not in html and html.count("</script>") == 2  # data cannot close its tag
    payload = html[html.index('id="snapshot-data">') + 19: html.index("</script>")]
    assert json.loads(payload)["title"] == data.sequence.name
