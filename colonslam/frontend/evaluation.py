"""How good the front end's submaps are, against a simulated video's ground truth.

Four measures, each a plain function:

- **Boundaries**: the front end's boundary between submaps k and k+1 is the gap from the end of k
  to the start of k+1; the truth's are the gaps between the simulated SLAM's consecutive submaps
  (its tracking losses). A predicted gap matches a true one when they overlap once the true gap is
  widened by ``tolerance`` (1 s) on both sides; matching is one-to-one (largest overlap first).
  Precision = matched / predicted, recall = matched / true.
- **Poses**: per posed submap, keyframe camera centres aligned to the true ones with a Sim(3)
  (Umeyama); ATE = RMS residual, reported relative to the submap's extent (the largest distance
  between two of its true camera centres).
- **Points**: the same Sim(3) takes the submap's points to the world; error = distance to the
  simulated wall (the deformed mesh at the submap's mid-time), median per submap, in mm.
- **Places**: see ``colonslam.frontend.groundtruth``: the front end's submaps are labelled from
  the wall their keyframes saw, as the simulator labels its own, so ``colonslam run`` on the front
  end's output is scored with the paper's protocol (and a perfect localizer scores 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np

from colonslam.io.model import Sequence


@dataclass
class BoundaryScore:
    precision: float
    recall: float
    matched: int
    predicted: int
    true: int
    pairs: list[tuple[int, int]] = field(default_factory=list)  # (predicted index, true index)


def predicted_gaps(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    return [(a[1], b[0]) for a, b in pairwise(spans)]


def boundary_score(predicted: list[tuple[float, float]], true: list[tuple[float, float]],
                   tolerance: float = 1.0) -> BoundaryScore:
    """One-to-one matching of predicted gaps to true gaps (each widened by ``tolerance``)."""
    candidates = []
    for i, (a, b) in enumerate(predicted):
        for j, (c, d) in enumerate(true):
            overlap = min(b, d + tolerance) - max(a, c - tolerance)
            if overlap >= 0:
                candidates.append((overlap, i, j))
    used_p, used_t, pairs = set(), set(), []
    for _, i, j in sorted(candidates, reverse=True):
        if i not in used_p and j not in used_t:
            used_p.add(i)
            used_t.add(j)
            pairs.append((i, j))
    m = len(pairs)
    return BoundaryScore(m / len(predicted) if predicted else float("nan"), m / len(true) if true else float("nan"),
                         m, len(predicted), len(true), sorted(pairs))


def umeyama(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Scale, rotation, translation minimising |target - (s R source + t)|^2 (Umeyama 1991)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    cov = b.T @ a / len(source)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rotation = u @ sign @ vt
    variance = (a ** 2).sum() / len(source)
    scale = float(np.trace(np.diag(d) @ sign) / variance) if variance > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


@dataclass
class SubmapAccuracy:
    submap: int
    keyframes: int
    extent_mm: float
    ate_mm: float
    ate_relative: float
    points: int
    point_error_mm: float | None  # median distance of the aligned points to the wall


def truth_poses(truth: dict) -> np.ndarray:
    return np.asarray(truth["frames"]["T_world_cam"], float).reshape(-1, 4, 4)


def submap_accuracy(sequence: Sequence, truth: dict, wall_distance=None) -> list[SubmapAccuracy]:
    """Pose (and, given ``wall_distance(submap_id, world_points, frames)``, point) accuracy of posed submaps."""
    poses = truth_poses(truth)
    out = []
    for submap in sequence.submaps:
        if not submap.has_poses or len(submap.keyframes) < 3:
            continue
        frames = np.array([kf.frame for kf in submap.keyframes])
        true_centres = poses[frames, :3, 3]
        estimated = np.array([kf.pose[:3, 3] for kf in submap.keyframes])
        scale, rotation, translation = umeyama(estimated, true_centres)
        aligned = estimated @ rotation.T * scale + translation
        ate = float(np.sqrt(((aligned - true_centres) ** 2).sum(axis=1).mean()))
        extent = float(max(np.linalg.norm(true_centres[:, None] - true_centres[None], axis=2).max(), 1e-9))
        error = None
        n = 0
        if wall_distance is not None and submap.has_points:
            world = submap.points.astype(np.float64) @ rotation.T * scale + translation
            error = float(np.median(wall_distance(submap.id, world, frames)))
            n = len(world)
        out.append(SubmapAccuracy(submap.id, len(frames), extent, ate, ate / extent, n, error))
    return out


class WallDistance:
    """Distance from world points to the simulated wall of a video's colon, near given frames."""

    def __init__(self, truth: dict):
        from colonslam.sim.video import video_world

        self.truth = truth
        self.config, self.world, self.deformation = video_world(truth)
        self.s = np.asarray(truth["frames"]["centerline_s"], float)
        self.t = np.asarray(truth["frames"]["t"], float)

    def __call__(self, submap_id: int, points: np.ndarray, frames: np.ndarray) -> np.ndarray:
        import open3d as o3d

        s = self.s[frames]
        line = self.world.centreline
        lo, hi = max(float(s.min()) - 60.0, 0.0), min(float(s.max()) + 150.0, line.length)
        chunk = self.world.surface.chunk(lo, hi, float(self.t[frames].mean()), self.deformation)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(chunk.vertices)),
                            o3d.core.Tensor(np.ascontiguousarray(chunk.faces)))
        return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()


def summarize(values: list[float]) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if not len(v):
        return {"n": 0}
    return {"n": len(v), "median": float(np.median(v)), "mean": float(v.mean()), "p90": float(np.quantile(v, 0.9)),
            "max": float(v.max())}
