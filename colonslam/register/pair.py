"""One submap placed in another's frame: keyframe matches lifted to 3D on both sides, then a robust Sim(3).

The keyframe pairs come from the loop's own matcher and feature cache: the images of both submaps
are screened by mutual nearest neighbours of their cached descriptors (the loop's pre-filter, one
matrix product per image), and LightGlue runs only on the most promising pairs. Each match whose
keypoints both lift to 3D (``lift.py``) is a 3D-3D correspondence; the correspondences of all
pairs are pooled, because one pair sees a strip of wall and several pairs spread the fit over the
shared place.

Why 3D-3D and not PnP: the scale between two monocular submaps is only observable from 3D on both
sides, and a fisheye keypoint at the rim has no pinhole coordinates for ``solvePnP``. The Sim(3)
is fitted by RANSAC on minimal samples with Umeyama's closed form, then refitted on its inliers.
A fit most correspondences agree on is accepted; one that fewer agree on only when the moved
clouds also sit on each other's walls (``visibility.py``), because look-alike walls give matches
that agree on a wrong transform.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from colonslam.features.prefilter import mutual_counts
from colonslam.io.model import Camera, Submap
from colonslam.register.geometry import extent, sim3_ransac, spread
from colonslam.register.lift import lift, sparse_depth
from colonslam.register.turns import turned_features
from colonslam.register.visibility import Visibility, visibility


@dataclass(frozen=True)
class RegisterConfig:
    """How a node is registered; every field is recorded in registration.json's settings."""

    pairs: int = 6  # LightGlue keyframe pairs per submap pair, the most mutual neighbours first
    per_keyframe: int = 2  # at most this many of those pairs share one keyframe (spread over the place)
    enough: int = 400  # stop matching more pairs of a submap pair once this many correspondences are lifted
    screen_keypoints: int = 256  # the screen compares each image's strongest keypoints only
    min_pair_matches: int = 15  # a keyframe pair with fewer LightGlue matches adds nothing
    radius: float = 0.04  # lifting: projected points within this fraction of the image diagonal
    support: int = 2  # lifting: points that must agree on a keypoint's depth
    tolerance: float = 0.06  # inlier: mapped point within this fraction of its distance from the camera
    iterations: int = 400  # RANSAC samples
    min_inliers: int = 100  # fewer inliers: not registered (chosen on validation colons, registration.md)
    min_inlier_ratio: float = 0.4  # inliers / lifted correspondences below this: not registered ...
    visibility: bool = True  # ... unless the moved clouds pass the free-space test (visibility.py):
    relaxed_inlier_ratio: float = 0.2  # then this share of agreeing correspondences is enough
    visibility_tolerance: float = 0.15  # a moved point is on the wall within this range (relative) of it
    max_free_share: float = 0.08  # at most this share of the checked moved points in front of the wall
    min_checked: int = 200  # and at least this many moved points with a wall behind them (else no evidence)
    visibility_points: int = 600  # points of each cloud moved (an even subsample)
    visibility_keyframes: int = 8  # keyframes of each submap they are checked against (spread)
    max_tries: int = 3  # registered members a submap is matched against before it is given up
    turns: bool = True  # when upright images do not register a submap, try its images turned by quarter turns
    turn_keyframes: int = 6  # keyframes of a submap (evenly spread) whose turned images are tried
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


class FeatureMatcher(Protocol):
    """What registration asks of ``features.matching.LightGlueMatcher`` (tests pass fakes)."""

    def features(self, keyframes) -> list: ...

    def match_batch(self, pairs) -> list[np.ndarray]: ...


@dataclass
class PairEstimate:
    """x_target = scale * rotation @ x_source + translation, or why there is none (``ok`` False)."""

    source: int
    target: int
    ok: bool
    scale: float = 1.0
    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None
    inliers: int = 0
    correspondences: int = 0
    residual: float = 0.0  # median inlier error / the target submap's extent
    note: str = ""
    seen: Visibility | None = None  # the free-space test, when it was run (below min_inlier_ratio)


