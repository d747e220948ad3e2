"""Hostile arguments of the newer commands (video, simulate-video, batch, snapshot, explore, export).

Same contract as test_hostile_outputs: exit code 2, one stderr line naming the path or option and
the problem, no traceback, nothing on disk changed, and no model loaded: every refusal comes
before the work (a video tracked for an hour must not then fail to write, or replace the input).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hostile import Case, assert_refused_before_models, fifo, sequence, tiny_map

from colonslam.io.images import write_image


def _file(tmp: Path, name: str = "a_file") -> Path:
    (tmp / name).write_text("not a folder\n")
    return tmp / name


def _nonempty(tmp: Path) -> Path:
    (tmp / "notes").mkdir()
    (tmp / "notes" / "thesis.tex").write_text("precious\n")
    return tmp / "notes"


def _frames(tmp: Path) -> Path:
    rng = np.random.default_rng(0)
    for i in range(3):
        write_image(tmp / "frames" / f"frame_{i:04d}.png", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return tmp / "frames"


def _video(tmp: Path, *extra: str, out: Path | None = None) -> list[str]:
    return ["video", str(_frames(tmp)), "--out", str(out or tmp / "vout"), *extra]


def _simulate_video(tmp: Path, *extra: str, out: Path | None = None) -> list[str]:
    return ["simulate-video", "--out", str(out or tmp / "svout"), *extra]


def _batch(tmp: Path, *extra: str, out: Path | None = None) -> list[str]:
    return ["batch", str(sequence(tmp / "seq")), "--out", str(out or tmp / "bout"), "--sequential", *extra]


def _fifo_ground_truth(tmp: Path) -> list[str]:
    root = sequence(tmp / "seq")
    (root / "labels.txt").write_text("0\n1\n2\n")
    fifo(root / "ground_truth" / "covisibility.json")
    return ["evaluate", "--ceiling", str(root)]


CASES = {
    # video
    "video input missing": Case(lambda t: ["video", str(t / "nope.mp4"), "--out", str(t / "o")], "nope.mp4",
                                "input does not exist"),
    "video --out under a file": Case(lambda t: _video(t, out=_file(t) / "o"), "a_file", "is a file, not a folder"),
    "video --out the input frames": Case(lambda t: _video(t, out=t / "frames"), "frames", "would replace the input"),
    "video --overwrite of an unrelated folder": Case(lambda t: _video(t, "--overwrite", out=_nonempty(t)), "notes",
                                                     "holds no sequence; refusing to replace it"),
    "video --camera a folder": Case(lambda t: _video(t, "--camera", str(t)), "{tmp}", "cannot read camera file"),
    # simulate-video, simulate
    "simulate-video --out under a file": Case(lambda t: _simulate_video(t, out=_file(t) / "o"), "a_file",
                                              "is a file, not a folder"),
    "simulate-video --overwrite of an unrelated folder": Case(
        lambda t: _simulate_video(t, "--overwrite", out=_nonempty(t)), "notes", "refusing to replace it"),
    "simulate-video --fps -1": Case(lambda t: _simulate_video(t, "--fps", "-1"), "--fps", "positive frame rate"),
    "simulate-video --fps nan over an existing output": Case(
        lambda t: _simulate_video(t, "--fps", "nan", out=_nonempty(t)), "--fps", "positive frame rate"),
    "simulate-video --seed -1": Case(lambda t: _simulate_video(t, "--seed", "-1"), "--seed", "non-negative integer"),
    "simulate --seed -1": Case(lambda t: ["simulate", "--profile", "tiny", "--seed", "-1", "--out", str(t / "s")],
                               "--seed", "non-negative integer"),
    # batch
    "batch --out under a file": Case(lambda t: _batch(t, out=_file(t) / "o"), "a_file", "is a file, not a folder"),
    "batch --out the input": Case(lambda t: _batch(t, out=t / "seq"), "seq", "would replace the input"),
    "batch --out a folder holding the input": Case(lambda t: _batch(t, out=t), "{tmp}", "would replace the input"),
    "batch --out an unrelated non-empty folder": Case(lambda t: _batch(t, out=_nonempty(t)), "notes",
                                                      "holds no batch output"),
    "batch --workers 0": Case(lambda t: _batch(t, "--workers", "0"), "--workers", "must be >= 1"),
    "batch --retries -1": Case(lambda t: _batch(t, "--retries", "-1"), "--retries", "must be >= 0"),
    "batch --cpus-per-task 0": Case(lambda t: _batch(t, "--cpus-per-task", "0"), "--cpus-per-task", "must be > 0"),
    "batch --gpus-per-task -1": Case(lambda t: _batch(t, "--gpus-per-task", "-1"), "--gpus-per-task", "must be >= 0"),
    "batch --out SEQ/03, named like a submap": Case(lambda t: _batch(t, out=t / "seq" / "03"), "03",
                                                    "03 is named like its submap folders"),
    "batch --out inside a submap folder": Case(lambda t: _batch(t, out=t / "seq" / "01" / "b"), "01/b",
                                               "01 is one of its submap folders"),
    "batch of a folder of sequences, --out inside one": Case(
        lambda t: (sequence(t / "all" / "seq_a"), sequence(t / "all" / "seq_b"),
                   ["batch", str(t / "all"), "--out", str(t / "all" / "seq_b" / "7"), "--sequential"])[-1],
        "seq_b/7", "7 is named like its submap folders"),
    "batch of one missing folder": Case(lambda t: ["batch", str(t / "nope"), "--out", str(t / "o"), "--sequential"],
                                        "nope", "does not exist"),
    "train --val a file": Case(lambda t: ["train", "--sequences", str(sequence(t / "seq")), "--val", str(_file(t)),
                                          "--out", str(t / "L.pt")], "a_file", "is a file, not a sequence folder"),
    # localize: its output folder is no submap of either sequence
    "localize --out SEQ/03, named like a submap": Case(
        lambda t: ["localize", str(tiny_map(t)), str(t / "seq"), "--out", str(t / "seq" / "03")], "03",
        "03 is named like its submap folders"),
    "localize --out inside a submap of the query": Case(
        lambda t: (tiny_map(t), sequence(t / "query"),
                   ["localize", str(t / "map"), str(t / "query"), "--out", str(t / "query" / "01" / "loc")])[-1],
        "01/loc", "01 is one of its submap folders"),
    "localize --out SEQ/notes/keyframes": Case(
        lambda t: ["localize", str(tiny_map(t)), str(t / "seq"), "--out", str(t / "seq" / "notes" / "keyframes")],
        "keyframes", "would make notes look like a submap"),
    # snapshot, export: never into the map folder, never over a file of another kind
    "snapshot --out the map.json": Case(lambda t: ["snapshot", str(tiny_map(t)), "--out", str(t / "map" / "map.json")],
                                        "map.json", "is inside the input folder"),
    "snapshot --out over labels.txt": Case(lambda t: ["snapshot", str(tiny_map(t)), "--out",
                                                      str(t / "seq" / "labels.txt")], "labels.txt",
                                           "is not a .html or .htm file"),
    "snapshot --out under a file": Case(lambda t: ["snapshot", str(tiny_map(t)), "--out", str(_file(t) / "s.html")],
                                        "a_file", "is a file, not a folder"),
    "export --out the map.json": Case(lambda t: ["export", str(tiny_map(t)), "--node", "0", "--out",
                                                 str(t / "map" / "map.json")], "map.json", "is inside the input folder"),
    "export --out over labels.txt": Case(lambda t: ["export", str(tiny_map(t)), "--node", "0", "--out",
                                                    str(t / "seq" / "labels.txt")], "labels.txt", "not a .ply file"),
    # relabel, evaluate --ceiling (simulated sequences only; options checked before the sequence is read)
    "relabel --set place_threshold=-1": Case(lambda t: ["relabel", str(t / "nope"), "--set", "place_threshold=-1"],
                                             "--set place_threshold=-1", "must be in [0.0, 1.0]"),
    "relabel --set keyframe_threshold=nan": Case(lambda t: ["relabel", str(t), "--set", "keyframe_threshold=nan"],
                                                 "keyframe_threshold", "must be in [0.0, 1.0]"),
    "relabel of a sequence the simulator did not write": Case(lambda t: ["relabel", str(sequence(t / "seq"))],
                                                              "simulation.json", "not a simulated sequence"),
    "evaluate --ceiling --out under a file": Case(lambda t: ["evaluate", "--ceiling", str(sequence(t / "seq")),
                                                             "--out", str(_file(t) / "o")], "a_file", "is a file"),
    "evaluate --ceiling of a sequence without ground truth": Case(
        lambda t: ["evaluate", "--ceiling", str(sequence(t / "seq"))], "seq", "ground-truth"),
    "evaluate --ceiling with a FIFO as ground truth": Case(_fifo_ground_truth, "covisibility.json", "is a FIFO"),
    "evaluate --noise without --ceiling": Case(lambda t: ["evaluate", str(tiny_map(t)), "--noise", "0.1"], "--noise",
                                               "only applies to --ceiling"),
    "evaluate MAP and --ceiling together": Case(lambda t: ["evaluate", str(tiny_map(t)), "--ceiling", str(t / "seq")],
                                                "--ceiling", "runs alone"),
    # explore
    "explore --host a..b": Case(lambda t: ["explore", str(tiny_map(t)), "--port", "0", "--host", "a..b"], "'a..b'",
                                "cannot listen on host"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_command_is_one_clear_line(name, tmp_path, capfd, monkeypatch):
    assert_refused_before_models(CASES[name], tmp_path, capfd, monkeypatch)


def test_a_failed_batch_input_is_named_once(tmp_path, capfd):
    from colonslam.cli import main

    _file(tmp_path)
    assert main(["batch", str(tmp_path / "a_file"), "--out", str(tmp_path / "b"), "--sequential"]) == 2
    named = [line for line in capfd.readouterr().err.splitlines() if "a_file" in line]
    assert named and all(line.count("a_file") == 1 for line in named), named  # the display's line and the last one
    assert named[-1] == f"colonslam batch: {tmp_path / 'a_file'}: not a video OpenCV can read (expected mp4, avi, mov, ...)"


def test_corrupt_keyframe_cells_are_a_sequence_error(tmp_path):
    from colonslam.errors import SequenceError
    from colonslam.sim.groundtruth import KeyframeCells

    (tmp_path / "keyframe_cells.npz").write_bytes(b"PK\x03\x04 not a zip archive")
    with pytest.raises(SequenceError, match="unreadable ground-truth keyframe cells"):
        KeyframeCells.load(tmp_path / "keyframe_cells.npz")


def test_explorer_names_the_address_it_listens_on_readably():
    """--host localhost is this machine only; --host :: warns with '[::]:PORT', not ':::PORT'."""
    from colonslam_explorer.command import safety_notice

    local, warns = safety_notice("localhost", 8080)
    assert not warns and "localhost:8080 only" in local
    message, warns = safety_notice("::", 8080)
    assert warns and "[::]:8080 (every IPv6 interface" in message and ":::" not in message
