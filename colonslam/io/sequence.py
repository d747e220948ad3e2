"""Sequence folders (layout: README and docs/input-checks.md): read, validate, write.

A bare ColonSLAM-layout folder (``<submap>/KeyFrames/*.png`` only) is a valid sequence; every
other file is optional and adds poses, points, camera or labels.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError, short
from colonslam.io.atomic import atomic_directory, atomic_write_text
from colonslam.io.images import check_keyframe, read_image
from colonslam.io.jsonfile import read_json
from colonslam.io.labels import read_sequence_labels, write_sequence_labels
from colonslam.io.layout import (
    KEYFRAME_DIR,
    MAX_FRAME,
    RESERVED_DIRS,
    find_submap_dirs,
    frame_from_name,
    keyframe_images,
    natural_key,
)
from colonslam.io.model import Camera, Keyframe, Sequence, Submap, is_finite_number
from colonslam.io.ply import read_points_ply, write_points_ply

SEQUENCE_FORMAT = "colonslam-sequence"
SEQUENCE_VERSION = 1
ROTATION_TOLERANCE = 1e-3
__all__ = ["KEYFRAME_DIR", "RESERVED_DIRS", "frame_from_name", "natural_key", "read_sequence", "write_sequence",
           "write_sequence_metadata"]


def read_sequence(root: str | Path, check_images: bool = False) -> Sequence:
    """Load a sequence; ``check_images`` also decodes every keyframe image to catch corrupt files.

    Every keyframe's header and end are always read (sizes within limits, a PNG or JPEG at all, not
    truncated: ``images.check_keyframe``), so that a bad image stops a run before it starts rather
    than halfway through.
    """
    root = Path(root)
    if not root.is_dir():
        raise SequenceError(root, "sequence folder does not exist" if not root.exists() else "not a folder")
    meta = _read_sequence_json(root / "sequence.json")
    camera = _parse_camera(meta.get("camera"), root / "sequence.json")
    fps = meta.get("fps")
    submaps = [_read_submap(i, d, fps) for i, d in enumerate(find_submap_dirs(root))]
    sequence = Sequence(name=meta.get("name") or root.name, root=root, submaps=submaps, camera=camera,
                        fps=fps, source=meta.get("source"))
    sequence.labels = read_sequence_labels(root, num_submaps=len(submaps))
    if check_images:
        validate_images(sequence)
    return sequence


def validate_images(sequence: Sequence) -> None:
    for submap in sequence.submaps:
        for kf in submap.keyframes:
            read_image(kf.image_path)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _read_sequence_json(path: Path) -> dict:
    if not path.exists():
        return {}
    meta = read_json(path)
    if not isinstance(meta, dict):
        raise SequenceError(path, "must hold a JSON object")
    if meta.get("format", SEQUENCE_FORMAT) != SEQUENCE_FORMAT:
        raise SequenceError(path, f"format is {short(meta.get('format'))}, expected {SEQUENCE_FORMAT!r}")
    version = meta.get("version", SEQUENCE_VERSION)
    if version != SEQUENCE_VERSION or isinstance(version, bool):
        raise SequenceError(path, f"version {short(version)} is not supported (this ColonSLAM reads version "
                                  f"{SEQUENCE_VERSION})")
    fps = meta.get("fps")
    if fps is not None and (not is_finite_number(fps) or not fps > 0):
        raise SequenceError(path, f"fps must be a positive number, got {short(fps)}")
    for key in ("name", "source"):
        if meta.get(key) is not None and not isinstance(meta[key], str):
            raise SequenceError(path, f"{key!r} must be text, got {short(meta[key])}")
    return meta


def _whole(value):
    """256.0 -> 256 (some writers emit floats); anything else is left for the check to judge."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


