"""COLMAP importer: each sparse model (``sparse/0``, ``sparse/1``, ...) becomes one submap.

This is how COLMAP, and the SLAM pipelines that export COLMAP models, reach ColonSLAM. Poses are
the camera in the model's frame (the inverse of COLMAP's ``cam_from_world``); 3D points keep their
colours; the model's scale and frame stay the model's own.
"""

from __future__ import annotations

import math
import os
from pathlib import Path, PurePosixPath

import cv2  # noqa: F401  -- OpenCV before pycolmap: the other order crashes PNG writing
import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.layout import frame_from_name, is_sequence_folder, natural_key
from colonslam.io.model import Camera, Keyframe, Sequence, Submap
from colonslam.io.sequence import write_sequence

_MODEL_FILES = ("cameras.bin", "cameras.txt")
_FISHEYE = {"OPENCV_FISHEYE"}
_PINHOLE = {"SIMPLE_PINHOLE", "PINHOLE"}


def find_models(sparse_dir: Path) -> list[Path]:
    """The model folders under ``sparse_dir`` in natural order (or ``sparse_dir`` itself)."""
    if not sparse_dir.is_dir():
        raise SequenceError(sparse_dir, "COLMAP sparse folder does not exist")
    if any((sparse_dir / f).exists() for f in _MODEL_FILES):
        return [sparse_dir]
    models = [d for d in sparse_dir.iterdir() if d.is_dir() and any((d / f).exists() for f in _MODEL_FILES)]
    if not models:
        raise SequenceError(sparse_dir, "no COLMAP models found (expected 0/, 1/, ... holding cameras.bin or "
                                        "cameras.txt)")
    return sorted(models, key=lambda d: natural_key(d.name))


def _read_model(path: Path):
    import pycolmap

    try:
        os.fsencode(path).decode("utf-8")
    except UnicodeDecodeError:
        raise SequenceError(path, "COLMAP cannot open a folder whose name is not valid UTF-8 (rename it)") from None
    try:
        return pycolmap.Reconstruction(str(path))
    except Exception as exc:  # pycolmap raises RuntimeError / ValueError on broken files
        raise SequenceError(path, f"cannot read COLMAP model ({' '.join(str(exc).split())[:200]})") from None


def camera_from_colmap(cam) -> tuple[Camera, str | None]:
    """Our camera, plus a note when COLMAP's distortion model has no equivalent here."""
    name = cam.model.name if hasattr(cam.model, "name") else str(cam.model)
    params = [float(v) for v in cam.params]
    fx, fy = float(cam.focal_length_x), float(cam.focal_length_y)
    cx, cy = float(cam.principal_point_x), float(cam.principal_point_y)
    if name in _FISHEYE:
        return Camera("kannala_brandt", int(cam.width), int(cam.height), fx, fy, cx, cy, params[4:8]), None
    note = None if name in _PINHOLE else f"COLMAP camera model {name} imported as pinhole; distortion dropped"
    return Camera("pinhole", int(cam.width), int(cam.height), fx, fy, cx, cy, []), note


def _where(model_dir: Path, image) -> tuple[Path, str]:
    """The file and line that register ``image``: what a user opens to fix a bad name."""
    text = model_dir / "images.txt"
    if text.is_file():
        with open(text, encoding="utf-8", errors="replace") as handle:
            for line_no, line in enumerate(handle, start=1):
                fields = line.split()
                if len(fields) >= 10 and fields[0] == str(image.image_id) and not line.startswith("#"):
                    return text, f"line {line_no}"
    return model_dir / "images.bin", f"image {image.image_id}"


def image_source(images_dir: Path, model_dir: Path, image) -> Path:
    """Where the image COLMAP registers lies; names must stay inside the images folder."""
    name = PurePosixPath(image.name.replace("\\", "/"))
    if not image.name or name.is_absolute() or ".." in name.parts or Path(image.name).is_absolute():
        path, where = _where(model_dir, image)
        raise SequenceError(path, f"{where}: image name {image.name!r} is not inside the images folder "
                                  f"(names must be relative to {images_dir}, without '..')")
    return images_dir.joinpath(*name.parts)


def submap_from_model(submap_id: int, name: str, rec, images_dir: Path, fps: float | None,
                      model_dir: Path | None = None) -> Submap:
    images = [im for im in rec.images.values() if im.has_pose]
    if not images:
        raise SequenceError(images_dir, f"COLMAP model {name} registers no images")
    keyframes, seen = [], {}
    for order, image in enumerate(sorted(images, key=lambda im: natural_key(im.name))):
        source = image_source(images_dir, model_dir or images_dir, image)
        if not source.is_file():
            raise SequenceError(source, f"image registered by COLMAP model {name} is missing")
        base = Path(image.name).name
        if base in seen:
            raise SequenceError(source, f"two images of model {name} share the file name {base}")
        seen[base] = source
        cam_from_world = np.eye(4)
        cam_from_world[:3, :4] = image.cam_from_world().matrix()
        frame = frame_from_name(base)
        frame = order if frame is None else frame
        keyframes.append(Keyframe(image_path=source, frame=frame, pose=np.linalg.inv(cam_from_world),
                                  timestamp=frame / fps if fps else None))
    keyframes.sort(key=lambda kf: kf.frame)
    frames = [kf.frame for kf in keyframes]
    if len(set(frames)) != len(frames):
        raise SequenceError(images_dir, f"COLMAP model {name}: image names give duplicate frame numbers")
    points = [p for p in rec.points3D.values()]
    xyz = np.array([p.xyz for p in points], dtype=np.float32).reshape(-1, 3)
    rgb = np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3)
    return Submap(id=submap_id, name=name, keyframes=keyframes, points=xyz, colors=rgb)


def import_colmap(sparse_dir: str | Path, images_dir: str | Path, out: str | Path, link: bool = False,
                  fps: float | None = None, overwrite: bool = False) -> Sequence:
    """Validate everything first (models, names, images, camera), then write ``out`` in one step."""
    from colonslam.io.paths import check_new_output

    sparse_dir, images_dir, out = Path(sparse_dir), Path(images_dir), Path(out)
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise SequenceError(None, f"--fps must be a positive frame rate, got {fps}")
    if not images_dir.is_dir():
        raise SequenceError(images_dir, "images folder does not exist")
    check_new_output(out, overwrite=overwrite, inputs=[sparse_dir, images_dir], is_ours=is_sequence_folder,
                     what="sequence")
    submaps, camera, notes = [], None, []
    for model_dir in find_models(sparse_dir):
        rec = _read_model(model_dir)
        name = model_dir.name if model_dir != sparse_dir else "0"
        submaps.append(submap_from_model(len(submaps), name, rec, images_dir, fps, model_dir))
        if camera is None and rec.cameras:
            camera, note = camera_from_colmap(next(iter(rec.cameras.values())))
            if camera.problem():
                raise SequenceError(model_dir, f"COLMAP camera: {camera.problem()}")
            notes += [note] if note else []
    source = "; ".join([f"imported from COLMAP models in {sparse_dir.resolve()}"] + notes)
    sequence = Sequence(name=out.name, root=out, submaps=submaps, camera=camera, fps=fps, source=source)
    return write_sequence(sequence, out, overwrite=overwrite, link_images=link)
