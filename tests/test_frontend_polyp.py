"""Clinical captures (CVC-ClinicDB style): a capture card's burnt-in overlay, and a short real clip.

The overlay tests draw their own frames; the clip test builds 20 capture-card frames from the real
endoscopy clip in ../shared (its licence allows no copy in the repository) and skips without it.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import SHARED
from polyp_clip import VIEW, VIEW_X, VIEW_Y, capture_card, write_polyp_clip

from colonslam.features.local import LocalFeatures
from colonslam.frontend.overlay import find_overlay

REAL_CLIP = SHARED / "data" / "real_video" / "colonoscopy_side_by_side.mp4"


def tissue_views(count: int, seed: int = 0) -> list[np.ndarray]:
    """A reddish textured wall moving a few pixels per frame, inside an octagonal view (192 px)."""
    rng = np.random.default_rng(seed)
    wall = cv2.GaussianBlur(rng.uniform(60, 230, (400, 400)).astype(np.float32), (0, 0), 2.5)
    views = []
    for i in range(count):
        grey = np.clip(wall[3 * i:3 * i + 192, 2 * i:2 * i + 192], 0, 255)
        rgb = np.stack([grey, 0.55 * grey, 0.4 * grey], axis=2).astype(np.uint8)
        corner = 40
        octagon = np.array([[corner, 0], [191 - corner, 0], [191, corner], [191, 191 - corner],
                            [191 - corner, 191], [corner, 191], [0, 191 - corner], [0, corner]], np.int32)
        inside = np.zeros((192, 192), np.uint8)
        cv2.fillConvexPoly(inside, octagon, 1)
        rgb[inside == 0] = 0
        views.append(rgb)
    return views


def test_the_capture_cards_text_is_blanked_and_the_view_kept():
    rng = np.random.default_rng(1)
    frames = [capture_card(v, i, 25.0, rng) for i, v in enumerate(tissue_views(24))]
    overlay = find_overlay(frames)
    assert overlay is not None
    grey = cv2.cvtColor(frames[0], cv2.COLOR_RGB2GRAY)
    text = grey > 120
    text[VIEW_Y:VIEW_Y + VIEW, VIEW_X:VIEW_X + VIEW] = False  # the letters in the border
    assert text.sum() > 300 and overlay.border[text].mean() > 0.98
    view = np.zeros_like(overlay.border)
    view[VIEW_Y + 40:VIEW_Y + VIEW - 40, VIEW_X + 40:VIEW_X + VIEW - 40] = True
    assert not overlay.border[view].any()  # no tissue blanked
    cleaned = overlay.clean(frames[0])
    assert (cleaned[text] == 0).all() and (cleaned[view] == frames[0][view]).all()


def test_frames_without_an_overlay_are_left_alone():
    assert find_overlay(tissue_views(24)) is None
    assert find_overlay([np.zeros((120, 160, 3), np.uint8)] * 10) is None


def test_text_over_the_view_loses_its_keypoints_moving_tissue_keeps_them():
    views = tissue_views(24)
    for v in views:
        cv2.putText(v, "REC", (60, 100), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (250, 250, 250), 2, cv2.LINE_AA)
    overlay = find_overlay(views)
    assert overlay is not None and overlay.static[85:100, 62:110].mean() > 0.5 and overlay.static.mean() < 0.05
    keypoints = np.array([[80.0, 92.0], [150.0, 150.0], [40.0, 60.0]], np.float32)
    kept = overlay.keep(LocalFeatures(keypoints, np.eye(3, 64, dtype=np.float32), np.ones(3, np.float32),
                                      np.array([192, 192])))
    assert kept.keypoints.tolist() == keypoints[1:].tolist() and len(kept.descriptors) == 2


@pytest.fixture(scope="module")
def polyp_clip(tmp_path_factory):
    if not REAL_CLIP.is_file():
        pytest.skip(f"real endoscopy clip not found at {REAL_CLIP} (set COLONSLAM_SHARED)")
    return write_polyp_clip(REAL_CLIP, tmp_path_factory.mktemp("polyp") / "frames", first=60, count=20)


def test_twenty_frames_of_a_real_capture_give_one_posed_submap(polyp_clip, tmp_path, one_torch_thread):
    """Before: every frame tracked (150-270 inliers), yet 3 keyframes in 0.8 s, dropped as too short."""
    from colonslam.frontend.config import FrontendConfig
    from colonslam.frontend.pipeline import run_frontend
    from colonslam.io.images import read_image
    from colonslam.io.sequence import read_sequence

    result = run_frontend(polyp_clip, tmp_path / "seq", FrontendConfig())
    report = result.report
    assert report["frames"]["usable"] == 10 and report["frames"]["tracked"] >= 8
    assert report["overlay"] is not None and report["overlay"]["border"] > 0.02
    [submap] = report["submaps"]
    assert submap["posed"] and submap["densified"] and submap["points"] >= 50 and submap["keyframes"] >= 4
    sequence = read_sequence(tmp_path / "seq")
    assert len(sequence.submaps) == 1
    keyframe = sequence.submaps[0].keyframes[0]
    image, raw = read_image(keyframe.image_path), read_image(polyp_clip / f"frame_{keyframe.frame:03d}.png")
    text = cv2.cvtColor(raw, cv2.COLOR_RGB2GRAY) > 120
    text[:, VIEW_X:] = False
    assert image.shape == (288, 384, 3) and text.sum() > 300 and image[text].max() == 0  # no patient data copied
    assert json.loads((tmp_path / "seq" / "frontend.json").read_text())["overlay"] == report["overlay"]



def test_a_dark_capture_is_not_taken_for_lumen_once_the_text_is_masked(tmp_path):
    """The text's hull took in the black border: triage saw a mostly dark view (the lumen)."""
    if not REAL_CLIP.is_file():
        pytest.skip(f"real endoscopy clip not found at {REAL_CLIP} (set COLONSLAM_SHARED)")
    from colonslam.frontend.config import TriageConfig
    from colonslam.frontend.source import FrameSource
    from colonslam.frontend.triage import Triage

    source = FrameSource(write_polyp_clip(REAL_CLIP, tmp_path / "frames", first=250, count=20))
    dark = [(0.8 * f).astype(np.uint8) for f in source.sample(24)]  # a dimmer light: 80 % of the level
    with_text = Triage(TriageConfig(), dark)
    masked = source.mask_overlay(dark)
    without = Triage(TriageConfig(), masked)
    assert sum(with_text(f)[0] == "lumen_only" for f in dark) >= 15
    assert [without(f)[0] for f in masked] == [None] * 20
    assert without.fov.mean() < 0.65 < with_text.fov.mean()
