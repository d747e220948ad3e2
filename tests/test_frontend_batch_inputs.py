"""What ``colonslam batch`` makes of each path: a sequence, a video, a frame folder, or a folder of these."""

from __future__ import annotations

import pytest

from colonslam.batch.inputs import classify
from colonslam.batch.runner import plan
from colonslam.errors import SequenceError
from colonslam.topo.config import SLAMConfig


def sequence(root):
    (root / "000" / "KeyFrames").mkdir(parents=True)
    (root / "000" / "KeyFrames" / "f_0.png").write_bytes(b"")
    return root


def frames(root):
    root.mkdir(parents=True)
    for i in range(3):
        (root / f"f_{i}.png").write_bytes(b"")
    return root


def video(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"")
    return path


def kinds(path):
    return [(item.path.name, item.kind, item.name) for item in classify(path)]


def test_each_kind_of_input(tmp_path):
    assert kinds(sequence(tmp_path / "seq")) == [("seq", "sequence", "seq")]
    assert kinds(frames(tmp_path / "frames")) == [("frames", "frames", "frames")]
    assert kinds(video(tmp_path / "clip.mp4")) == [("clip.mp4", "video", "clip")]
    assert kinds(video(tmp_path / "clip.unknown")) == [("clip.unknown", "video", "clip")]  # named: tried as a video


def test_an_archive_folder_holds_all_three_in_natural_order(tmp_path):
    archive = tmp_path / "archive"
    sequence(archive / "seq_10")
    sequence(archive / "seq_9")
    frames(archive / "cam")
    video(archive / "exam_2.MOV")
    video(archive / "notes.txt")  # not a video by its name: left out of a folder
    (archive / "empty").mkdir()
    (archive / ".exam.video-work").mkdir()
    assert kinds(archive) == [("cam", "frames", "cam"), ("exam_2.MOV", "video", "exam_2"),
                              ("seq_9", "sequence", "seq_9"), ("seq_10", "sequence", "seq_10")]


def test_nothing_usable_is_one_line(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(SequenceError, match="neither a sequence, a video, a folder of frames"):
        classify(tmp_path / "empty")
    with pytest.raises(SequenceError, match="does not exist"):
        classify(tmp_path / "missing")


def test_plan_gives_videos_the_front_end_and_keeps_names_apart(tmp_path):
    sequence(tmp_path / "a" / "exam")
    video(tmp_path / "b" / "exam.mp4")
    video(tmp_path / "sequences.mp4")  # would collide with the front end's folder of sequences
    result = plan([tmp_path / "a" / "exam", tmp_path / "b", tmp_path / "sequences.mp4"], tmp_path / "out",
                  SLAMConfig(mode="retrieval"))
    assert [(job.name, job.video is not None) for job in result.jobs] == [
        ("a-exam", False), ("b-exam", True), ("sequences-2", True)]
    assert result.jobs[1].frontend_dir == tmp_path / "out" / "sequences" / "b-exam"
    assert not result.rejected


def test_an_input_given_twice_is_mapped_once(tmp_path):
    seq = sequence(tmp_path / "seq")
    result = plan([seq, tmp_path / "." / "seq", tmp_path], tmp_path / "out", SLAMConfig(mode="retrieval"))
    assert [job.name for job in result.jobs] == ["seq"] and len(result.repeated) == 2
