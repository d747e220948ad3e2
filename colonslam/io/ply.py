"""Point clouds as PLY: xyz, optional rgb, optional extra per-point integer/float attributes.

Read and written with ``plyfile``, which handles ASCII and both binary encodings, comments and
extra elements (a mesh's faces are ignored here). We write binary little-endian so that custom
attributes such as ``submap`` survive and files stay small.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement, PlyParseError

from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_write_bytes
from colonslam.io.paths import check_regular_file

_SCALARS = {np.dtype(t) for t in ("float32", "float64", "uint8", "int8", "int16", "uint16", "int32", "uint32")}
_COLOUR_NAMES = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b"))
_ELEMENT_LINE = re.compile(rb"^element\s+\S+\s+(\d+)\s*$", re.MULTILINE)


def encode_points_ply(points: np.ndarray, colors: np.ndarray | None = None,
                      attributes: dict[str, np.ndarray] | None = None, comments: list[str] | None = None) -> bytes:
    """Binary PLY bytes; ``comments`` (one line each, printable ASCII) follow the 'written by colonslam' line."""
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    attributes = {name: np.asarray(v) for name, v in (attributes or {}).items()}
    for name, values in attributes.items():
        if values.dtype not in _SCALARS or values.shape != (len(points),):
            raise ValueError(f"attribute {name!r}: need {len(points)} values of a PLY scalar type")
        fields.append((name, values.dtype.newbyteorder("<").str))
    data = np.zeros(len(points), dtype=fields)
    data["x"], data["y"], data["z"] = points.T
    if colors is not None:
        colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
        data["red"], data["green"], data["blue"] = colors.T
    for name, values in attributes.items():
        data[name] = values
    ply = PlyData([PlyElement.describe(data, "vertex")], text=False, byte_order="<",
                  comments=["written by colonslam", *(_comment_line(c) for c in comments or ())])
    buffer = io.BytesIO()
    ply.write(buffer)
    return buffer.getvalue()


def write_points_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None,
                     attributes: dict[str, np.ndarray] | None = None, comments: list[str] | None = None) -> None:
    atomic_write_bytes(path, encode_points_ply(points, colors, attributes, comments))


def _comment_line(text: str) -> str:
    """A PLY header comment must stay one line of ASCII: anything else would break the header."""
    return re.sub(r"[^\x20-\x7e]", "?", " ".join(str(text).split()))


def _check_counts(data: bytes, source: str | Path) -> None:
    """Refuse element counts the file cannot hold before the parser allocates arrays for them."""
    end = data.find(b"end_header")
    header = data[: end if end >= 0 else 4096]
    for match in _ELEMENT_LINE.finditer(header):
        if int(match.group(1)) > len(data):
            raise SequenceError(source, f"corrupt PLY file (header declares {int(match.group(1))} elements in "
                                        f"a file of {len(data)} bytes)")


def _colours(vertex: np.ndarray, names: set[str]) -> np.ndarray | None:
    for triple in _COLOUR_NAMES:
        if set(triple) <= names:
            rgb = np.stack([vertex[c] for c in triple], axis=1)
            if rgb.dtype.kind == "f":  # some writers store colours as floats in [0, 1]
                rgb = np.nan_to_num(rgb) * (255.0 if rgb.size and np.nanmax(rgb) <= 1.0 else 1.0)
            return np.clip(rgb, 0, 255).astype(np.uint8)
    return None


def decode_points_ply(data: bytes, source: str | Path = "<bytes>"
                      ) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """Return (points float32 Nx3, colours uint8 Nx3 or None, other scalar vertex attributes)."""
    if not data.startswith(b"ply"):
        raise SequenceError(source, "not a PLY file (missing 'ply' magic)")
    _check_counts(data, source)
    try:
        ply = PlyData.read(io.BytesIO(data))
    except (PlyParseError, ValueError, TypeError, IndexError, EOFError, MemoryError) as exc:
        raise SequenceError(source, f"corrupt PLY file ({' '.join(str(exc).split())[:160]})") from None
    if "vertex" not in ply:
        raise SequenceError(source, "PLY file has no 'vertex' element")
    vertex = ply["vertex"].data
    names = set(vertex.dtype.names or ())
    if not {"x", "y", "z"} <= names:
        raise SequenceError(source, "PLY vertices have no x, y, z")
    if any(vertex.dtype[n].kind == "O" for n in ("x", "y", "z")):
        raise SequenceError(source, "PLY x, y, z must be scalars, not lists")
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32).reshape(-1, 3)
    if not np.isfinite(points).all():
        raise SequenceError(source, "PLY holds non-finite coordinates")
    colors = _colours(vertex, names)
    skip = {"x", "y", "z", "alpha"} | {c for triple in _COLOUR_NAMES for c in triple}
    extra = {n: np.asarray(vertex[n]) for n in vertex.dtype.names or () if n not in skip
             and vertex.dtype[n].kind != "O"}
    return points, colors, extra


def read_points_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    path = Path(path)
    check_regular_file(path, SequenceError, "PLY file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SequenceError(path, f"cannot read ({exc.strerror or exc})") from None
    return decode_points_ply(data, path)
