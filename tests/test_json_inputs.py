"""JSON files a user gives or a product wrote, read through ``io.jsonfile.read_json``: each problem is
one ``ColonSLAMError`` naming the file, in the reader's own words where it has better ones."""

from __future__ import annotations

import os

import pytest

from colonslam.errors import MapError, SequenceError
from colonslam.io.jsonfile import read_json
from colonslam.sim.gca import _vertex_map, read_midline
from colonslam.sim.groundtruth import read_covisibility
from colonslam.sim.relabel import recorded_simulation
from colonslam.sim.video import read_video_truth
from colonslam.topo.reuse import load_localization


def test_read_json_names_the_file_and_the_problem(tmp_path):
    path = tmp_path / "doc.json"
    path.write_text('{"a": [1, 2]}')
    assert read_json(path) == {"a": [1, 2]}
    with pytest.raises(SequenceError, match="cannot read"):
        read_json(tmp_path / "absent.json")
    with pytest.raises(MapError, match=r"absent.json: nothing here"):
        read_json(tmp_path / "absent.json", MapError, missing="nothing here")
    with pytest.raises(SequenceError, match="is a folder, not a record"):
        read_json(tmp_path, what="record")
    path.write_text('{"a": ')
    with pytest.raises(MapError, match=r"doc.json: not valid JSON for a map \(line 1: "):
        read_json(path, MapError, "JSON for a map")
    path.write_text("[" * 100_000)
    with pytest.raises(SequenceError, match="nested too deeply"):
        read_json(path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_read_json_refuses_a_fifo_before_opening_it(tmp_path):
    fifo = tmp_path / "pipe.json"
    os.mkfifo(fifo)
    with pytest.raises(SequenceError, match="is a FIFO, not a regular localization file"):
        read_json(fifo, what="localization file")


def test_a_localization_file_missing_or_broken(tmp_path):
    with pytest.raises(MapError, match="localization file does not exist"):
        load_localization(tmp_path / "nothing.json")
    (tmp_path / "localization.json").write_text("{")
    with pytest.raises(MapError, match="not valid JSON for a localization"):
        load_localization(tmp_path)
    (tmp_path / "localization.json").write_text("[]")
    with pytest.raises(MapError, match="not a ColonSLAM localization file"):
        load_localization(tmp_path)


def test_simulator_records_missing_or_broken(tmp_path):
    with pytest.raises(SequenceError, match="not a simulated sequence"):
        recorded_simulation(tmp_path)
    truth = tmp_path / "ground_truth"
    truth.mkdir()
    (truth / "simulation.json").write_text('{"config": [], "seed": 1}')
    with pytest.raises(SequenceError, match="unreadable simulation record"):
        recorded_simulation(tmp_path)
    with pytest.raises(SequenceError, match="only `colonslam simulate-video` writes it"):
        read_video_truth(tmp_path)
    (truth / "video.json").write_text("{")
    with pytest.raises(SequenceError, match="video.json: not valid JSON"):
        read_video_truth(tmp_path)
    with pytest.raises(SequenceError, match="covisibility.json: missing ground-truth file"):
        read_covisibility(tmp_path)
    (truth / "covisibility.json").mkdir()
    with pytest.raises(SequenceError, match="is a folder, not a ground-truth file"):
        read_covisibility(tmp_path)


def test_a_ct_colons_centreline_and_vertex_map_missing_or_broken(tmp_path):
    with pytest.raises(SequenceError, match="centreline file does not exist"):
        read_midline(tmp_path / "line.json")
    line = tmp_path / "line.json"
    line.write_text('{"points": ')
    with pytest.raises(SequenceError, match="not valid JSON for a centreline"):
        read_midline(line)
    line.write_text('{"points": [[0, 0]]}')
    with pytest.raises(SequenceError, match="at least 10 points of 3 coordinates"):
        read_midline(line)
    mesh = tmp_path / "colon.vtk"
    assert _vertex_map(mesh, None, 3) is None  # no vertex map: none is used
    (tmp_path / "colon-map.jsn").write_text("[0, 1, 2]")
    assert _vertex_map(mesh, None, 3).tolist() == [0, 1, 2]
    assert _vertex_map(mesh, None, 4) is None  # a map of another mesh is not used
    for text, says in (("[0, 1,", "not valid JSON for a vertex map"), ('["a", "b"]', "list of vertex indices"),
                       ("7", "list of vertex indices")):
        (tmp_path / "colon-map.jsn").write_text(text)
        with pytest.raises(SequenceError, match=says):
            _vertex_map(mesh, None, 3)
