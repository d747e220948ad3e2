"""Hostile sequences: images, point clouds, cameras, keyframes.json, folders, labels.

Each case is built in a temporary folder and run through the real CLI entry point; it must give
exit code 2, exactly one line on stderr naming the file and the problem (captured at the file
descriptor, so a C library printing behind Python's back fails the test), no traceback, and leave
the disk as it was. Cases that must be accepted (valid ASCII PLY, a Latin-1 file name) are below.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from hostile import (
    Case,
    assert_refused,
    camera,
    fifo,
    keyframe_entries,
    sequence,
    with_camera,
    with_keyframes,
    with_sequence_json,
    write_json,
)

from colonslam.cli import main
from colonslam.errors import SequenceError
from colonslam.io import read_sequence
from colonslam.io.images import MAX_IMAGE_PIXELS, image_size, read_image, write_image
from colonslam.io.ply import read_points_ply, write_points_ply

REPO = Path(__file__).resolve().parents[1]


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_declaring(width: int, height: int) -> bytes:
    """A small, well-formed PNG header declaring a huge image (a decompression bomb's shape)."""
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + _chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + _chunk(b"IEND", b""))


def _image(tmp: Path, data: bytes, name: str = "f_0002.png") -> list[str]:
    root = sequence(tmp / "seq")
    (root / "01" / "KeyFrames" / name).write_bytes(data)
    return ["info", str(root)]


def _valid_png(size=(20, 24)) -> bytes:
    from colonslam.io.images import encode_image

    return encode_image(np.full((*size, 3), 90, np.uint8))


def _corrupt_crc(tmp: Path) -> list[str]:
    data = bytearray(_valid_png())
    data[29] ^= 0xFF  # inside IHDR's CRC: libpng would print "libpng error: IHDR: CRC error"
    return _image(tmp, bytes(data))


def _ply(tmp: Path, text: bytes) -> list[str]:
    root = sequence(tmp / "seq")
    (root / "00" / "points.ply").write_bytes(text)
    return ["info", str(root)]


ASCII_HEADER = b"ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\nproperty float z\nend_header\n"


def _symlink(tmp: Path, make) -> list[str]:
    root = sequence(tmp / "seq")
    make(root)
    return ["info", str(root)]


def _loop_keyframes(root: Path) -> None:
    os.symlink("KeyFrames", root / "02" / "KeyFramesLoop")
    os.rename(root / "02" / "KeyFrames", root / "02" / "old")
    os.symlink("KeyFrames", root / "02" / "KeyFrames")  # points at itself


def _misnamed(root: Path) -> None:
    os.rename(root / "01" / "KeyFrames", root / "01" / "keyframes")


def _like_submap(root: Path) -> None:
    (root / "03").mkdir()  # named like the others, no KeyFrames/: ids after it would shift


def _images_without_folder(root: Path) -> None:
    (root / "03").mkdir()
    write_image(root / "03" / "f_0001.png", np.zeros((20, 24, 3), np.uint8))


def _loop_image(root: Path) -> None:
    os.symlink("f_9.png", root / "01" / "KeyFrames" / "f_9.png")  # a loop, named like frame 9


def _loop_submap(root: Path) -> None:
    os.symlink("05", root / "05")


def _labels(tmp: Path, text: str) -> list[str]:
    root = sequence(tmp / "seq")
    (root / "labels.txt").write_text(text, encoding="utf-8")
    return ["info", str(root)]


def _fifo(tmp: Path, where: str) -> list[str]:
    root = sequence(tmp / "seq")
    fifo(root / where)
    return ["info", str(root)]


