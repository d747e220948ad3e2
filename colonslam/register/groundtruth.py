"""How far a registration is from the truth, on simulated sequences whose submap frames are known.

The simulator writes, per submap, where its frame sits in the world (``x_submap = s R x_world + t``,
``ground_truth/submaps.json``); the true Sim(3) between two submaps follows. The figures per
placed submap: the angle of the rotation error, the relative scale error, and how far the
submap's centre lands from where it should, as a fraction of the submap's true size in the node
frame (a translation vector alone depends on where each frame's origin happens to lie).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from colonslam.errors import SequenceError
from colonslam.io.jsonfile import read_json
from colonslam.io.model import Sequence
from colonslam.register.geometry import extent, rotation_angle_deg
from colonslam.register.model import NodeRegistration


@dataclass(frozen=True)
class Frame:
    """x_submap = scale * rotation @ x_world + translation."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray


def read_submap_frames(sequence_root: str | Path) -> dict[int, Frame]:
    """Submap id -> its frame in the world, from the simulator's ``ground_truth/submaps.json``."""
    path = Path(sequence_root) / "ground_truth" / "submaps.json"
    if not path.is_file():
        raise SequenceError(path, "no simulator ground truth (only simulated sequences have submap frames)")
    data = read_json(path, SequenceError)
    try:
        return {int(e["id"]): Frame(float(e["submap_from_world"]["scale"]),
                                    np.asarray(e["submap_from_world"]["rotation"], np.float64).reshape(3, 3),
                                    np.asarray(e["submap_from_world"]["translation"], np.float64).reshape(3))
                for e in data}
    except (TypeError, KeyError, ValueError) as exc:
        raise SequenceError(path, f"malformed submap frames ({exc})") from None


def true_sim3(frames: dict[int, Frame], source: int, target: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, R, t) with x_target = scale * R @ x_source + t."""
    a, b = frames[source], frames[target]
    scale = b.scale / a.scale
    rotation = b.rotation @ a.rotation.T
    return scale, rotation, b.translation - scale * rotation @ a.translation


@dataclass
class PlacementError:
    node: int
    submap: int
    rotation_deg: float
    scale: float  # |estimated / true - 1|
    translation: float  # centre displacement / the submap's true extent in the node frame
    via: int | None


def placement_errors(reg: NodeRegistration, sequence: Sequence, frames: dict[int, Frame]) -> list[PlacementError]:
    """One entry per registered member other than the reference."""
    out = []
    for s in reg.members:
        p = reg.placement(s)
        if s == reg.reference or not p.registered or not sequence[s].has_points:
            continue
        scale, rotation, translation = true_sim3(frames, s, reg.reference)
        points = np.asarray(sequence[s].points, np.float64)
        centre = np.median(points, axis=0)
        truth = scale * rotation @ centre + translation
        size = scale * extent(points)
        shift = float(np.linalg.norm(p.apply(centre[None])[0] - truth))
        out.append(PlacementError(reg.node, s, rotation_angle_deg(p.rotation, rotation), abs(p.scale / scale - 1),
                                  shift / size if size > 0 else float("inf"), p.via))
    return out
