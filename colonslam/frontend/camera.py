"""The camera of the processed frames: read from camera.json or guessed, cropped, and turned into
normalised rays (for the essential matrix) and COLMAP camera models (for reconstruction).

Endoscopes are fisheyes (Kannala-Brandt, COLMAP's OPENCV_FISHEYE); a pinhole camera may carry
OpenCV's radial-tangential distortion (k1, k2, p1, p2), COLMAP's OPENCV model.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from colonslam.config import refuse_named_fifo
from colonslam.errors import SequenceError
from colonslam.io.model import CAMERA_MODELS, Camera


def read_camera(path: str | Path) -> Camera:
    """A camera JSON file: the ``camera`` object of sequence.json, alone or inside a sequence.json."""
    path = Path(path)
    refuse_named_fifo(path, SequenceError, "camera file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SequenceError(path, "camera file does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SequenceError(path, f"not a valid JSON camera file ({exc})") from None
    except OSError as exc:  # a folder, no permission
        raise SequenceError(path, f"cannot read camera file ({exc.strerror or exc})") from None
    if isinstance(data, dict) and isinstance(data.get("camera"), dict):
        data = data["camera"]
    if not isinstance(data, dict):
        raise SequenceError(path, "must hold a JSON object with model, width, height, fx, fy, cx, cy, k")
    try:
        camera = Camera(model=str(data["model"]), width=int(data["width"]), height=int(data["height"]),
                        fx=float(data["fx"]), fy=float(data["fy"]), cx=float(data["cx"]), cy=float(data["cy"]),
                        k=[float(v) for v in data.get("k", [])])
    except (KeyError, TypeError, ValueError) as exc:
        raise SequenceError(path, f"camera: missing or bad field ({exc})") from None
    if camera.model not in CAMERA_MODELS:
        raise SequenceError(path, f"camera model {camera.model!r} unknown (use one of {', '.join(CAMERA_MODELS)})")
    values = [camera.fx, camera.fy, camera.cx, camera.cy, *camera.k]
    if not all(math.isfinite(v) for v in values) or camera.fx <= 0 or camera.fy <= 0 or camera.width <= 0 \
            or camera.height <= 0:
        raise SequenceError(path, "camera: focal lengths and size must be positive and finite")
    if camera.model == "kannala_brandt" and len(camera.k) not in (0, 4):
        raise SequenceError(path, f"camera: kannala_brandt needs 4 coefficients k1..k4, got {len(camera.k)}")
    if camera.model == "pinhole" and len(camera.k) not in (0, 4):
        raise SequenceError(path, f"camera: pinhole distortion is k1, k2, p1, p2 (4 values), got {len(camera.k)}")
    return camera


def fit_camera(camera: Camera, input_size: tuple[int, int], crop: tuple[int, int, int, int] | None,
               source: str | Path = "--camera") -> Camera:
    """The camera of the cropped frames: given for the full frame (the crop shifts it) or for the crop."""
    if crop is None:
        if (camera.width, camera.height) != tuple(input_size):
            raise SequenceError(source, f"camera is {camera.width}x{camera.height}, the frames are "
                                        f"{input_size[0]}x{input_size[1]}")
        return camera
    x, y, w, h = crop
    if (camera.width, camera.height) == (w, h):
        return camera
    if (camera.width, camera.height) == tuple(input_size):
        return replace(camera, width=w, height=h, cx=camera.cx - x, cy=camera.cy - y)
    raise SequenceError(source, f"camera is {camera.width}x{camera.height}: neither the frames "
                                f"({input_size[0]}x{input_size[1]}) nor the crop ({w}x{h})")


def guess_camera(width: int, height: int, fov_deg: float) -> Camera:
    """An equidistant fisheye seeing ``fov_deg`` across the image diagonal: typical of colonoscopes."""
    f = 0.5 * math.hypot(width, height) / math.radians(fov_deg / 2)
    return Camera("kannala_brandt", width, height, f, f, width / 2 - 0.5, height / 2 - 0.5, [0.0, 0.0, 0.0, 0.0])


def normalised(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Pixels (x, y; pixel centres at integers) -> normalised image coordinates x/z, y/z (N, 2).

    Fisheye rays beyond ~85 degrees off the axis have no pinhole equivalent; they come back as
    large values and simply fail the epipolar test.
    """
    if len(points) == 0:
        return np.zeros((0, 2), np.float64)
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1]], np.float64)
    k = np.array((list(camera.k) + [0.0] * 4)[:4], np.float64)
    if camera.model == "kannala_brandt":
        out = cv2.fisheye.undistortPoints(pts, K, k)
    else:
        out = cv2.undistortPoints(pts, K, k)
    return out.reshape(-1, 2)


def colmap_camera(camera: Camera):
    """The pycolmap camera (COLMAP puts pixel centres at +0.5, so the principal point moves by half a pixel)."""
    import pycolmap

    cx, cy = camera.cx + 0.5, camera.cy + 0.5
    k = (list(camera.k) + [0.0] * 4)[:4]
    if camera.model == "kannala_brandt":
        model, params = "OPENCV_FISHEYE", [camera.fx, camera.fy, cx, cy, *k]
    elif any(k):
        model, params = "OPENCV", [camera.fx, camera.fy, cx, cy, *k]
    else:
        model, params = "PINHOLE", [camera.fx, camera.fy, cx, cy]
    cam = pycolmap.Camera(model=model, width=camera.width, height=camera.height, params=params)
    cam.has_prior_focal_length = True  # a known focal length lets COLMAP start from fisheye pairs
    return cam
