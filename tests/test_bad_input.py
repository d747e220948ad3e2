"""Malformed sequences: each gives one line naming the file and the problem, exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from colonslam.cli import main
from colonslam.errors import SequenceError
from colonslam.io import read_sequence
from colonslam.io.images import write_image
from colonslam.io.ply import write_points_ply


def _good_sequence(root):
    rng = np.random.default_rng(0)
    for name in ("00", "01"):
        for frame in (1, 2, 3):
            write_image(root / name / "KeyFrames" / f"f_{frame:04d}.png",
                        rng.integers(0, 255, (16, 16, 3), dtype=np.uint8))
    return root


def _keyframes_json(root, submap="00", pose=None, image="f_0001.png"):
    entries = [{"image": f"f_{i:04d}.png", "frame": i} for i in (1, 2, 3)]
    entries[0]["image"] = image
    if pose is not None:
        entries[0]["T_submap_cam"] = pose
    (root / submap / "keyframes.json").write_text(json.dumps(entries))


def _rotation_z(angle):
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    return pose


CASES = {
    "missing folder": (lambda r: r / "nope", "nope", "does not exist"),
    "no submaps": (lambda r: (r / "empty").mkdir(parents=True) or r / "empty", "empty", "no submap folders"),
    "submap without images": (lambda r: (_good_sequence(r), (r / "02" / "KeyFrames").mkdir(parents=True))[0],
                              "02/KeyFrames", "no keyframe images"),
    "corrupt image": (lambda r: (_good_sequence(r), (r / "01" / "KeyFrames" / "f_0002.png").write_bytes(
        b"\x89PNG\r\n\x1a\nnot really"))[0], "f_0002.png", "cannot be decoded"),
    "keyframes.json not JSON": (lambda r: (_good_sequence(r), (r / "00" / "keyframes.json").write_text(
        "[{"))[0], "keyframes.json", "not valid JSON"),
    "keyframes.json names a missing image": (lambda r: (_good_sequence(r), _keyframes_json(
        r, image="f_0009.png"))[0], "keyframes.json", "'f_0009.png' is not in KeyFrames"),
    "non-finite pose": (lambda r: (_good_sequence(r), _keyframes_json(
        r, pose=[[1, 0, 0, float("nan")], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]))[0],
        "keyframes.json", "non-finite"),
    "non-rigid pose": (lambda r: (_good_sequence(r), _keyframes_json(
        r, pose=(_rotation_z(0.3) @ np.diag([1.2, 1, 1, 1])).tolist()))[0], "keyframes.json", "not rigid"),
    "reflection pose": (lambda r: (_good_sequence(r), _keyframes_json(
        r, pose=np.diag([1.0, 1.0, -1.0, 1.0]).tolist()))[0], "keyframes.json", "not rigid"),
    "truncated points.ply": (lambda r: (_good_sequence(r), write_points_ply(
        r / "00" / "points.ply", np.zeros((10, 3))), (r / "00" / "points.ply").write_bytes(
        (r / "00" / "points.ply").read_bytes()[:-17]))[0], "points.ply", "corrupt PLY"),
    "points.ply that is not PLY": (lambda r: (_good_sequence(r), (r / "01" / "points.ply").write_text(
        "x y z\n1 2 3\n"))[0], "points.ply", "not a PLY file"),
    "labels name an unknown submap": (lambda r: (_good_sequence(r), (r / "labels.txt").write_text(
        "0\n1-5\n"))[0], "labels.txt", "submap 5 is not in the sequence"),
    "labels list a submap twice": (lambda r: (_good_sequence(r), (r / "labels.txt").write_text(
        "0-1\n\n 1 \n"))[0], "labels.txt", "listed twice"),
    "labels hold a non-number": (lambda r: (_good_sequence(r), (r / "labels.txt").write_text("0-a\n"))[0],
                                 "labels.txt", "'a' is not a submap id"),
    "duplicate keyframe numbers": (lambda r: (_good_sequence(r), write_image(
        r / "01" / "KeyFrames" / "f_2.png", np.zeros((16, 16, 3), np.uint8)))[0], "01/KeyFrames",
        "duplicate keyframe number 2"),
    "unsupported sequence.json version": (lambda r: (_good_sequence(r), (r / "sequence.json").write_text(
        json.dumps({"format": "colonslam-sequence", "version": 9})))[0], "sequence.json", "version 9"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_malformed_input_is_one_clear_line(case, tmp_path, capsys):
    make, where, reason = CASES[case]
    root = make(tmp_path / "seq")
    with pytest.raises(SequenceError) as info:
        read_sequence(root, check_images=True)
    assert where in str(info.value) and reason in str(info.value)
    assert main(["info", str(root)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and where in lines[0] and reason in lines[0]
    assert "Traceback" not in captured.err and captured.out == ""


def test_real_process_exits_2_without_traceback(tmp_path):
    root = CASES["non-rigid pose"][0](tmp_path / "seq")
    result = subprocess.run([sys.executable, "-m", "colonslam.cli", "info", str(root)],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "not rigid" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_closed_pipe_ends_quietly(tiny_sequence):
    """`colonslam info SEQ | head -1`: the reader goes away, the command ends without a traceback."""
    process = subprocess.Popen([sys.executable, "-m", "colonslam.cli", "info", str(tiny_sequence)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # nobody reads: the first write breaks the pipe
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=120) == 141
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr


def test_labels_tolerate_spaces_and_blank_lines(tmp_path):
    root = _good_sequence(tmp_path / "seq")
    (root / "labels.txt").write_text("\n 1 - 0 \n\n")
    labels = read_sequence(root).labels
    assert labels.places == [[0, 1]]
    assert labels.is_place_start(0) and not labels.is_place_start(1) and labels.positives(1) == {0}
