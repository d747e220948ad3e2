"""A simulated metric multi-map SLAM (CudaSIFT-SLAM / ORB-SLAM3-Atlas-like output).

Tracking fails when the camera moves too fast, twists, touches the wall or has fluid on the
lens; each surviving stretch long enough to initialise becomes a submap and the frames in
between are dropped. A submap knows nothing of the world: its frame is a random rigid transform
of the world with a random monocular scale, its keyframe poses drift a little, and its sparse
points (wall points seen by several of its keyframes) carry depth noise and a few outliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.sim.anatomy import Centreline
from colonslam.sim.config import MultiMapConfig
from colonslam.sim.geometry import FisheyeCamera, make_pose, random_rotation, rotation_about
from colonslam.sim.trajectory import Trajectory


@dataclass
class SubmapPlan:
    frames: np.ndarray  # global frame indices of the keyframes
    run: tuple[int, int]  # first and last tracked frame of the stretch


@dataclass
class TrackingLoss:
    first_frame: int
    last_frame: int
    cause: str

    def to_dict(self) -> dict:
        return {"first_frame": self.first_frame, "last_frame": self.last_frame, "cause": self.cause}


@dataclass
class SubmapFrame:
    """x_submap = scale * R @ x_world + t: where the submap's own frame sits (ground truth only)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def to_dict(self) -> dict:
        return {"scale": self.scale, "rotation": self.rotation.tolist(), "translation": self.translation.tolist()}


