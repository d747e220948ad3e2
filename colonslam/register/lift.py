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
         front: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points in the submap frame (N, 3), lifted mask (N,), range from the camera (N,)).

    Of the points projecting within ``radius`` pixels of a keypoint, those within ``front``
    (relative) of the closest one form the visible surface; at least ``support`` of them must be
    there. Their ranges are fitted by a plane in pixel offsets (weighted towards the nearest
    projections) and read at the keypoint: on a wall seen at a slant the ranges around a
    keypoint grow to one side, and their mean would sit off the keypoint's own. With too few
    points for a plane, the weighted mean is used.
    """
    keypoints = np.asarray(keypoints, np.float64).reshape(-1, 2)
    n = len(keypoints)
    if n == 0 or len(depth.uv) < support:
        return np.zeros((n, 3)), np.zeros(n, bool), np.zeros(n)
    kp, uv = keypoints.astype(np.float32), depth.uv.astype(np.float32)
    d2 = (kp * kp).sum(1)[:, None] + (uv * uv).sum(1)[None, :] - 2 * kp @ uv.T  # (N, P)
    near = d2 <= np.float32(radius * radius)
    ranges = np.where(near, depth.ranges.astype(np.float32)[None, :], np.float32(np.inf))
    closest = ranges.min(axis=1)
    surface = near & (ranges <= closest[:, None] * (1 + front))
    count = surface.sum(axis=1)
    ok = np.isfinite(closest) & (count >= support)
    w = np.where(surface, 1.0 / (1.0 + np.maximum(d2, 0) / (0.25 * radius * radius)), 0.0)
    r = np.where(surface, ranges, 0.0)
    du = (uv[None, :, 0] - kp[:, None, 0]) / radius
    dv = (uv[None, :, 1] - kp[:, None, 1]) / radius
    sw = w.sum(1)
    mean = np.where(ok, (w * r).sum(1) / np.maximum(sw, 1e-12), 0.0)
    # weighted least squares r ~ a + b du + c dv; the keypoint's range is a
    m = np.stack([np.stack([sw, (w * du).sum(1), (w * dv).sum(1)], -1),
                  np.stack([(w * du).sum(1), (w * du * du).sum(1), (w * du * dv).sum(1)], -1),
                  np.stack([(w * dv).sum(1), (w * du * dv).sum(1), (w * dv * dv).sum(1)], -1)], 1).astype(np.float64)
    rhs = np.stack([(w * r).sum(1), (w * r * du).sum(1), (w * r * dv).sum(1)], -1).astype(np.float64)
    plane = ok & (count >= 4) & (np.abs(np.linalg.det(m)) > 1e-6 * np.maximum(sw, 1e-12) ** 3)
    estimate = mean.astype(np.float64)
    if plane.any():
        fitted = np.linalg.solve(m[plane], rhs[plane][..., None])[:, 0, 0]
        lo, hi = closest[plane] / (1 + front), closest[plane] * (1 + front) ** 2
        estimate[plane] = np.clip(fitted, lo, hi)  # a plane read outside its points' span is not trusted further
    p_cam = pixel_rays(camera, keypoints) * estimate[:, None]
    return p_cam @ depth.pose[:3, :3].T + depth.pose[:3, 3], ok, estimate
