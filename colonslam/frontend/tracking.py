"""Tracking and submap segmentation, the way a keyframe-based multi-map SLAM cuts a video.

Each usable frame is matched (LightGlue on cached local features) with the current submap's last
keyframe, and the matches are checked against an essential matrix (OpenCV's USAC/MAGSAC on
normalised rays, so fisheye frames work). A frame is *tracked* when enough matches survive.
A new keyframe is taken when the overlap with the last keyframe drops (fewer inliers than a share
of the best seen), when the flow grows (parallax), or after a maximum interval. When a frame fails
against the keyframe, the last tracked frame is promoted to keyframe and tried instead, as a SLAM
inserts a keyframe before it loses the map. Frames rejected by triage count as failures too.
Untracked for longer than ``lost_after_s`` (and ``min_lost_frames`` frames): tracking is lost,
the submap ends at its last tracked frame and the next usable frame starts a new one. Runs too
short to initialise a map are dropped and reported, as a SLAM's failed initialisations are.

Keyframes come at most every ``keyframe_max_interval_s`` when the view changes slowly, so a short
clip that tracks throughout (20 frames of 25 fps video) ends with two or three keyframes even when
every frame matched with hundreds of inliers. Such a run is not a failed initialisation: while a run
has fewer than ``min_keyframes`` keyframes its tracked frames are kept, and if it ends that way but
tracked long enough, its keyframes are re-picked from them, spread evenly (``spread``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from colonslam.features.local import LocalFeatures
from colonslam.frontend.camera import normalised
from colonslam.frontend.config import TrackingConfig
from colonslam.io.model import Camera


@dataclass
class TrackedFrame:
    index: int
    t: float
    rgb: np.ndarray
    features: LocalFeatures


@dataclass
class Verified:
    """LightGlue matches of a pair and which of them fit the essential matrix."""

    matches: np.ndarray  # (M, 2) indices into the two frames' keypoints, inliers only
    num_matches: int  # before the geometric check
    parallax: float  # median inlier flow, fraction of the image diagonal

    @property
    def inliers(self) -> int:
        return len(self.matches)


@dataclass
class SubmapTrack:
    keyframes: list[TrackedFrame]
    pairs: dict[tuple[int, int], Verified]  # verified matches between keyframe positions (i < j)
    end: str  # tracking_lost | end_of_input | split
    last_tracked: int  # input index of the last tracked frame
    densified: bool = False  # keyframes re-picked from the tracked frames of a short, well-tracked run

    @property
    def span(self) -> tuple[float, float]:
        return self.keyframes[0].t, self.keyframes[-1].t


@dataclass
class TrackingStats:
    tracked: int = 0
    lost: int = 0  # usable frames that did not match the submap
    losses: int = 0  # times tracking was lost
    short_runs: list[tuple[int, int]] = field(default_factory=list)  # (first, last) input frames dropped
    log: list[tuple[int, str, int]] = field(default_factory=list)  # (index, status, inliers) per processed frame


class Verifier:
    """LightGlue matching + the epipolar check, with the thresholds in pixels of the extraction size."""

    def __init__(self, matcher, camera: Camera, config: TrackingConfig):
        self.matcher, self.camera, self.config = matcher, camera, config
        long_side = max(camera.width, camera.height)
        scale = long_side / config.resize if config.resize and config.resize < long_side else 1.0
        self.threshold = config.ransac_threshold_px * scale / camera.fx  # in normalised coordinates
        self.diagonal = float(np.hypot(camera.width, camera.height))
        self.pairs = 0

    def __call__(self, a: LocalFeatures, b: LocalFeatures) -> Verified:
        self.pairs += 1
        matches = self.matcher.match_features(a, b)
        empty = Verified(np.zeros((0, 2), np.int64), len(matches), 0.0)
        if len(matches) < max(self.config.min_matches, 8):
            return empty
        pa, pb = a.keypoints[matches[:, 0]], b.keypoints[matches[:, 1]]
        na, nb = normalised(self.camera, pa), normalised(self.camera, pb)
        finite = np.isfinite(na).all(axis=1) & np.isfinite(nb).all(axis=1) & (np.abs(na) < 20).all(axis=1) \
            & (np.abs(nb) < 20).all(axis=1)
        if finite.sum() < 8:
            return empty
        E, mask = cv2.findEssentialMat(na[finite], nb[finite], np.eye(3), method=cv2.USAC_MAGSAC,
                                       prob=self.config.ransac_confidence, threshold=self.threshold)
        if E is None or mask is None:
            return empty
        keep = np.flatnonzero(finite)[mask.ravel().astype(bool)]
        flow = np.linalg.norm(pb[keep] - pa[keep], axis=1)
        return Verified(matches[keep], len(matches), float(np.median(flow)) / self.diagonal if len(keep) else 0.0)


class Tracker:
    """Feed frames in order with ``push``; it returns each submap as tracking of it ends."""

    def __init__(self, verify: Verifier, config: TrackingConfig,
                 on_keyframe: Callable[[list[TrackedFrame]], None] | None = None):
        self.verify, self.config = verify, config
        self.on_keyframe = on_keyframe  # sees the keyframes each time one is added (but the first)
        self.stats = TrackingStats()
        self._reset()

    def _reset(self) -> None:
        self.keyframes: list[TrackedFrame] = []
        self.pairs: dict[tuple[int, int], Verified] = {}
        self.best = 0  # most inliers any frame had with the last keyframe
        self.candidate: tuple[TrackedFrame, Verified] | None = None  # last tracked frame, not a keyframe
        self.last_tracked_t = -np.inf
        self.last_tracked_index = -1
        self.failures = 0
        self.young: list[TrackedFrame] = []  # tracked frames while the run has too few keyframes

    @property
    def active(self) -> bool:
        return bool(self.keyframes)

    def push(self, index: int, t: float, rgb: np.ndarray | None, features: LocalFeatures | None,
             skipped: str | None = None) -> SubmapTrack | None:
        """One processed frame; ``features`` None means triage rejected it (``skipped`` says why)."""
        frame = TrackedFrame(index, t, rgb, features) if features is not None else None
        if frame is None:
            self.stats.log.append((index, f"skip:{skipped}", 0))
        if not self.active:
            if frame is not None:
                self._start(frame)
            return None
        if frame is not None:
            if self._track(frame) is not None:
                return self.split_if_long()
            self.stats.lost += 1
            if len(self.keyframes) == 1 and self.candidate is None:  # its first keyframe never tracked: re-seed
                self._start(frame)
                return None
        self.failures += 1
        if self.failures >= self.config.min_lost_frames and t - self.last_tracked_t > self.config.lost_after_s:
            self.stats.losses += 1
            closed = self._close("tracking_lost")
            if frame is not None:
                self._start(frame)
            return closed
        return None

    def finish(self) -> SubmapTrack | None:
        return self._close("end_of_input") if self.active else None

    def _start(self, frame: TrackedFrame) -> None:
        self._reset()
        if self.stats.log and self.stats.log[-1][0] == frame.index:
            self.stats.log[-1] = (frame.index, "start", 0)
        else:
            self.stats.log.append((frame.index, "start", 0))
        self.keyframes = [frame]
        self.young = [frame]
        self.last_tracked_t, self.last_tracked_index = frame.t, frame.index

    def _ok(self, v: Verified) -> bool:
        return v.inliers >= self.config.min_inliers

    def _track(self, frame: TrackedFrame) -> Verified | None:
        v = self.verify(self.keyframes[-1].features, frame.features)
        if not self._ok(v) and self.candidate is not None:
            self._promote()
            v = self.verify(self.keyframes[-1].features, frame.features)
        if not self._ok(v):
            self.stats.log.append((frame.index, "lost", v.inliers))
            return None
        self.failures = 0
        self.stats.tracked += 1
        self.last_tracked_t, self.last_tracked_index = frame.t, frame.index
        c = self.config
        since = frame.t - self.keyframes[-1].t
        self.best = max(self.best, v.inliers)
        new_keyframe = since >= c.keyframe_min_interval_s and (
            v.inliers < c.keyframe_overlap * self.best or v.parallax > c.keyframe_parallax
            or since >= c.keyframe_max_interval_s)
        self.candidate = (frame, v)
        if new_keyframe:
            self._promote()
        self._remember(frame)
        self.stats.log.append((frame.index, "keyframe" if new_keyframe else "tracked", v.inliers))
        return v

    def _promote(self) -> None:
        frame, v = self.candidate
        self.pairs[(len(self.keyframes) - 1, len(self.keyframes))] = v
        self.keyframes.append(frame)
        self.candidate = None
        self.best = 0
        if self.on_keyframe is not None:
            self.on_keyframe(self.keyframes)

    def _remember(self, frame: TrackedFrame) -> None:
        """Keep the young run's tracked frames (thinned to every other one when many), none once it has
        enough keyframes: memory stays bounded by ``4 * min_keyframes`` frames."""
        if len(self.keyframes) >= self.config.min_keyframes:
            self.young = []
            return
        self.young.append(frame)
        if len(self.young) > 4 * self.config.min_keyframes:
            self.young = self.young[:-1:2] + [self.young[-1]]

    def _close(self, end: str) -> SubmapTrack | None:
        if self.candidate is not None:
            self._promote()
        keyframes, pairs, last, young = self.keyframes, self.pairs, self.last_tracked_index, self.young
        self._reset()
        duration = keyframes[-1].t - keyframes[0].t
        densified = len(keyframes) < self.config.min_keyframes <= len(young)
        if densified:
            keyframes, pairs = spread(young, self.config.min_keyframes + 1), {}  # reconstruction matches them
        if len(keyframes) < self.config.min_keyframes or duration < self.config.min_submap_s:
            self.stats.short_runs.append((keyframes[0].index, last))
            return None
        return SubmapTrack(keyframes, pairs, end, last, densified)

    def split_if_long(self) -> SubmapTrack | None:
        """A submap that reached ``max_keyframes`` ends here (no loss); the next frame starts the next one."""
        if len(self.keyframes) >= self.config.max_keyframes and self.candidate is None:
            return self._close("split")
        return None


def spread(frames: list[TrackedFrame], count: int) -> list[TrackedFrame]:
    """``count`` of ``frames`` (all when fewer), evenly spaced in time, the first and the last included."""
    if len(frames) <= count:
        return list(frames)
    times = np.array([f.t for f in frames])
    targets = np.linspace(times[0], times[-1], count)
    picks = sorted({int(np.argmin(np.abs(times - t))) for t in targets})
    return [frames[i] for i in picks]