def kinematics(trajectory: Trajectory, line: Centreline) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame linear speed (mm/s), angular speed (deg/s) and distance to the wall (mm, approximate)."""
    p = trajectory.poses[:, :3, 3]
    r = trajectory.poses[:, :3, :3]
    fps = trajectory.fps
    speed = np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1) * fps])
    rel = np.einsum("nji,njk->nik", r[:-1], r[1:])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
    angular = np.concatenate([[0.0], np.degrees(np.arccos(cos)) * fps])
    centre = line.point(trajectory.s)
    wall = line.clearance[line.index(trajectory.s)] - np.linalg.norm(p - centre, axis=1)
    return speed, angular, wall


def detect_tracking_losses(trajectory: Trajectory, line: Centreline, config: MultiMapConfig
                           ) -> tuple[np.ndarray, list[TrackingLoss]]:
    speed, angular, wall = kinematics(trajectory, line)
    kinematic = np.array(["fast_motion" if v > config.max_speed_mm_s else
                          "scope_twist" if w > config.max_angular_speed_deg_s else
                          "wall_contact" if d < config.min_wall_distance_mm else ""
                          for v, w, d in zip(speed, angular, wall)], dtype=object)
    causes = [c or (k or None) for c, k in zip(trajectory.cause, kinematic)]
    lost = np.array([c is not None for c in causes])
    losses, i = [], 0
    while i < len(lost):
        if lost[i]:
            j = i
            while j + 1 < len(lost) and lost[j + 1]:
                j += 1
            named = [c for c in causes[i:j + 1] if c]
            losses.append(TrackingLoss(i, j, max(set(named), key=named.count)))
            i = j + 1
        else:
            i += 1
    return lost, losses


def cut_submaps(trajectory: Trajectory, lost: np.ndarray, config: MultiMapConfig, rng: np.random.Generator
                ) -> tuple[list[SubmapPlan], list[tuple[int, int]]]:
    """Submaps from the tracked runs; runs too short to initialise a map are returned apart (dropped)."""
    plans, dropped = [], []
    n = len(lost)
    i = 0
    while i < n:
        if lost[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and not lost[j + 1]:
            j += 1
        length = j - i + 1
        k = int(rng.integers(config.keyframes_per_submap[0], config.keyframes_per_submap[1] + 1))
        k = min(k, length // 3)
        if k < config.min_keyframes:
            dropped.append((i, j))
        else:
            base = np.linspace(i + 1, j - 1, k)
            jitter = rng.uniform(-0.3, 0.3, k) * (length / k)
            frames = np.unique(np.clip(np.rint(base + jitter), i, j).astype(int))
            plans.append(SubmapPlan(frames=frames, run=(i, j)))
        i = j + 1
    return plans, dropped


def random_submap_frame(rng: np.random.Generator, config: MultiMapConfig) -> SubmapFrame:
    lo, hi = np.log(config.scale_range[0]), np.log(config.scale_range[1])
    scale = float(np.exp(rng.uniform(lo, hi)))
    return SubmapFrame(scale=scale, rotation=random_rotation(rng), translation=rng.normal(0.0, 3.0, 3))


def submap_poses(world_poses: np.ndarray, frame: SubmapFrame, config: MultiMapConfig,
                 rng: np.random.Generator) -> np.ndarray:
    """T_submap_cam per keyframe: the world poses seen from the submap frame, plus random-walk drift."""
    out = np.zeros_like(world_poses)
    drift_r = np.eye(3)
    drift_t = np.zeros(3)
    origin = None
    previous = None
    for i, pose in enumerate(world_poses):
        rotation = frame.rotation @ pose[:3, :3]
        position = frame.scale * frame.rotation @ pose[:3, 3] + frame.translation
        if origin is None:
            origin = position
        else:
            step = np.linalg.norm(position - previous)
            drift_r = rotation_about(rng.normal(size=3), np.radians(rng.normal(0, config.drift_rotation_deg))) @ drift_r
            drift_t = drift_t + rng.normal(0, config.drift_translation * max(step, 1e-3 * frame.scale), 3)
        previous = position
        out[i] = make_pose(drift_r @ rotation, drift_r @ (position - origin) + origin + drift_t)
    return out


def submap_points(ranges: list[np.ndarray], images: list[np.ndarray], world_poses: np.ndarray,
                  local_poses: np.ndarray, frame: SubmapFrame, camera: FisheyeCamera, config: MultiMapConfig,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Sparse wall points seen by at least ``min_views`` keyframes, in the submap's frame, with colours."""
    rays = camera.ray_directions().reshape(-1, 3)
    k = len(ranges)
    per_frame = max(config.points_per_submap * 3 // max(k, 1), 50)
    pts_world, colors, source = [], [], []
    for i, (rng_map, image) in enumerate(zip(ranges, images)):
        grey = image.astype(np.float32).mean(axis=2)
        gx, gy = np.gradient(grey)
        texture = np.hypot(gx, gy).ravel()
        good = np.flatnonzero(np.isfinite(rng_map.ravel()) & (rng_map.ravel() < config.max_point_depth_mm)
                              & (texture > np.percentile(texture, 60)))
        if len(good) == 0:
            continue
        pick = rng.choice(good, size=min(per_frame, len(good)), replace=False)
        d = rng_map.ravel()[pick]
        p_cam = rays[pick] * d[:, None]
        p_world = p_cam @ world_poses[i][:3, :3].T + world_poses[i][:3, 3]
        pts_world.append(p_world)
        colors.append(image.reshape(-1, 3)[pick])
        source.append(np.full(len(pick), i))
    if not pts_world:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
    pts_world = np.concatenate(pts_world)
    colors = np.concatenate(colors)
    source = np.concatenate(source)
    views = np.zeros(len(pts_world), int)
    for _j, (rng_map, pose) in enumerate(zip(ranges, world_poses)):
        p_cam = (pts_world - pose[:3, 3]) @ pose[:3, :3]
        uv = np.rint(camera.project(p_cam)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height) \
            & (p_cam[:, 2] > 0)
        dist = np.linalg.norm(p_cam, axis=1)
        seen = np.zeros(len(pts_world), bool)
        observed = rng_map[uv[inside, 1], uv[inside, 0]]
        seen[inside] = np.abs(observed - dist[inside]) < 0.02 * dist[inside] + 0.3
        views += seen
    keep = np.flatnonzero(views >= config.min_views)
    if len(keep) > config.points_per_submap:
        keep = np.sort(rng.choice(keep, size=config.points_per_submap, replace=False))
    pts_world, colors, source = pts_world[keep], colors[keep], source[keep]
    out = np.zeros_like(pts_world)
    for i in np.unique(source):
        sel = source == i
        p_cam = (pts_world[sel] - world_poses[i][:3, 3]) @ world_poses[i][:3, :3]
        depth = np.linalg.norm(p_cam, axis=1, keepdims=True)
        noise = 1 + rng.normal(0, config.point_noise, (len(p_cam), 1))
        outlier = rng.random((len(p_cam), 1)) < config.outlier_fraction
        noise = np.where(outlier, rng.uniform(0.6, 1.6, (len(p_cam), 1)), noise)
        p_cam = p_cam * noise + rng.normal(0, 0.3 * config.point_noise, p_cam.shape) * depth
        out[sel] = frame.scale * p_cam @ local_poses[i][:3, :3].T + local_poses[i][:3, 3]
    return out.astype(np.float32), colors.astype(np.uint8)