def usable(submap: Submap, camera: Camera | None) -> str | None:
    """Why ``submap`` cannot be registered at all, or None."""
    if camera is None:
        return "the sequence has no camera (sequence.json), so keypoints cannot be lifted to 3D"
    if not submap.has_points:
        return "the submap has no 3D points (points.ply)"
    if not submap.has_poses:
        return "the submap has no keyframe poses (keyframes.json)"
    return None


def screen_similarity(matcher) -> float:
    prefilter = getattr(matcher, "prefilter", None)
    value = getattr(prefilter, "min_similarity", None)
    return 0.8 if value is None else float(value)


def strongest(features, count: int) -> np.ndarray:
    """The descriptors of an image's ``count`` highest-scoring keypoints (what the screen compares)."""
    if len(features) <= count:
        return features.descriptors
    return features.descriptors[np.argsort(-np.asarray(features.scores), kind="stable")[:count]]


def screen_counts(features_a: list, features_b: list, similarity: float, keypoints: int, device="cpu") -> np.ndarray:
    """(len a, len b) mutual-neighbour counts between the two submaps' keyframes, on their strongest keypoints."""
    others = [strongest(f, keypoints) for f in features_b]
    counts = np.zeros((len(features_a), len(features_b)), np.int64)
    for i, fa in enumerate(features_a):
        counts[i] = mutual_counts(strongest(fa, keypoints), others, similarity, device)
    return counts


def choose_pairs(counts: np.ndarray, count: int, per_keyframe: int) -> list[tuple[int, int, int]]:
    """(index in a, index in b, mutual neighbours) of the keyframe pairs to match, most promising first,
    no keyframe in more than ``per_keyframe`` of them."""
    order = np.argsort(-counts, axis=None, kind="stable")
    used_a: dict[int, int] = {}
    used_b: dict[int, int] = {}
    chosen = []
    for flat in order:
        i, j = np.unravel_index(flat, counts.shape)
        c = int(counts[i, j])
        if len(chosen) == count or c == 0:
            break
        if used_a.get(i, 0) >= per_keyframe or used_b.get(j, 0) >= per_keyframe:
            continue
        used_a[i] = used_a.get(i, 0) + 1
        used_b[j] = used_b.get(j, 0) + 1
        chosen.append((int(i), int(j), c))
    return chosen


class Screens:
    """The features of each submap (upright or turned) and the screen of each submap pair, computed once per node."""

    def __init__(self, matcher, config):
        self.matcher, self.config = matcher, config
        self.features: dict[tuple[int, int], list] = {}
        self.counts: dict[tuple[int, int, int], np.ndarray] = {}

    def of(self, submap: Submap, turns: int = 0) -> list:
        """Features of the submap's keyframes (``keyframes`` says which), upright or turned."""
        if (submap.id, turns) not in self.features:
            keyframes = [submap.keyframes[i] for i in self.keyframes(submap, turns)]
            self.features[(submap.id, turns)] = (self.matcher.features(keyframes) if turns == 0 else
                                                 turned_features(self.matcher, keyframes, turns))
        return self.features[(submap.id, turns)]

    def keyframes(self, submap: Submap, turns: int = 0) -> list[int]:
        """Every keyframe upright; turned, only ``turn_keyframes`` of them spread over the submap
        (each turn costs an extraction per image, and a shared place is seen by many of them)."""
        n = len(submap.keyframes)
        return list(range(n)) if turns == 0 else spread(n, self.config.turn_keyframes)

    def screen(self, a: Submap, b: Submap, turns: int = 0) -> np.ndarray:
        """Mutual neighbours of a's keyframes (turned by ``turns``) against b's upright ones."""
        if (a.id, b.id, turns) not in self.counts:
            self.counts[(a.id, b.id, turns)] = screen_counts(self.of(a, turns), self.of(b), screen_similarity(self.matcher),
                                                             self.config.screen_keypoints,
                                                             getattr(self.matcher, "device", "cpu"))
        return self.counts[(a.id, b.id, turns)]

    def can_turn(self) -> bool:
        return hasattr(self.matcher, "turned_features") or hasattr(self.matcher, "extractor")


