"""A synthetic colon for registration tests: a straight tube, submaps in random Sim(3) frames, and a
matcher whose keypoints are projections of known wall landmarks (with a share of wrong matches).

Everything is geometry: no images are read, so the tests exercise lifting, the robust fit and the
chaining exactly, with the ground truth known by construction.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from conftest import random_rigid

from colonslam.io.model import Camera, Keyframe, Sequence, Submap
from colonslam.register.geometry import project

CAMERA = Camera("kannala_brandt", 320, 256, 110.0, 110.0, 159.5, 127.5, [0.0, 0.0, 0.0, 0.0])
RADIUS = 10.0


@dataclass
class Truth:
    """x_submap = scale * rotation @ x_world + translation."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def to_submap(self, x: np.ndarray) -> np.ndarray:
        return self.scale * x @ self.rotation.T + self.translation


def wall(rng: np.random.Generator, count: int, z0: float, z1: float) -> np.ndarray:
    """Points on the tube's inner wall (with folds: the radius varies along z, so a fit is not degenerate)."""
    z = rng.uniform(z0, z1, count)
    angle = rng.uniform(0, 2 * np.pi, count)
    r = RADIUS * (1 + 0.25 * np.sin(z / 3.0)) * (1 + 0.1 * np.cos(3 * angle))
    return np.stack([r * np.cos(angle), r * np.sin(angle), z], axis=1)


