"""Bad inputs to ``colonslam video``: one line naming the file and the problem, exit code 2, nothing written."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest

from colonslam.cli import main
from colonslam.frontend.camera import fit_camera, guess_camera, normalised, read_camera
from colonslam.frontend.source import FrameSource, parse_crop
from colonslam.io.images import write_image
from colonslam.io.model import Camera


def frames_folder(root, sizes):
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i, (w, h) in enumerate(sizes):
        write_image(root / f"f_{i:04d}.png", rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
    return root


def tiny_video(path, frames=5, size=(64, 48)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10, size)
    for i in range(frames):
        writer.write(np.full((size[1], size[0], 3), 20 * i, np.uint8))
    writer.release()
    return path


def put(path, data: bytes):
    path.write_bytes(data)
    return path


def made(path):
    path.mkdir()
    return path


def run(capsys, *argv):
    code = main(["video", *map(str, argv)])
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


CASES = {
    "missing input": (lambda d: d / "nope.mp4", [], "nope.mp4", "does not exist"),
    "not a video": (lambda d: put(d / "notes.mp4", b"hello, not a video"), [], "notes.mp4",
                    "not a video OpenCV can read"),
    "truncated video": (lambda d: put(d / "cut.mp4", tiny_video(d / "full.mp4").read_bytes()[:300]), [], "cut.mp4",
                        "no frames OpenCV can decode"),
    "empty file": (lambda d: put(d / "empty.mp4", b""), [], "empty.mp4", "zero frames"),
    "zero frames": (lambda d: tiny_video(d / "none.mp4", frames=0), [], "none.mp4", "holds no frames"),
    "empty folder": (lambda d: made(d / "frames"), [], "frames", "holds no frames"),
    "inconsistent frame sizes": (lambda d: frames_folder(d / "mixed", [(32, 24), (32, 24), (40, 24)]), [],
                                 "f_0002.png", "frame is 40x24, the first frame is 32x24"),
    "corrupt frame": (lambda d: (frames_folder(d / "bad", [(32, 24)] * 3), (d / "bad" / "f_0001.png").write_bytes(
        b"\x89PNG\r\n\x1a\nbroken"))[0], [], "f_0001.png", "cannot be decoded"),
    "crop outside the frame": (lambda d: tiny_video(d / "v.mp4"), ["--crop", "10,10,64,48"], "v.mp4",
                               "does not fit the 64x48 frames"),
    "malformed crop": (lambda d: tiny_video(d / "v.mp4"), ["--crop", "1,2,3"], "--crop", "expected x,y,w,h"),
    "camera file missing": (lambda d: tiny_video(d / "v.mp4"), ["--camera", "nocam.json"], "nocam.json",
                            "does not exist"),
    "bad option": (lambda d: tiny_video(d / "v.mp4"), ["--set", "tracking.min_inliers=1"], "min_inliers",
                   "must be >= 8"),
    "bad stride": (lambda d: tiny_video(d / "v.mp4"), ["--stride", "0"], "--stride", ">= 1"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_and_exit_2(case, tmp_path, capsys, monkeypatch):
    make, extra, names, says = CASES[case]
    monkeypatch.chdir(tmp_path)
    target = make(tmp_path)
    out = tmp_path / "seq"
    code, err = run(capsys, target, "--out", out, "--quiet", *extra)
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("colonslam video: error:"), err
    assert names in err[0] and says in err[0], err[0]
    assert not out.exists() and not (tmp_path / ".seq.video-work").exists()


def test_bad_camera_files(tmp_path):
    path = tmp_path / "camera.json"
    for text, says in [("{", "not a valid JSON"), ("[1, 2]", "JSON object"),
                       (json.dumps({"model": "pinhole", "width": 10}), "missing or bad field"),
                       (json.dumps({"model": "orthographic", "width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 5,
                                    "cy": 5}), "unknown"),
                       (json.dumps({"model": "pinhole", "width": 10, "height": 10, "fx": -1, "fy": 1, "cx": 5,
                                    "cy": 5}), "positive"),
                       (json.dumps({"model": "kannala_brandt", "width": 10, "height": 10, "fx": 1, "fy": 1, "cx": 5,
                                    "cy": 5, "k": [0.1]}), "4 coefficients")]:
        path.write_text(text)
        with pytest.raises(Exception, match=says):
            read_camera(path)


def test_camera_follows_the_crop(tmp_path):
    full = Camera("kannala_brandt", 384, 192, 100, 100, 95.5, 95.5, [0, 0, 0, 0])
    cropped = fit_camera(full, (384, 192), (0, 0, 192, 192))
    assert (cropped.width, cropped.height, cropped.cx) == (192, 192, 95.5)
    shifted = fit_camera(full, (384, 192), (10, 0, 192, 192))
    assert shifted.cx == 85.5
    given_for_crop = Camera("pinhole", 192, 192, 100, 100, 96, 96, [])
    assert fit_camera(given_for_crop, (384, 192), (0, 0, 192, 192)) is given_for_crop
    with pytest.raises(Exception, match="neither the frames"):
        fit_camera(Camera("pinhole", 100, 100, 1, 1, 50, 50, []), (384, 192), (0, 0, 192, 192))


def test_fisheye_rays_invert_the_projection():
    from colonslam.sim.geometry import FisheyeCamera

    sim = FisheyeCamera.from_fov(320, 256, 140.0)
    camera = Camera(**sim.to_dict())
    rng = np.random.default_rng(1)
    rays = rng.normal(size=(50, 3))
    rays[:, 2] = np.abs(rays[:, 2]) + 0.3
    pixels = sim.project(rays)
    xy = normalised(camera, pixels)
    assert np.allclose(xy, rays[:, :2] / rays[:, 2:], atol=1e-4)
    guess = guess_camera(320, 256, 140.0)
    assert guess.fx == pytest.approx(sim.f)


def test_pinhole_cameras_with_and_without_distortion():
    """OpenCV's k1, k2, p1, p2: rays come back through the distortion, and COLMAP gets the same model."""
    from colonslam.frontend.camera import colmap_camera

    rng = np.random.default_rng(2)
    rays = np.c_[rng.uniform(-0.6, 0.6, (40, 2)), np.ones(40)]
    for k in ([], [-0.2, 0.05, 0.001, -0.002]):
        camera = Camera("pinhole", 640, 480, 500.0, 505.0, 319.5, 239.5, k)
        K = np.array([[500.0, 0, 319.5], [0, 505.0, 239.5], [0, 0, 1]])
        pixels, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, np.array((k + [0.0] * 4)[:4]))
        assert np.allclose(normalised(camera, pixels.reshape(-1, 2)), rays[:, :2], atol=1e-4)
        colmap = colmap_camera(camera)
        assert colmap.model.name == ("OPENCV" if k else "PINHOLE")
        assert np.allclose(colmap.params[:4], [500.0, 505.0, 320.0, 240.0])  # COLMAP's pixel centres at +0.5