@dataclass
class Correspondences:
    """3D-3D correspondences pooled over keyframe pairs; ``pair`` says which pair each came from."""

    source: np.ndarray  # (N, 3) in the source submap's frame
    target: np.ndarray  # (N, 3) in the target submap's frame
    ranges: np.ndarray  # (N,) distance of each target point from its keyframe's camera
    pair: np.ndarray  # (N,) index of the keyframe pair
    matches: int  # LightGlue matches over all pairs matched

    def __len__(self) -> int:
        return len(self.source)


def correspondences(source: Submap, target: Submap, camera: Camera, matcher: FeatureMatcher,
                    config: RegisterConfig, screens: Screens | None = None, turns: int = 0) -> Correspondences:
    """The correspondences of the chosen keyframe pairs, pooled (the source's images turned by ``turns``).

    Pairs are matched a few at a time, best first, until ``enough`` correspondences are lifted:
    a submap pair that overlaps well is settled by its first pairs.
    """
    screens = screens or Screens(matcher, config)
    fs, ft = screens.of(source, turns), screens.of(target)
    chosen = choose_pairs(screens.screen(source, target, turns), config.pairs, config.per_keyframe)
    radius = config.radius * float(np.hypot(camera.width, camera.height))
    xs, xt, rt, origin, total, lifted = [], [], [], [], 0, 0
    step = max(1, (config.pairs + 1) // 2)
    for start in range(0, len(chosen), step):
        if lifted >= config.enough:
            break
        batch = chosen[start:start + step]
        found = matcher.match_batch([(fs[i], ft[j]) for i, j, _ in batch])
        for n, ((i, j, _), matches) in enumerate(zip(batch, found), start):
            matches = np.asarray(matches).reshape(-1, 2)
            total += len(matches)
            if len(matches) < config.min_pair_matches:
                continue
            keyframe = source.keyframes[screens.keyframes(source, turns)[i]]
            ps, oks, _ = lift(fs[i].keypoints[matches[:, 0]], sparse_depth(source, keyframe, camera),
                              camera, radius, config.support)
            pt, okt, ranges = lift(ft[j].keypoints[matches[:, 1]], sparse_depth(target, target.keyframes[j], camera),
                                   camera, radius, config.support)
            keep = oks & okt
            xs.append(ps[keep])
            xt.append(pt[keep])
            rt.append(ranges[keep])
            origin.append(np.full(int(keep.sum()), n))
            lifted += int(keep.sum())
    if not xs:
        return Correspondences(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, int), total)
    return Correspondences(np.concatenate(xs), np.concatenate(xt), np.concatenate(rt), np.concatenate(origin), total)


def estimate_pair(source: Submap, target: Submap, camera: Camera, matcher: FeatureMatcher, config: RegisterConfig,
                  screens: Screens | None = None, turns: int = 0) -> PairEstimate:
    """The Sim(3) taking ``source``'s frame to ``target``'s, with its inliers and residual, or why not
    (the source's images turned by ``turns`` quarter turns, ``turns.py``)."""
    for submap in (source, target):
        reason = usable(submap, camera)
        if reason is not None:
            who = "this submap" if submap is source else f"submap {target.id}"
            return PairEstimate(source.id, target.id, False, note=reason.replace("the submap", who))
    estimate = fit_pair(source, target, camera, matcher, config, screens or Screens(matcher, config), turns)
    if turns:
        estimate.note = f"{estimate.note}, its images turned by {90 * turns} degrees"
    return estimate


