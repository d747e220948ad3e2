"""A keypoint of a keyframe lifted to a 3D point of its submap, from the submap's own sparse cloud.

A sequence gives each submap a point cloud and each keyframe a pose, but no record of which pixel
saw which point. Matching keypoints to the nearest projected point would tie a keypoint to
whatever point happens to land near it, often on another fold. Instead the cloud is used as a
sparse depth map: the points projecting within a few pixels of the keypoint give its depth (the
nearest surface among them, so a fold behind the wall in view does not pull it back), and the
keypoint's own ray carries it to 3D. Where too few points agree the keypoint is not lifted; the
robust fit downstream copes with the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.io.model import Camera, Keyframe, Submap
from colonslam.register.geometry import pixel_rays, project


@dataclass
class SparseDepth:
    """The submap's points as one keyframe sees them: pixels and distances from its centre."""

    uv: np.ndarray  # (P, 2) pixels
    ranges: np.ndarray  # (P,) distance from the camera centre, submap units
    pose: np.ndarray  # 4x4 T_submap_cam


def sparse_depth(submap: Submap, keyframe: Keyframe, camera: Camera) -> SparseDepth:
    pose = np.asarray(keyframe.pose, np.float64)
    points = np.asarray(submap.points, np.float64).reshape(-1, 3)
    p_cam = (points - pose[:3, 3]) @ pose[:3, :3]
    uv, inside = project(camera, p_cam)
    return SparseDepth(uv[inside], np.linalg.norm(p_cam[inside], axis=1), pose)


def lift(keypoints: np.ndarray, depth: SparseDepth, camera: Camera, radius: float, support: int = 2,
         front: float = 0.15, nearest: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points in the submap frame (N, 3), lifted mask (N,), range from the camera (N,)).

    Of the ``nearest`` points projecting within ``radius`` pixels of a keypoint, those within
    ``front`` (relative) of the closest one form the visible surface; at least ``support`` of them
    must agree, and their median range is the keypoint's.
    """
    keypoints = np.asarray(keypoints, np.float64).reshape(-1, 2)
    n = len(keypoints)
    out, ok, ranges = np.zeros((n, 3)), np.zeros(n, bool), np.zeros(n)
    if n == 0 or len(depth.uv) < support:
        return out, ok, ranges
    d2 = ((keypoints[:, None, :] - depth.uv[None, :, :]) ** 2).sum(axis=2)  # (N, P)
    k = min(nearest, d2.shape[1])
    order = np.argpartition(d2, k - 1, axis=1)[:, :k]
    near_d2 = np.take_along_axis(d2, order, axis=1)
    near_r = np.where(near_d2 <= radius * radius, depth.ranges[order], np.inf)
    closest = near_r.min(axis=1)
    surface = near_r <= closest[:, None] * (1 + front)
    count = surface.sum(axis=1)
    ok = np.isfinite(closest) & (count >= support)
    masked = np.where(surface, near_r, np.nan)
    with np.errstate(all="ignore"):
        ranges = np.where(ok, np.nanmedian(np.where(ok[:, None], masked, 0.0), axis=1), 0.0)
    rays = pixel_rays(camera, keypoints)
    p_cam = rays * ranges[:, None]
    out = p_cam @ depth.pose[:3, :3].T + depth.pose[:3, 3]
    return out, ok, ranges