def test_frame_source_stride_numbers_and_crop(tmp_path):
    folder = frames_folder(tmp_path / "f", [(32, 24)] * 7)
    source = FrameSource(folder, crop=(4, 2, 20, 16), fps=10, stride=3)
    frames = list(source.frames())
    assert [f.index for f in frames] == [0, 3, 6] and frames[1].t == pytest.approx(0.3)
    assert frames[0].rgb.shape == (16, 20, 3)
    assert [f.position for f in source.frames(4)] == [6]
    video = FrameSource(tiny_video(tmp_path / "v.mp4", frames=6), stride=None, process_fps=5)
    assert video.stride == 2 and [f.index for f in video.frames()] == [0, 2, 4]
    assert parse_crop(None) is None and parse_crop("1,2,3,4") == (1, 2, 3, 4)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_unreadable_file(tmp_path, capsys):
    path = tiny_video(tmp_path / "locked.mp4")
    path.chmod(0)
    code, err = run(capsys, path, "--out", tmp_path / "seq", "--quiet")
    assert code == 2 and "permission denied" in err[0]


def test_unreadable_file_as_root_too(tmp_path, capsys, monkeypatch):
    """CI runs as root, which reads any file: the permission check is exercised by denying access."""
    from colonslam.frontend import source

    path = tiny_video(tmp_path / "locked.mp4")
    real_access = os.access
    monkeypatch.setattr(source.os, "access", lambda p, mode: False if str(p) == str(path) else real_access(p, mode))
    code, err = run(capsys, path, "--out", tmp_path / "seq", "--quiet")
    assert code == 2 and len(err) == 1 and "locked.mp4" in err[0] and "permission denied" in err[0]
    assert not (tmp_path / "seq").exists()