def best_turn(source: Submap, targets: list[Submap], screens: Screens, config: RegisterConfig
              ) -> tuple[Submap, int] | None:
    """The target and quarter turn of the source's images whose screen promises most, when it
    promises more than the upright images do against that target; None otherwise."""
    best, score = None, 0
    for target in targets:
        upright = _promise(screens.screen(source, target, 0), config)
        for k in (1, 2, 3):
            promise = _promise(screens.screen(source, target, k), config)
            if promise > max(upright, score):
                best, score = (target, k), promise
    return best


def _promise(counts: np.ndarray, config: RegisterConfig) -> int:
    """Mutual neighbours of the keyframe pairs LightGlue would be given: how promising a turn is."""
    return sum(c for _, _, c in choose_pairs(counts, config.pairs, config.per_keyframe))


def fit_pair(source: Submap, target: Submap, camera: Camera, matcher: FeatureMatcher, config: RegisterConfig,
             screens: Screens, turns: int) -> PairEstimate:
    """Correspondences (the source's images turned by ``turns``), RANSAC, and the acceptance test: the
    inlier share alone, or a lower share with the free-space test."""
    found = correspondences(source, target, camera, matcher, config, screens, turns)
    xs, xt, rt, matches = found.source, found.target, found.ranges, found.matches
    if len(xs) < config.min_inliers:
        return PairEstimate(source.id, target.id, False, correspondences=len(xs),
                            note=f"{matches} LightGlue matches with submap {target.id}, {len(xs)} lifted to 3D on "
                                 f"both sides (needs {config.min_inliers})")
    rng = np.random.default_rng([config.seed, source.id, target.id, turns])
    tolerance = config.tolerance * np.maximum(rt, 1e-9)
    scale, rotation, translation, mask = sim3_ransac(xs, xt, tolerance, rng, config.iterations)
    inliers = int(mask.sum())
    size = extent(target.points)
    residual = 0.0
    if inliers:
        error = np.linalg.norm(scale * xs[mask] @ rotation.T + translation - xt[mask], axis=1)
        residual = float(np.median(error) / size) if size > 0 else 0.0
    ratio = inliers / len(xs)
    strict = inliers >= config.min_inliers and ratio >= config.min_inlier_ratio
    seen = None
    if not strict and config.visibility and inliers >= config.min_inliers and ratio >= config.relaxed_inlier_ratio:
        seen = visibility(source, target, camera, scale, rotation, translation, config.visibility_tolerance,
                          config.visibility_points, config.visibility_keyframes, config.radius)
    if not strict and not passes(seen, config):
        why = f"needs {config.min_inliers} and {config.min_inlier_ratio:.0%}"
        if seen is not None:
            why += f", or {config.relaxed_inlier_ratio:.0%} with {free_space(seen)}, more than " \
                   f"{config.max_free_share:.0%} or under {config.min_checked} checked"
        return PairEstimate(source.id, target.id, False, scale, rotation, translation, inliers, len(xs), residual,
                            note=f"{inliers} of {len(xs)} correspondences with submap {target.id} agree on one "
                                 f"similarity ({why})", seen=seen)
    note = (f"{inliers} of {len(xs)} 3D-3D correspondences from {matches} LightGlue matches with submap {target.id}"
            + ("" if strict else f", {free_space(seen)}"))
    return PairEstimate(source.id, target.id, True, scale, rotation, translation, inliers, len(xs), residual,
                        note=note, seen=seen)


def passes(seen: Visibility | None, config: RegisterConfig) -> bool:
    """Whether the free-space test, where it ran, vouches for an estimate the inlier share alone does not:
    enough moved points with a wall behind them, and few of those in front of it."""
    return seen is not None and seen.checked >= config.min_checked and seen.free_share <= config.max_free_share


def free_space(seen: Visibility) -> str:
    return f"{seen.free_share:.0%} of {seen.checked} moved points in front of the other's wall"