CASES = {
    # files that are FIFOs: opening one would wait forever for a writer
    "labels.txt a FIFO": Case(lambda t: _fifo(t, "labels.txt"), "labels.txt", "is a FIFO"),
    "sequence.json a FIFO": Case(lambda t: _fifo(t, "sequence.json"), "sequence.json", "is a FIFO"),
    "points.ply a FIFO": Case(lambda t: _fifo(t, "01/points.ply"), "points.ply", "is a FIFO"),
    "keyframes.json a FIFO": Case(lambda t: _fifo(t, "01/keyframes.json"), "keyframes.json", "is a FIFO"),
    "keyframe image a FIFO": Case(lambda t: _fifo(t, "01/KeyFrames/f_0009.png"), "f_0009.png",
                                  "not a regular file"),
    "labels.txt a folder": Case(lambda t: _symlink(t, lambda r: (r / "labels.txt").mkdir()), "labels.txt",
                                "is a folder, not a labels file"),
    # images
    "PNG declaring 2^30+ pixels": Case(lambda t: _image(t, png_declaring(40000, 40000)), "f_0002.png", "megapixels"),
    "PNG declaring 16000x16000": Case(lambda t: _image(t, png_declaring(16000, 16000)), "f_0002.png", "megapixels"),
    "1x1 keyframe": Case(lambda t: _image(t, _valid_png((1, 1))), "f_0002.png", "at least 16 pixels"),
    "truncated PNG": Case(lambda t: _image(t, _valid_png()[:60]), "f_0002.png", "cannot be decoded"),
    "PNG with a bad CRC": Case(_corrupt_crc, "f_0002.png", "cannot be decoded"),
    "text named .png": Case(lambda t: _image(t, b"hello"), "f_0002.png", "not a PNG or JPEG"),
    "empty .jpg": Case(lambda t: _image(t, b"", "f_0004.jpg"), "f_0004.jpg", "cannot be decoded"),
    "folder named like an image": Case(lambda t: _symlink(t, lambda r: (r / "01" / "KeyFrames" / "f_7.png").mkdir()),
                                       "f_7.png", "not a regular file"),
    "symlink-loop image": Case(lambda t: _symlink(t, _loop_image), "f_9.png", "symlink loop"),
    "TIFF keyframes": Case(lambda t: _image(t, b"II*\0", "f_0005.tif"), "f_0005.tif", "only PNG and JPEG"),
    # point clouds
    "ASCII PLY with a short row": Case(lambda t: _ply(t, ASCII_HEADER % 2 + b"1 2 3\n1 2\n"), "points.ply",
                                       "corrupt PLY"),
    "PLY declaring 10^11 points": Case(lambda t: _ply(t, ASCII_HEADER % 10**11 + b"1 2 3\n"), "points.ply",
                                       "corrupt PLY"),
    "PLY with NaN": Case(lambda t: _ply(t, ASCII_HEADER % 1 + b"nan 0 0\n"), "points.ply", "non-finite"),
    "PLY without vertices": Case(lambda t: _ply(t, b"ply\nformat ascii 1.0\nend_header\n"), "points.ply",
                                 "no 'vertex' element"),
    "PLY with an unknown type": Case(lambda t: _ply(t, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty floot x\n"
                                                       b"end_header\n1\n"), "points.ply", "corrupt PLY"),
    # camera
    "camera width 0": Case(lambda t: with_camera(t, width=0), "sequence.json", "width must be a positive"),
    "camera height -1": Case(lambda t: with_camera(t, height=-1), "sequence.json", "height must be a positive"),
    "camera width 256.9": Case(lambda t: with_camera(t, width=256.9), "sequence.json", "whole number"),
    "camera height true": Case(lambda t: with_camera(t, height=True), "sequence.json", "height must be a positive"),
    "camera fx 0": Case(lambda t: with_camera(t, fx=0), "sequence.json", "focal lengths must be positive"),
    "camera fy 0": Case(lambda t: with_camera(t, fy=0.0), "sequence.json", "focal lengths must be positive"),
    "camera fx NaN": Case(lambda t: with_camera(t, fx=float("nan")), "sequence.json", "fx must be a finite"),
    "camera cy Infinity": Case(lambda t: with_camera(t, cy=float("inf")), "sequence.json", "cy must be a finite"),
    "camera fx text": Case(lambda t: with_camera(t, fx="20"), "sequence.json", "fx must be a finite"),
    "principal point outside": Case(lambda t: with_camera(t, cx=500.0), "sequence.json", "outside"),
    "Kannala-Brandt with 2 coefficients": Case(lambda t: with_camera(t, model="kannala_brandt", k=[0.1, 0.2]),
                                               "sequence.json", "needs 4 distortion coefficients"),
    "pinhole with distortion": Case(lambda t: with_camera(t, k=[0.1, 0, 0, 0]), "sequence.json", "has no distortion"),
    "unknown camera model": Case(lambda t: with_camera(t, model="fisheye9"), "sequence.json", "unknown"),
    "camera not an object": Case(lambda t: with_sequence_json(t, camera=[1, 2]), "sequence.json", "JSON object"),
    "camera without fy": Case(lambda t: with_sequence_json(t, camera={k: v for k, v in camera().items() if k != "fy"}),
                              "sequence.json", "missing field(s) fy"),
    # sequence.json
    "fps true": Case(lambda t: with_sequence_json(t, fps=True), "sequence.json", "fps must be a positive"),
    "fps Infinity": Case(lambda t: with_sequence_json(t, fps=float("inf")), "sequence.json", "fps must be a positive"),
    "name not text": Case(lambda t: with_sequence_json(t, name=7), "sequence.json", "'name' must be text"),
    "sequence.json nested 100000 deep": Case(lambda t: (sequence(t / "seq"), (t / "seq" / "sequence.json").write_text(
        "[" * 100000 + "]" * 100000), ["info", str(t / "seq")])[-1], "sequence.json", "JSON"),
    # keyframes.json
    "the same image twice": Case(lambda t: with_keyframes(t, keyframe_entries() + [{"image": "f_0001.png",
                                                                                     "frame": 9}]),
                                 "keyframes.json", "listed twice"),
    "t true": Case(lambda t: with_keyframes(t, [e | {"t": True} for e in keyframe_entries()]), "keyframes.json",
                   "'t' must be a finite number"),
    "1 of 3 images listed": Case(lambda t: with_keyframes(t, keyframe_entries((1,))), "keyframes.json",
                                 "lists 1 of the 3 images"),
    "frame 10**400 with fps": Case(lambda t: with_keyframes(t, [e | {"frame": 10**400 + e["frame"]}
                                                                for e in keyframe_entries()], fps=25.0),
                                   "keyframes.json", "out of range"),
    "negative frame": Case(lambda t: with_keyframes(t, [e | {"frame": -e["frame"]} for e in keyframe_entries()]),
                           "keyframes.json", "out of range"),
    "image not a name": Case(lambda t: with_keyframes(t, [{"image": 5}]), "keyframes.json", "must be a file name"),
    "pose of strings": Case(lambda t: with_keyframes(t, [keyframe_entries()[0] | {"T_submap_cam": ["1"] * 16}]
                                                      + keyframe_entries((2, 3))), "keyframes.json", "must be 4x4"),
    "pose with 10**400": Case(lambda t: with_keyframes(t, [keyframe_entries()[0] | {"T_submap_cam": [10**400] * 16}]
                                                       + keyframe_entries((2, 3))), "keyframes.json", "non-finite"),
    "fps 10**400": Case(lambda t: with_sequence_json(t, fps=10**400), "sequence.json", "got 10000000000"),
    "fps 10**400 is cut": Case(lambda t: with_sequence_json(t, fps=10**400), "sequence.json", "…(401 digits)"),
    "camera fx 10**400": Case(lambda t: with_camera(t, fx=10**400), "sequence.json", "fx must be a finite number"),
    "Kannala-Brandt k1 10**400": Case(lambda t: with_camera(t, model="kannala_brandt", k=[10**400, 0, 0, 0]),
                                      "sequence.json", "k must be finite numbers"),
    "t 10**400": Case(lambda t: with_keyframes(t, [e | {"t": 10**400} for e in keyframe_entries()]),
                      "keyframes.json", "'t' must be a finite number, got 10000"),
    "a 500-character image name is cut": Case(lambda t: with_keyframes(t, [{"image": "x" * 500}]), "keyframes.json",
                                              "…(502 characters) is not in KeyFrames/"),
    "400-digit submap id in labels is cut": Case(lambda t: _labels(t, "0-" + "9" * 400 + "\n"), "labels.txt",
                                                 "submap 99999999999999999999…(400 digits) is not in the sequence"),
    "escape sequence in a file name": Case(lambda t: _image(t, b"hello", "f_\x1b]0;pwned\x07_0002.png"),
                                           "f_\\x1b]0;pwned\\x07_0002.png", "not a PNG or JPEG"),
    "200-digit frame in a file name": Case(lambda t: _image(t, _valid_png(), "f_" + "9" * 200 + ".png"),
                                           "f_999", "out of range"),
    # folders that look like submaps
    "KeyFrames misnamed keyframes": Case(lambda t: _symlink(t, _misnamed), "01", "must be named exactly KeyFrames"),
    "KeyFrames a symlink loop": Case(lambda t: _symlink(t, _loop_keyframes), "02", "symlink loop"),
    "KeyFrames a broken symlink": Case(lambda t: _symlink(t, lambda r: (os.rename(r / "02" / "KeyFrames", r / "x"),
                                                                         os.symlink("/nonexistent/k",
                                                                                    r / "02" / "KeyFrames"))),
                                       "02", "broken symlink"),
    "submap folder a symlink loop": Case(lambda t: _symlink(t, _loop_submap), "05", "symlink loop"),
    "empty folder named like a submap": Case(lambda t: _symlink(t, _like_submap), "03", "named like the submap"),
    "images without KeyFrames/": Case(lambda t: _symlink(t, _images_without_folder), "03", "holds images"),
    "keyframes.json without KeyFrames/": Case(lambda t: _symlink(t, lambda r: write_json(r / "sub" / "keyframes.json",
                                                                                          [])), "sub",
                                              "holds keyframes.json"),
    # labels
    "superscript digit in labels": Case(lambda t: _labels(t, "0-¹\n"), "labels.txt", "is not a submap id"),
    "Arabic-Indic digit in labels": Case(lambda t: _labels(t, "0-\u0661\n"), "labels.txt", "is not a submap id"),
    "labels not UTF-8": Case(lambda t: (sequence(t / "seq"), (t / "seq" / "labels.txt").write_bytes(b"0-\xff\n"),
                                        ["info", str(t / "seq")])[-1], "labels.txt", "cannot read labels"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_sequence_is_one_clear_line(name, tmp_path, capfd):
    assert_refused(CASES[name], tmp_path, capfd)


def test_oversized_png_is_refused_before_decoding(tmp_path, monkeypatch):
    from PIL import Image

    path = tmp_path / "bomb.png"
    path.write_bytes(png_declaring(16000, 16000))
    monkeypatch.setattr(Image.Image, "load", lambda self: pytest.fail("decoded a 256-megapixel image"))
    with pytest.raises(SequenceError, match="256 megapixels"):
        read_image(path)
    path.write_bytes(png_declaring(9000, 9000))
    with pytest.raises(SequenceError, match="9000x9000"):
        image_size(path)
    assert 16000 * 16000 > MAX_IMAGE_PIXELS


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_truncated_keyframes_are_found_when_the_sequence_is_opened(suffix, tmp_path, monkeypatch):
    """Without decoding the whole ones: their end marker is read instead (a large file is truncated
    beyond its first 64 KiB, where the header is)."""
    import colonslam.io.images as images
    from colonslam.io.images import check_keyframe, encode_image

    data = encode_image(np.random.default_rng(0).integers(0, 255, (400, 400, 3), dtype=np.uint8), suffix)
    assert len(data) > 120_000
    whole, cut, padded = tmp_path / f"whole{suffix}", tmp_path / f"cut{suffix}", tmp_path / f"padded{suffix}"
    whole.write_bytes(data)
    cut.write_bytes(data[:100_000])
    padded.write_bytes(data + b"\0" * 10_000)  # trailing data after the end marker: decoded to decide
    decoded = []
    monkeypatch.setattr(images, "read_image", lambda path: decoded.append(Path(path).name) or read_image(path))
    assert check_keyframe(whole) == (400, 400) and decoded == []
    assert check_keyframe(padded) == (400, 400) and decoded == [padded.name]
    with pytest.raises(SequenceError, match="cannot be decoded"):
        check_keyframe(cut)


def test_sixteen_bit_and_grey_pngs_decode_like_opencv(tmp_path):
    import cv2

    grey16 = (np.arange(20 * 24, dtype=np.uint16).reshape(20, 24) * 130)
    write_image(tmp_path / "g16.png", grey16)
    expected = cv2.cvtColor(cv2.imread(str(tmp_path / "g16.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert (read_image(tmp_path / "g16.png") == expected).all()
    write_image(tmp_path / "g8.png", (grey16 >> 8).astype(np.uint8))
    assert image_size(tmp_path / "g8.png") == (24, 20) and read_image(tmp_path / "g8.png").shape == (20, 24, 3)


def test_valid_ascii_and_empty_ply_load(tmp_path):
    path = tmp_path / "a.ply"
    path.write_bytes(b"ply\nformat ascii 1.0\ncomment any writer\nelement vertex 2\nproperty double x\n"
                     b"property double y\nproperty double z\nproperty uchar red\nproperty uchar green\n"
                     b"property uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
                     b"0 0 0 255 0 0\n1 2 3 0 255 0\n")
    points, colors, _ = read_points_ply(path)
    assert points.tolist() == [[0, 0, 0], [1, 2, 3]] and colors.tolist() == [[255, 0, 0], [0, 255, 0]]
    path.write_bytes(ASCII_HEADER % 0)
    points, colors, _ = read_points_ply(path)
    assert points.shape == (0, 3) and colors is None


def test_binary_ply_round_trip_keeps_attributes(tmp_path):
    rng = np.random.default_rng(1)
    points, colors = rng.normal(size=(50, 3)).astype(np.float32), rng.integers(0, 255, (50, 3), dtype=np.uint8)
    write_points_ply(tmp_path / "b.ply", points, colors, {"submap": np.arange(50, dtype=np.int32)})
    back, back_colors, extra = read_points_ply(tmp_path / "b.ply")
    assert (back == points).all() and (back_colors == colors).all() and (extra["submap"] == np.arange(50)).all()


def test_sequence_with_ascii_points_and_odd_folder_names_loads(tmp_path, capfd):
    root = sequence(tmp_path / "seq", names=["2", "1²", "10"])
    (root / "10" / "points.ply").write_bytes(ASCII_HEADER % 1 + b"1 2 3\n")
    (root / "notes").mkdir()  # unrelated folders and a dangling link to a video are not submaps
    os.symlink("/unmounted/disk/video.mp4", root / "video.mp4")
    assert main(["info", str(root)]) == 0
    out = capfd.readouterr().out
    assert "1/3 submaps, 1 points" in out
    assert [s.name for s in read_sequence(root).submaps] == ["1²", "2", "10"]


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "colonslam.cli", *args], capture_output=True, env=env, timeout=120,
                          check=False)


def test_latin1_paths_do_not_crash(tmp_path):
    """Non-UTF-8 names (a Latin-1 'Müller') used to crash OpenCV (exit 139); now they read, or fail in one line."""
    root = Path(os.fsdecode(bytes(tmp_path) + b"/M\xfcller"))
    sequence(root, names=["00", os.fsdecode(b"sub\xe9")])
    good = Path(os.fsdecode(bytes(root) + b"/00/KeyFrames/f_\xe9_0009.png"))
    write_image(good, np.zeros((20, 24, 3), np.uint8))
    result = _run_cli("info", os.fsdecode(bytes(root)))
    assert result.returncode == 0, result.stderr
    assert b"submaps    2" in result.stdout and b"keyframes  7" in result.stdout
    assert b"M\\xfcller" in result.stdout and b"\\udc" not in result.stdout
    Path(os.fsdecode(bytes(root) + b"/00/KeyFrames/f_0002.png")).write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    result = _run_cli("info", os.fsdecode(bytes(root)))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert b"f_0002.png" in result.stderr and b"Traceback" not in result.stderr
    assert b"/M\\xfcller/" in result.stderr, result.stderr  # as docs/input-checks.md says, not \udcfc


def test_messages_are_safe_to_show_on_a_terminal(capfd):
    from colonslam.errors import SequenceError, one_line, short, warn

    assert one_line("a\x1b]0;title\x07 b\x9b c\x7f") == "a\\x1b]0;title\\x07 b\\x9b c\\x7f"
    assert one_line(os.fsdecode(b"M\xfcller")) == "M\\xfcller"
    assert str(SequenceError("x\ny.png", "bad")) == "x\\x0ay.png: bad"  # a newline in a name stays visible
    assert one_line("got " + "7" * 400) == "got " + "7" * 20 + "…(400 digits)"
    assert one_line("frame 9007199254740992") == "frame 9007199254740992"  # ordinary numbers stay whole
    assert short(10**400).endswith("…(401 digits)") and len(short(10**400)) < 60 and short("ok") == "'ok'"
    warn("f_\x1b[2J.png", "odd")
    assert capfd.readouterr().err == "warning: f_\\x1b[2J.png: odd\n"


def test_latin1_depth_and_image_writes(tmp_path):
    path = Path(os.fsdecode(bytes(tmp_path) + b"/d\xe9pth/f_1.png"))
    write_image(path, np.arange(20 * 24, dtype=np.uint16).reshape(20, 24))
    assert read_image(path).shape == (20, 24, 3)
