"""The tracker's segmentation rules on scripted frames (a fake verifier: no images, no networks)."""

from __future__ import annotations

import numpy as np

from colonslam.features.local import LocalFeatures
from colonslam.frontend.config import TrackingConfig
from colonslam.frontend.tracking import Tracker, Verified


class ScriptedVerifier:
    """Frames of one scene match with fewer inliers the further apart they are; other scenes never match."""

    def __init__(self, per_frame_loss: int = 12):
        self.per_frame_loss = per_frame_loss
        self.pairs = 0

    def __call__(self, a: LocalFeatures, b: LocalFeatures) -> Verified:
        self.pairs += 1
        (scene_a, i), (scene_b, j) = a.scores[:2].astype(int), b.scores[:2].astype(int)
        inliers = 0 if scene_a != scene_b else max(0, 200 - self.per_frame_loss * abs(j - i))
        return Verified(np.zeros((inliers, 2), np.int64), inliers, 0.01 * abs(j - i))


def features(scene: int, index: int) -> LocalFeatures:
    return LocalFeatures(np.zeros((1, 2), np.float32), np.zeros((1, 64), np.float32),
                         np.array([scene, index], np.float32), np.array([64, 64]))


def run(script: list[int | None], fps: float = 8.0, **overrides):
    """``script``: the scene of each frame, None for a frame triage rejects (8 fps: times exact in binary)."""
    tracker = Tracker(ScriptedVerifier(), TrackingConfig(**overrides))
    submaps = []
    for index, scene in enumerate(script):
        feats = None if scene is None else features(scene, index)
        closed = tracker.push(index, index / fps, None, feats, None if feats else "motion_blur")
        if closed is not None:
            submaps.append(closed)
    last = tracker.finish()
    return submaps + ([last] if last else []), tracker.stats


def test_one_scene_is_one_submap_with_regular_keyframes():
    submaps, stats = run([0] * 50)
    assert len(submaps) == 1 and submaps[0].end == "end_of_input"
    gaps = np.diff([kf.index for kf in submaps[0].keyframes])
    assert gaps[:-1].min() >= 2 and gaps.max() <= 4  # 0.2-0.5 s apart (the last tracked frame closes the submap)
    assert submaps[0].last_tracked == 49 and stats.losses == 0
    assert all((i, i + 1) in submaps[0].pairs for i in range(len(submaps[0].keyframes) - 1))


def test_a_loss_longer_than_lost_after_s_cuts_the_submap():
    submaps, stats = run([0] * 20 + [None] * 8 + [1] * 20)
    assert [(s.keyframes[0].index, s.last_tracked) for s in submaps] == [(0, 19), (28, 47)]
    assert submaps[0].end == "tracking_lost" and stats.losses == 1


def test_a_brief_blur_does_not_cut_the_submap():
    submaps, _ = run([0] * 20 + [None] * 2 + [0] * 20)
    assert len(submaps) == 1 and submaps[0].last_tracked == 41


def test_a_scene_change_without_blur_is_a_loss_too():
    submaps, _ = run([0] * 20 + [1] * 30)
    assert len(submaps) == 2 and submaps[0].last_tracked == 19
    assert submaps[1].keyframes[0].index == 22  # declared once untracked for more than lost_after_s (0.3 s)


def test_runs_too_short_for_a_map_are_dropped_and_reported():
    submaps, stats = run([0] * 20 + [None] * 6 + [1] * 6 + [None] * 6 + [2] * 20)
    assert len(submaps) == 2
    assert stats.short_runs == [(26, 31)]


def test_a_long_stretch_is_split_at_max_keyframes():
    submaps, _ = run([0] * 200, max_keyframes=10)
    assert len(submaps) >= 3 and all(len(s.keyframes) <= 10 for s in submaps)
    assert submaps[0].end == "split"


class SlowVerifier(ScriptedVerifier):
    """A slowly moving view: every frame matches the keyframe with many inliers and little flow."""

    def __call__(self, a: LocalFeatures, b: LocalFeatures) -> Verified:
        v = super().__call__(a, b)
        return Verified(v.matches, v.num_matches, v.parallax / 10)


def test_a_short_clip_tracked_throughout_gets_its_keyframes_from_its_tracked_frames():
    """20 frames of 25 fps video, all tracked: the keyframe interval alone gives 3 keyframes, too few for a map."""
    tracker = Tracker(SlowVerifier(per_frame_loss=2), TrackingConfig())
    for index in range(20):
        assert tracker.push(index, (index + 1) / 25, None, features(0, index)) is None
        assert len(tracker.young) <= 4 * tracker.config.min_keyframes + 1
    submap = tracker.finish()
    assert submap is not None and submap.densified and tracker.stats.short_runs == []
    picked = [kf.index for kf in submap.keyframes]
    assert len(picked) == 5 and picked[0] == 0 and picked[-1] == 19
    assert min(np.diff(picked)) >= 3  # spread over the run, not bunched at its end
    assert submap.pairs == {}  # the reconstruction verifies the new keyframe pairs itself


def test_runs_with_enough_keyframes_keep_them_and_keep_no_frames():
    tracker = Tracker(SlowVerifier(per_frame_loss=2), TrackingConfig())
    for index in range(40):
        tracker.push(index, index / 8, None, features(0, index))
    assert len(tracker.keyframes) >= 4 and tracker.young == []
    submap = tracker.finish()
    assert not submap.densified and all((i, i + 1) in submap.pairs for i in range(len(submap.keyframes) - 1))


def test_spread_picks_evenly_in_time():
    from colonslam.frontend.tracking import TrackedFrame, spread

    frames = [TrackedFrame(i, t, None, None) for i, t in enumerate([0.0, 0.1, 0.2, 0.3, 0.35, 0.4, 0.8])]
    assert [f.index for f in spread(frames, 3)] == [0, 5, 6]
    assert [f.index for f in spread(frames, 10)] == list(range(7))
