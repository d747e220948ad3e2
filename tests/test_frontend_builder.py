"""The submap builder: finished submaps built in order in a thread of its own, at most ``waiting``
waiting (then ``submit`` blocks: back-pressure), errors raised in the caller's thread, and keyframe
pairs matched ahead used instead of being matched again."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from colonslam.frontend.builder import Finished, SubmapBuilder
from colonslam.frontend.reconstruct import extra_pairs
from colonslam.frontend.tracking import SubmapTrack, TrackedFrame, Verified


class CountingVerifier:
    """Matches two fake frames: the result names the pair, so a test can tell where it came from."""

    def __init__(self):
        self.calls: list[tuple[int, int]] = []
        self.lock = threading.Lock()

    def __call__(self, a, b) -> Verified:
        with self.lock:
            self.calls.append((int(a[0]), int(b[0])))
        return Verified(np.array([[int(a[0]), int(b[0])]]), 1, 0.0)


def frames(indices) -> list[TrackedFrame]:
    return [TrackedFrame(i, i / 10, None, np.array([i])) for i in indices]


def track(indices) -> SubmapTrack:
    kfs = frames(indices)
    pairs = {(i, i + 1): Verified(np.zeros((0, 2), np.int64), 0, 0.0) for i in range(len(kfs) - 1)}
    return SubmapTrack(kfs, pairs, "tracking_lost", indices[-1])


def finished(indices) -> Finished:
    return Finished(track(indices), indices[-1] + 1, {}, [], [], 0)


def test_submaps_are_built_in_order_and_at_most_waiting_wait():
    gate, built, started = threading.Event(), [], threading.Event()

    def build(item, pairs):
        started.set()
        gate.wait(10)
        built.append(item.track.keyframes[0].index)

    builder = SubmapBuilder(build, CountingVerifier(), window=3, waiting=1)
    builder.submit(finished([0, 1, 2]))
    assert started.wait(10)  # the first is in progress ...
    builder.submit(finished([10, 11, 12]))  # ... one may wait ...
    third = threading.Thread(target=builder.submit, args=(finished([20, 21, 22]),))
    third.start()
    time.sleep(0.5)
    assert third.is_alive() and built == []  # ... and the next blocks the caller until one is done
    gate.set()
    third.join(10)
    builder.close(wait=True)
    assert built == [0, 10, 20]


def test_an_error_in_the_builder_is_raised_in_the_callers_thread():
    def build(item, pairs):
        raise RuntimeError("COLMAP failed")

    builder = SubmapBuilder(build, CountingVerifier(), window=3, waiting=1)
    builder.submit(finished([0, 1, 2]))
    with pytest.raises(RuntimeError, match="COLMAP failed"):
        for _ in range(100):
            builder.check()
            time.sleep(0.05)
    with pytest.raises(RuntimeError, match="COLMAP failed"):
        builder.close(wait=True)


def test_pairs_matched_ahead_are_the_pairs_reconstruction_needs_and_are_not_matched_again():
    verify = CountingVerifier()
    seen = {}

    def build(item, pairs):
        seen.update(extra_pairs(item.track, verify, window=3, known=pairs))

    builder = SubmapBuilder(build, verify, window=3, waiting=1, min_keyframes=4)
    for n in range(2, 4):  # a run of 3 keyframes never becomes a submap: nothing matched ahead for it
        builder.keyframe_added(frames([0, 1, 2])[:n])
    kfs = frames([3, 5, 8, 9, 12])
    for n in range(2, len(kfs) + 1):  # the tracker reports its keyframes as each is added
        builder.keyframe_added(kfs[:n])
    sub = track([3, 5, 8, 9, 12])
    sub.keyframes = kfs
    builder.submit(Finished(sub, 13, {}, [], [], 0))
    builder.close(wait=True)
    ahead = [(3, 8), (3, 9), (5, 9), (5, 12), (8, 12)]  # (i, j), 2 <= j - i <= 3, by input frame
    assert sorted(verify.calls) == ahead  # each matched once, ahead of the end
    assert {k: v.matches.tolist() for k, v in seen.items() if v.num_matches} == {
        (0, 2): [[3, 8]], (0, 3): [[3, 9]], (1, 3): [[5, 9]], (1, 4): [[5, 12]], (2, 4): [[8, 12]]}
    assert builder.pairs == {}  # dropped once their submap is built


def test_inline_builder_builds_in_the_callers_thread():
    threads = []
    builder = SubmapBuilder(lambda item, pairs: threads.append(threading.current_thread()), CountingVerifier(),
                            window=3, waiting=0)
    builder.keyframe_added(frames([0, 1, 2]))  # nothing matched ahead inline
    builder.submit(finished([0, 1, 2]))
    assert threads == [threading.current_thread()]
    builder.close(wait=True)
