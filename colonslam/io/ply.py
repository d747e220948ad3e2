"""Point clouds as PLY: xyz, optional rgb, optional extra per-point integer/float attributes.

Reading goes through trimesh (ASCII and binary); writing is binary little-endian so that custom
attributes such as ``submap`` survive (trimesh's point-cloud exporter drops them).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_write_bytes

_PLY_TYPES = {np.dtype("float32"): "float", np.dtype("float64"): "double", np.dtype("uint8"): "uchar",
              np.dtype("int32"): "int", np.dtype("uint32"): "uint", np.dtype("int16"): "short"}


def encode_points_ply(points: np.ndarray, colors: np.ndarray | None = None,
                      attributes: dict[str, np.ndarray] | None = None) -> bytes:
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    attributes = {name: np.asarray(v) for name, v in (attributes or {}).items()}
    for name, values in attributes.items():
        if values.dtype not in _PLY_TYPES or len(values) != len(points):
            raise ValueError(f"attribute {name!r}: need {len(points)} values of a PLY scalar type")
        fields.append((name, values.dtype.newbyteorder("<").str))
    data = np.zeros(len(points), dtype=fields)
    data["x"], data["y"], data["z"] = points.T
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        data["red"], data["green"], data["blue"] = colors.T
    for name, values in attributes.items():
        data[name] = values
    header = ["ply", "format binary_little_endian 1.0", "comment written by colonslam",
              f"element vertex {len(points)}"]
    header += [f"property {_PLY_TYPES[np.dtype(t).newbyteorder('=')]} {n}" for n, t in fields]
    header.append("end_header")
    return ("\n".join(header) + "\n").encode("ascii") + data.tobytes()


def write_points_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None,
                     attributes: dict[str, np.ndarray] | None = None) -> None:
    atomic_write_bytes(path, encode_points_ply(points, colors, attributes))


def decode_points_ply(data: bytes, source: str | Path = "<bytes>"
                      ) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """Return (points float32 Nx3, colours uint8 Nx3 or None, other vertex attributes)."""
    import trimesh

    if not data.startswith(b"ply"):
        raise SequenceError(source, "not a PLY file (missing 'ply' magic)")
    try:
        cloud = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
        raw = cloud.metadata["_ply_raw"]["vertex"]["data"]
    except Exception as exc:  # trimesh raises IndexError/ValueError/KeyError on broken files
        raise SequenceError(source, f"corrupt PLY file ({exc})") from None
    names = raw.dtype.names or ()
    if not {"x", "y", "z"} <= set(names):
        raise SequenceError(source, "PLY vertices have no x, y, z")
    points = np.stack([raw["x"], raw["y"], raw["z"]], axis=1).astype(np.float32)
    if not np.isfinite(points).all():
        raise SequenceError(source, "PLY holds non-finite coordinates")
    colors = None
    if {"red", "green", "blue"} <= set(names):
        colors = np.stack([raw["red"], raw["green"], raw["blue"]], axis=1).astype(np.uint8)
    skip = {"x", "y", "z", "red", "green", "blue", "alpha"}
    extra = {n: np.asarray(raw[n]) for n in names if n not in skip}
    return points, colors, extra


def read_points_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SequenceError(path, f"cannot read ({exc.strerror})") from None
    return decode_points_ply(data, path)