def _parse_camera(data, path: Path) -> Camera | None:
    if data is None:
        return None
    if not isinstance(data, dict):
        raise SequenceError(path, f"camera must be a JSON object, got {short(data)}")
    missing = [k for k in ("model", "width", "height", "fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise SequenceError(path, f"camera: missing field(s) {', '.join(missing)}")
    k = data.get("k", [])
    if not isinstance(k, list):
        raise SequenceError(path, f"camera k must be a list of distortion coefficients, got {short(k)}")
    camera = Camera(model=data["model"], width=_whole(data["width"]), height=_whole(data["height"]),
                    fx=data["fx"], fy=data["fy"], cx=data["cx"], cy=data["cy"], k=list(k))
    problem = camera.problem()
    if problem:
        raise SequenceError(path, problem)
    for name in ("fx", "fy", "cx", "cy"):
        setattr(camera, name, float(getattr(camera, name)))
    camera.k = [float(v) for v in camera.k]
    return camera


def _check_frame(frame, source: Path, where: str) -> int:
    if not isinstance(frame, int) or isinstance(frame, bool):
        raise SequenceError(source, f"{where}: 'frame' must be an integer, got {short(frame)}")
    if not 0 <= frame <= MAX_FRAME:
        raise SequenceError(source, f"{where}: frame number {short(frame)} is out of range (0 to 2^53)")
    return frame


def read_submap(folder: str | Path, submap_id: int, fps: float | None = None) -> Submap:
    """One submap folder, checked as ``read_sequence`` checks it: what a live run reads as each submap
    arrives, instead of the whole growing sequence again."""
    return _read_submap(submap_id, Path(folder), fps)


def _read_submap(submap_id: int, folder: Path, fps: float | None) -> Submap:
    keyframe_dir = folder / KEYFRAME_DIR
    images = keyframe_images(folder)
    for path in images.values():
        check_keyframe(path)
    json_path = folder / "keyframes.json"
    if json_path.exists():
        keyframes = _parse_keyframes_json(json_path, images, fps)
    else:
        keyframes = []
        for i, (name, p) in enumerate(sorted(images.items(), key=lambda kv: natural_key(kv[0]))):
            frame = frame_from_name(name)
            frame = i if frame is None else _check_frame(frame, p, "file name")
            keyframes.append(Keyframe(image_path=p, frame=frame, timestamp=frame / fps if fps else None))
    frames: dict[int, str] = {}
    for kf in keyframes:
        if kf.frame in frames:
            raise SequenceError(keyframe_dir, f"duplicate keyframe number {kf.frame} "
                                              f"({frames[kf.frame]} and {kf.name})")
        frames[kf.frame] = kf.name
    keyframes.sort(key=lambda kf: kf.frame)
    submap = Submap(id=submap_id, name=folder.name, keyframes=keyframes, path=folder)
    ply_path = folder / "points.ply"
    if ply_path.exists():
        submap.points, submap.colors, _ = read_points_ply(ply_path)
    return submap


def _parse_keyframes_json(path: Path, images: dict[str, Path], fps: float | None) -> list[Keyframe]:
    entries = read_json(path)
    if not isinstance(entries, list) or not entries:
        raise SequenceError(path, "must hold a non-empty JSON list of keyframes")
    keyframes, listed = [], {}
    for i, entry in enumerate(entries):
        where = f"entry {i}"
        if not isinstance(entry, dict) or "image" not in entry:
            raise SequenceError(path, f"{where}: needs an 'image' field")
        name = entry["image"]
        if not isinstance(name, str):
            raise SequenceError(path, f"{where}: 'image' must be a file name, got {short(name)}")
        if name not in images:
            raise SequenceError(path, f"{where}: image {short(name)} is not in {KEYFRAME_DIR}/")
        if name in listed:
            raise SequenceError(path, f"{where}: image {short(name)} is listed twice (also entry {listed[name]})")
        listed[name] = i
        frame = entry.get("frame", frame_from_name(name))
        frame = _check_frame(frame, path, where)
        t = entry.get("t")
        if t is not None and not is_finite_number(t):
            raise SequenceError(path, f"{where}: 't' must be a finite number, got {short(t)}")
        if t is None and fps:
            t = frame / fps
        pose = entry.get("T_submap_cam")
        keyframes.append(Keyframe(image_path=images[name], frame=frame,
                                  timestamp=None if t is None else float(t),
                                  pose=None if pose is None else parse_pose(pose, path, where)))
    unlisted = sorted(set(images) - set(listed), key=natural_key)
    if unlisted:
        raise SequenceError(path, f"lists {len(listed)} of the {len(images)} images in {KEYFRAME_DIR}/; not "
                                  f"listed: {', '.join(unlisted[:3])}{' ...' if len(unlisted) > 3 else ''} "
                                  f"(list every keyframe, or move the others out of {KEYFRAME_DIR}/)")
    return keyframes


def parse_pose(value, path: Path, where: str) -> np.ndarray:
    """A 4x4 rigid transform (nested rows or 16 numbers, row-major); rejects anything else."""
    flat = value if not isinstance(value, list) or not all(isinstance(r, list) for r in value) else \
        [v for row in value for v in row]
    if not isinstance(flat, list) or len(flat) != 16 or not all(_is_number(v) for v in flat):
        raise SequenceError(path, f"{where}: T_submap_cam must be 4x4 (16 numbers, row-major)")
    try:
        pose = np.asarray(flat, dtype=np.float64).reshape(4, 4)
    except OverflowError:
        raise SequenceError(path, f"{where}: T_submap_cam holds non-finite values") from None
    if not np.isfinite(pose).all():
        raise SequenceError(path, f"{where}: T_submap_cam holds non-finite values")
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-6):
        raise SequenceError(path, f"{where}: T_submap_cam last row must be [0, 0, 0, 1]")
    rotation = pose[:3, :3]
    error = np.abs(rotation @ rotation.T - np.eye(3)).max()
    if error > ROTATION_TOLERANCE or np.linalg.det(rotation) < 0:
        raise SequenceError(path, f"{where}: T_submap_cam is not rigid (rotation not orthonormal, "
                                  f"error {error:.2g} > {ROTATION_TOLERANCE})")
    return pose


# ---------------------------------------------------------------------------------------- writing

def sequence_json(sequence: Sequence) -> dict:
    meta = {"format": SEQUENCE_FORMAT, "version": SEQUENCE_VERSION, "name": sequence.name}
    if sequence.fps is not None:
        meta["fps"] = sequence.fps
    if sequence.camera is not None:
        meta["camera"] = sequence.camera.to_dict()
    if sequence.source is not None:
        meta["source"] = sequence.source
    return meta


def keyframes_json(submap: Submap) -> list[dict]:
    entries = []
    for kf in submap.keyframes:
        entry: dict = {"image": kf.name, "frame": kf.frame}
        if kf.timestamp is not None:
            entry["t"] = kf.timestamp
        if kf.pose is not None:
            entry["T_submap_cam"] = np.asarray(kf.pose, dtype=float).tolist()
        entries.append(entry)
    return entries


def write_sequence_metadata(sequence: Sequence, root: str | Path) -> None:
    """Write everything but the images into ``root``, whose KeyFrames folders already hold them."""
    root = Path(root)
    names = [s.name for s in sequence.submaps]
    if names != sorted(names, key=natural_key) or len(set(names)) != len(names):
        raise ValueError("submap names must be unique and in natural order of their ids")
    atomic_write_text(root / "sequence.json", json.dumps(sequence_json(sequence), indent=2) + "\n")
    for submap in sequence.submaps:
        folder = root / submap.name
        atomic_write_text(folder / "keyframes.json", json.dumps(keyframes_json(submap)) + "\n")
        if submap.points is not None:
            write_points_ply(folder / "points.ply", submap.points, submap.colors)
    if sequence.labels is not None:
        write_sequence_labels(root, sequence.labels)


def write_sequence(sequence: Sequence, out: str | Path, overwrite: bool = False,
                   link_images: bool = False) -> Sequence:
    """Copy (or hard-link) the images and write the metadata; returns the sequence as written.

    The folder appears only once complete, so an interrupted write leaves no half sequence.
    """
    out = Path(out)
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            for submap in sequence.submaps:
                target = tmp / submap.name / KEYFRAME_DIR
                target.mkdir(parents=True)
                for kf in submap.keyframes:
                    _place_file(kf.image_path, target / kf.name, link_images)
            write_sequence_metadata(sequence, tmp)
            _check_written(tmp, out)
    except FileExistsError:
        raise SequenceError(out, "output folder already exists (choose another or remove it)") from None
    return read_sequence(out)


def _check_written(tmp: Path, out: Path) -> None:
    """Read the finished folder back before it takes the place of ``out``: nothing invalid is left behind."""
    try:
        read_sequence(tmp)
    except SequenceError as exc:
        where = out / exc.path.relative_to(tmp) if exc.path is not None and exc.path.is_relative_to(tmp) else out
        raise SequenceError(where, f"{exc.reason} (nothing was written)") from None


def _place_file(src: Path, dst: Path, link: bool) -> None:
    if not src.is_file():
        raise SequenceError(src, "image file does not exist")
    if link:
        try:
            dst.hardlink_to(src)
            return
        except OSError:
            pass
    shutil.copy2(src, dst)