def camera_pose(z: float, tilt: float) -> np.ndarray:
    """World pose of a camera on the tube's axis at depth z, looking down the tube, slightly tilted."""
    c, s = np.cos(tilt), np.sin(tilt)
    pose = np.eye(4)
    pose[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    pose[:3, 3] = [0.5 * np.sin(z), 0.3 * np.cos(z), z]
    return pose


class FakeFeatures:
    def __init__(self, keypoints: np.ndarray, ids: np.ndarray, descriptors: np.ndarray, turn: int = 0):
        self.keypoints = keypoints.astype(np.float32)
        self.ids = ids
        self.descriptors = descriptors.astype(np.float32)
        self.scores = np.ones(len(ids), np.float32)
        self.turn = turn  # how the view is rolled, in quarter turns: only equally rolled views match

    def __len__(self) -> int:
        return len(self.ids)


class LandmarkMatcher:
    """Keypoints are the visible landmarks' projections (1 px noise); matches join equal landmarks,
    plus ``wrong`` of random wrong pairs. Descriptors are one random unit vector per landmark and
    view roll (``roll``, quarter turns per image): like XFeat's, they match only equally rolled views."""

    def __init__(self, landmarks: np.ndarray, wrong: float = 0.3, seed: int = 0):
        self.landmarks = landmarks
        self.wrong = wrong
        self.rng = np.random.default_rng(seed)
        d = self.rng.normal(size=(4, len(landmarks), 32))
        self.codes = d / np.linalg.norm(d, axis=2, keepdims=True)
        self.world_pose: dict[str, np.ndarray] = {}
        self.roll: dict[str, int] = {}
        self.pairs_matched = 0

    def features(self, keyframes) -> list[FakeFeatures]:
        return self.turned_features(keyframes, 0)

    def turned_features(self, keyframes, turns: int) -> list[FakeFeatures]:
        out = []
        for kf in keyframes:
            pose = self.world_pose[str(kf.image_path)]
            p_cam = (self.landmarks - pose[:3, 3]) @ pose[:3, :3]
            uv, inside = project(CAMERA, p_cam)
            inside &= (np.linalg.norm(p_cam, axis=1) < 25) & (p_cam[:, 2] > 0)
            ids = np.flatnonzero(inside)
            noise = np.random.default_rng(len(ids)).normal(0, 1.0, (len(ids), 2))
            turn = (self.roll.get(str(kf.image_path), 0) + turns) % 4
            out.append(FakeFeatures(uv[ids] + noise, ids, self.codes[turn][ids], turn))
        return out

    def match_batch(self, pairs) -> list[np.ndarray]:
        out = []
        for a, b in pairs:
            self.pairs_matched += 1
            if a.turn != b.turn:
                out.append(np.zeros((0, 2), np.int64))
                continue
            common, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
            matches = np.stack([ia, ib], axis=1)
            k = int(self.wrong * len(matches) / (1 - self.wrong)) if len(matches) else 0
            if k and len(a) and len(b):
                bad = np.stack([self.rng.integers(0, len(a), k), self.rng.integers(0, len(b), k)], axis=1)
                matches = np.concatenate([matches, bad])
            out.append(matches.astype(np.int64))
        return out


def make_submap(sid: int, z0: float, z1: float, truth: Truth, matcher: LandmarkMatcher, rng: np.random.Generator,
                points: bool = True, keyframes: int = 8, roll: int = 0) -> Submap:
    """A submap whose cameras travel from z0 to z1, its cloud and poses in the frame ``truth`` gives."""
    kfs = []
    for k, z in enumerate(np.linspace(z0, z1, keyframes)):
        world = camera_pose(z, 0.2 * np.sin(k + sid))
        local = np.eye(4)
        local[:3, :3] = truth.rotation @ world[:3, :3]
        local[:3, 3] = truth.to_submap(world[:3, 3][None])[0]
        path = Path(f"/synthetic/{sid:03d}/KeyFrames/f_{k:04d}.png")
        matcher.world_pose[str(path)] = world
        matcher.roll[str(path)] = roll
        kfs.append(Keyframe(path, frame=1000 * sid + k, pose=local))
    cloud = None
    if points:
        pts = wall(rng, 1500, z0 - 2, z1 + 22)
        visible = np.zeros(len(pts), bool)
        for kf in kfs:
            world = matcher.world_pose[str(kf.image_path)]
            p_cam = (pts - world[:3, 3]) @ world[:3, :3]
            _, inside = project(CAMERA, p_cam)
            visible |= inside & (np.linalg.norm(p_cam, axis=1) < 25)
        pts = pts[visible]
        pts = pts + rng.normal(0, 0.02, pts.shape)
        cloud = truth.to_submap(pts).astype(np.float32)
    return Submap(sid, f"{sid:03d}", kfs, cloud)


def random_truth(rng: np.random.Generator) -> Truth:
    pose = random_rigid(rng)
    return Truth(float(np.exp(rng.uniform(np.log(0.1), np.log(10)))), pose[:3, :3], 5 * pose[:3, 3])


def tube(layout: list[tuple[float, float]], seed: int = 0, wrong: float = 0.3, without_points: tuple[int, ...] = (),
         rolls: dict[int, int] | None = None) -> tuple[Sequence, LandmarkMatcher, dict[int, Truth]]:
    """A sequence whose submap i covers z in layout[i], each in its own random frame (its views
    rolled by ``rolls[i]`` quarter turns)."""
    rng = np.random.default_rng(seed)
    top = max(z1 for _, z1 in layout) + 30
    matcher = LandmarkMatcher(wall(rng, 6000, -5, top), wrong, seed)
    truths = {i: random_truth(rng) for i in range(len(layout))}
    submaps = [make_submap(i, z0, z1, truths[i], matcher, rng, points=i not in without_points,
                           roll=(rolls or {}).get(i, 0)) for i, (z0, z1) in enumerate(layout)]
    return Sequence("tube", Path("/synthetic"), submaps, camera=CAMERA), matcher, truths


def true_placement(truths: dict[int, Truth], source: int, target: int) -> tuple[float, np.ndarray, np.ndarray]:
    a, b = truths[source], truths[target]
    scale = b.scale / a.scale
    rotation = b.rotation @ a.rotation.T
    return scale, rotation, b.translation - scale * rotation @ a.translation



class LookAlikeMatcher(LandmarkMatcher):
    """Consistent wrong matches, as between two look-alike walls: each landmark of the first view is
    matched to the landmark of the second nearest to where ``motion`` (a wrong world motion) puts it,
    plus ``wrong`` random pairs. A robust fit finds ``motion`` and agrees with itself."""

    def __init__(self, base: LandmarkMatcher, motion):
        self.__dict__.update(base.__dict__)
        self.motion = motion

    def match_batch(self, pairs) -> list[np.ndarray]:
        out = []
        for a, b in pairs:
            moved = self.motion(self.landmarks[a.ids])
            distance = np.linalg.norm(moved[:, None] - self.landmarks[b.ids][None], axis=2)
            nearest = distance.argmin(axis=1)
            close = distance[np.arange(len(nearest)), nearest] < 0.3
            matches = np.stack([np.flatnonzero(close), nearest[close]], axis=1)
            k = int(self.wrong * len(matches) / (1 - self.wrong))
            bad = np.stack([self.rng.integers(0, len(a), k), self.rng.integers(0, len(b), k)], axis=1)
            out.append(np.concatenate([matches, bad]).astype(np.int64))
        return out


def tilt(degrees: float, z: float):
    """A world motion: a turn by ``degrees`` about the line across the tube (x axis) at depth ``z``."""
    a = np.radians(degrees)
    rotation = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    centre = np.array([0.0, 0.0, z])
    return lambda x: (x - centre) @ rotation.T + centre
