"""COLMAP importer: each sparse model (``sparse/0``, ``sparse/1``, ...) becomes one submap.

This is how COLMAP, and the SLAM pipelines that export COLMAP models, reach ColonSLAM. Poses are
the camera in the model's frame (the inverse of COLMAP's ``cam_from_world``); 3D points keep their
colours; the model's scale and frame stay the model's own.
"""

from __future__ import annotations

from pathlib import Path

import cv2  # noqa: F401  -- before pycolmap (ENVIRONMENT.md)
import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.model import Camera, Keyframe, Sequence, Submap
from colonslam.io.sequence import frame_from_name, natural_key, write_sequence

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


def submap_from_model(submap_id: int, name: str, rec, images_dir: Path, fps: float | None) -> Submap:
    images = [im for im in rec.images.values() if im.has_pose]
    if not images:
        raise SequenceError(images_dir, f"COLMAP model {name} registers no images")
    keyframes, seen = [], {}
    for order, image in enumerate(sorted(images, key=lambda im: natural_key(im.name))):
        source = images_dir / image.name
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
    sparse_dir, images_dir, out = Path(sparse_dir), Path(images_dir), Path(out)
    if not images_dir.is_dir():
        raise SequenceError(images_dir, "images folder does not exist")
    submaps, camera, notes = [], None, []
    for model_dir in find_models(sparse_dir):
        rec = _read_model(model_dir)
        name = model_dir.name if model_dir != sparse_dir else "0"
        submaps.append(submap_from_model(len(submaps), name, rec, images_dir, fps))
        if camera is None and rec.cameras:
            camera, note = camera_from_colmap(next(iter(rec.cameras.values())))
            notes += [note] if note else []
    source = "; ".join([f"imported from COLMAP models in {sparse_dir.resolve()}"] + notes)
    sequence = Sequence(name=out.name, root=out, submaps=submaps, camera=camera, fps=fps, source=source)
    return write_sequence(sequence, out, overwrite=overwrite, link_images=link)


def import_colmap_command(args) -> int:
    from colonslam.io.summary import format_summary

    sequence = import_colmap(args.sparse_dir, args.images_dir, args.out, link=args.link, fps=args.fps)
    print(f"wrote {args.out}")
    print(format_summary(sequence))
    return 0
