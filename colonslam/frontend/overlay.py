"""Burnt-in overlay of clinical captures: what the capture card drew, found once per video and masked.

A video grabbed from an endoscopy tower (CVC-ClinicDB and most public polyp sets) carries text and
graphics in the black border around the optics' view: hospital, patient, date, a clock in a box.
Left in, they fool three things: the field of view (the border's convex hull grows around the text,
so triage counts the black border as dark lumen), the keypoints (sharp static letters take keypoint
slots and match perfectly between any two frames, with zero flow), and the keyframe images written
into the sequence (patient data copied along).

The view is the hull of the large bright blobs of the sampled frames once thin strokes are opened
away: letters and box outlines are a few pixels wide, the view is hundreds. When bright pixels lie
outside it (an overlay), everything outside the view is blanked in every frame. Text drawn over the
view itself is found as pixels that stay bright, colourless and unchanged in every sample (tissue
moves, highlights move with the light); keypoints on them are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np

from colonslam.features.masks import MaskConfig, keep_keypoints
from colonslam.frontend.config import OverlayConfig

if TYPE_CHECKING:
    from colonslam.features.local import LocalFeatures

ANALYSIS_SIZE = 384  # long side the samples are analysed at (CVC-ClinicDB's own width)


@dataclass
class Overlay:
    """Where the capture card drew (full resolution): in the border (blanked) and over the view."""

    border: np.ndarray  # True on the overlay's text lines and boxes outside the view
    static: np.ndarray  # True on static overlay pixels inside the view

    def clean(self, rgb: np.ndarray) -> np.ndarray:
        """The frame with the overlay in the border set to black."""
        out = rgb.copy()
        out[self.border] = 0
        return out

    def keep(self, features: LocalFeatures) -> LocalFeatures:
        """The features without keypoints on overlay drawn over the view."""
        if not self.static.any() or len(features.keypoints) == 0:
            return features
        keep = ~keep_keypoints(features.keypoints, self.static)
        return replace(features, keypoints=features.keypoints[keep], descriptors=features.descriptors[keep],
                       scores=features.scores[keep])

    def summary(self) -> dict:
        return {"border": round(float(self.border.mean()), 4), "over_view": round(float(self.static.mean()), 4)}


def _analysis(frames: list[np.ndarray]) -> list[np.ndarray]:
    h, w = frames[0].shape[:2]
    scale = min(1.0, ANALYSIS_SIZE / max(h, w))
    if scale == 1.0:
        return frames
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return [cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in frames]


def view_hull(bright: np.ndarray, config: OverlayConfig) -> np.ndarray:
    """The optics' view in one frame: convex hull of the bright blobs left once thin strokes are opened away."""
    r = config.stroke_px
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    opened = cv2.morphologyEx(bright.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    view = np.zeros(bright.shape, np.uint8)
    if count <= 1:
        return view.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    blobs = 1 + np.flatnonzero(areas >= config.min_blob * areas.max())
    points = cv2.findNonZero(np.isin(labels, blobs).astype(np.uint8))
    cv2.fillConvexPoly(view, cv2.convexHull(points), 1)
    return view.astype(bool)


def border_overlay(outside: np.ndarray, view: np.ndarray) -> np.ndarray:
    """The bounding boxes of the overlay's words and boxes (a clock's digits change between samples,
    its box does not), never reaching into the view."""
    merged = cv2.dilate(outside.astype(np.uint8), np.ones((5, 5), np.uint8))
    count, _, stats, _ = cv2.connectedComponentsWithStats(merged, connectivity=8)
    region = np.zeros(outside.shape, bool)
    for x, y, w, h, _area in stats[1:count]:
        region[y:y + h, x:x + w] = True
    return region & ~view


def find_overlay(samples: list[np.ndarray], config: OverlayConfig | None = None,
                 mask: MaskConfig | None = None) -> Overlay | None:
    """The overlay of a video from frames spread over it (RGB, one size), or None when it has none."""
    config, mask = config or OverlayConfig(), mask or MaskConfig()
    if not config.enabled or len(samples) < 2:
        return None
    frames = _analysis(samples)
    grey = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in frames])
    bright = grey > mask.border_threshold
    view = np.any([view_hull(b, config) for b in bright], axis=0)  # the view of any sample: never too small
    if not view.any():
        return None
    margin = 2 * config.margin_px + 1
    view = cv2.dilate(view.astype(np.uint8), np.ones((margin, margin), np.uint8)).astype(bool)
    steady = grey.max(axis=0).astype(np.int16) - grey.min(axis=0) < config.static_range
    outside = bright.all(axis=0) & steady & ~view  # tissue sparkling beyond the view's hull moves
    border = border_overlay(outside, view) if outside.mean() >= config.min_outside else np.zeros_like(view)
    static = np.zeros_like(view)
    if len(frames) >= config.min_samples:
        colour = np.stack([f.max(axis=2).astype(np.int16) - f.min(axis=2) for f in frames])
        static = steady & (grey.min(axis=0) >= config.static_white) & (colour.max(axis=0) <= config.static_grey) & view
        static = cv2.dilate(static.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    if not border.any() and not static.any():
        return None
    h, w = samples[0].shape[:2]
    return Overlay(border=cv2.resize(border.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool),
                   static=cv2.resize(static.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool))
