"""Frame triage on constructed frames: each kind of untrackable frame is named, a good frame passes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from colonslam.frontend.config import TriageConfig
from colonslam.frontend.triage import REASONS, Triage, classify, measure


def mucosa(seed: int = 0, size: tuple[int, int] = (208, 256)) -> np.ndarray:
    """A sharp, pink, textured frame with vessel-like lines and the scope's dark octagonal border."""
    rng = np.random.default_rng(seed)
    h, w = size
    base = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 6)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.2)
    shade = 150 + 40 * base / base.std() + 25 * fine / fine.std()
    image = np.stack([shade * 1.0, shade * 0.6, shade * 0.55], axis=-1)
    for _ in range(25):
        p = rng.integers(0, [w, h], 2)
        q = p + rng.integers(-80, 80, 2)
        cv2.line(image, tuple(int(v) for v in p), tuple(int(v) for v in q), (110, 40, 40), 1, cv2.LINE_AA)
    mask = np.zeros((h, w), np.uint8)
    cx, cy = int(0.12 * w), int(0.18 * h)
    poly = np.array([[cx, 0], [w - cx, 0], [w, cy], [w, h - cy], [w - cx, h], [cx, h], [0, h - cy], [0, cy]])
    cv2.fillPoly(mask, [poly], 1)
    image = image * mask[..., None] + 16 * (1 - mask[..., None])
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def triage() -> Triage:
    return Triage(TriageConfig(), [mucosa(s) for s in range(8)])


def reframe(image: np.ndarray, like: np.ndarray) -> np.ndarray:
    border = like.max(axis=2) <= 16
    out = image.copy()
    out[border] = 16
    return out


def test_a_sharp_textured_frame_is_usable(triage):
    for seed in range(10, 14):
        reason, _ = triage(mucosa(seed))
        assert reason is None


def test_a_black_frame_is_under_exposed(triage):
    assert triage(np.zeros((208, 256, 3), np.uint8))[0] == "under_exposed"
    dim = (mucosa(3).astype(np.float32) * 0.1).astype(np.uint8)
    assert triage(dim)[0] == "under_exposed"


def test_a_blurred_frame_is_motion_blur(triage):
    sharp = mucosa(4)
    blurred = reframe(cv2.GaussianBlur(sharp, (0, 0), 4.0), sharp)
    assert triage(blurred)[0] == "motion_blur"
    kernel = np.zeros((31, 31), np.float32)
    kernel[15, :] = 1 / 31  # a horizontal streak: the scope moving fast
    streaked = reframe(cv2.filter2D(sharp, -1, kernel), sharp)
    assert triage(streaked)[0] == "motion_blur"


def test_a_saturated_frame_is_over_exposed(triage):
    bright = np.clip(mucosa(5).astype(np.float32) * 3.0, 0, 255).astype(np.uint8)
    assert triage(reframe(bright, mucosa(5)))[0] == "over_exposed"


def test_a_flat_red_frame_is_lens_contact(triage):
    frame = reframe(np.full((208, 256, 3), (230, 90, 80), np.uint8), mucosa(6))
    assert triage(frame)[0] == "lens_contact"


def test_bubbles_on_a_soft_frame(triage):
    frame = cv2.GaussianBlur(mucosa(7), (0, 0), 3.0)  # a film of water softens the view ...
    rng = np.random.default_rng(7)
    for _ in range(60):
        centre = tuple(int(v) for v in rng.integers(30, [226, 178]))
        cv2.circle(frame, centre, int(rng.integers(5, 18)), (250, 250, 250), 3, cv2.LINE_AA)
    assert triage(reframe(frame, mucosa(7)))[0] == "bubbles"


def test_a_frame_of_dark_lumen_only(triage):
    frame = mucosa(8).astype(np.float32)
    h, w = frame.shape[:2]
    yy, xx = np.mgrid[:h, :w]
    dark = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) < (0.44 * w) ** 2
    frame[dark] *= 0.15  # a wide, dark lumen filling the view
    assert triage(frame.astype(np.uint8))[0] == "lumen_only"


def test_counts_per_reason(triage):
    counter = Triage(TriageConfig(), [mucosa(s) for s in range(8)])
    frames = [mucosa(20), np.zeros((208, 256, 3), np.uint8), np.zeros((208, 256, 3), np.uint8)]
    for frame in frames:
        counter.count(counter(frame)[0])
    assert counter.usable == 1 and counter.counts["under_exposed"] == 2
    assert set(counter.counts) == set(REASONS)


def test_blur_is_judged_against_the_videos_own_sharp_frames():
    """A softer video (lower reference) still accepts its own typical frames."""
    soft = [cv2.GaussianBlur(mucosa(s), (0, 0), 1.2) for s in range(8)]
    assert Triage(TriageConfig(), soft)(cv2.GaussianBlur(mucosa(30), (0, 0), 1.2))[0] is None
    config = TriageConfig()
    m = measure(cv2.GaussianBlur(mucosa(30), (0, 0), 1.2), np.ones((130, 160), bool), config)
    sharp_reference = measure(mucosa(30), np.ones((130, 160), bool), config).detail
    assert classify(m, config, sharp_reference * 3) == "motion_blur"
