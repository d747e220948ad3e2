"""A second test of a candidate Sim(3), independent of the matches: does the moved cloud sit on the other's wall?

LightGlue can give many mutually consistent matches between two look-alike but different walls,
and a robust fit then agrees with itself. What such a wrong estimate cannot fake is the other
submap's geometry seen from its own cameras. Each keyframe of the target submap saw, along every
ray, the wall at the range its sparse depth gives (``lift.py``); the space between the camera and
that wall was empty. Moved by a right estimate, the source's points land on that wall where the
two clouds overlap; moved by a wrong one, many land in front of it (in space the target's camera
saw through) or nowhere near. Points behind the wall tell nothing (they may be hidden by a fold)
and are not counted.

The test runs both ways (the source's points into the target's keyframes, the target's into the
source's through the inverse transform), on a fixed subsample of each cloud, so it costs a few
projections per keyframe and no image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.io.model import Camera, Submap
from colonslam.register.geometry import project, spread
from colonslam.register.lift import lift, sparse_depth


@dataclass(frozen=True)
class Visibility:
    """Moved points, counted over the keyframes that see them with a wall behind: on that wall
    (``surface``) or in front of it (``free``: where the camera saw through)."""

    surface: int = 0
    free: int = 0

    @property
    def checked(self) -> int:
        return self.surface + self.free

    @property
    def free_share(self) -> float:
        """Of the moved points with a wall along their ray, the share in front of it (1.0 with none)."""
        return self.free / self.checked if self.checked else 1.0

    def __add__(self, other: Visibility) -> Visibility:
        return Visibility(self.surface + other.surface, self.free + other.free)


def subsample(points: np.ndarray, keep: int) -> np.ndarray:
    """A fixed, evenly strided subsample (the same points every run, no random state)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) <= keep:
        return points
    return points[np.linspace(0, len(points) - 1, keep).astype(int)]


def seen_against(moved: np.ndarray, target: Submap, camera: Camera, tolerance: float, radius: float,
                 keyframes: int, support: int = 2) -> Visibility:
    """Points already in ``target``'s frame, checked against what its keyframes (``keyframes`` of them,
    spread) saw: on the wall when their range is within ``tolerance`` (relative) of the wall's."""
    surface = free = 0
    for i in spread(len(target.keyframes), keyframes):
        keyframe = target.keyframes[i]
        pose = np.asarray(keyframe.pose, np.float64)
        p_cam = (moved - pose[:3, 3]) @ pose[:3, :3]
        uv, inside = project(camera, p_cam)
        if not inside.any():
            continue
        _, ok, wall = lift(uv[inside], sparse_depth(target, keyframe, camera), camera, radius, support)
        ranges = np.linalg.norm(p_cam[inside], axis=1)[ok]
        wall = wall[ok]
        surface += int(np.sum(np.abs(ranges - wall) <= tolerance * wall))
        free += int(np.sum(ranges < wall * (1 - tolerance)))
    return Visibility(surface, free)


def visibility(source: Submap, target: Submap, camera: Camera, scale: float, rotation: np.ndarray,
               translation: np.ndarray, tolerance: float = 0.1, points: int = 600, keyframes: int = 8,
               radius: float = 0.04) -> Visibility:
    """The moved clouds against each other's views, both ways, for x_target = scale R x_source + t.

    ``radius`` is the lifting radius as a fraction of the image diagonal (as in registration).
    """
    rotation = np.asarray(rotation, np.float64).reshape(3, 3)
    translation = np.asarray(translation, np.float64).reshape(3)
    pixels = radius * float(np.hypot(camera.width, camera.height))
    forward = scale * subsample(source.points, points) @ rotation.T + translation
    backward = (subsample(target.points, points) - translation) @ rotation / scale
    return (seen_against(forward, target, camera, tolerance, pixels, keyframes)
            + seen_against(backward, source, camera, tolerance, pixels, keyframes))
