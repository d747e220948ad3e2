"""Robust two-view geometry on LightGlue's matches: how many of them one rigid motion explains.

A raw match count also counts matches that no camera motion explains (repeated texture, the
lumen, specular blobs). The inliers of a fundamental matrix fitted by OpenCV's USAC MAGSAC++ keep
only the matches consistent with one epipolar geometry, which is what "the same place" means
for two views of a (locally) rigid wall.

A candidate trigger measured by ``bench/trigger.py`` and ``bench/place_rule.py``, which import it
from here; the loop keeps the raw match count (docs/matching.md), so this is not library code.
"""

from __future__ import annotations

import cv2
import numpy as np

MIN_MATCHES = 8  # fewer cannot fit a fundamental matrix robustly: no inliers


def fundamental_inliers(points0: np.ndarray, points1: np.ndarray, image_size: tuple[int, int] | np.ndarray,
                        threshold_px: float = 1.0, confidence: float = 0.999, max_iters: int = 2000) -> int:
    """Inliers of a USAC-MAGSAC fundamental matrix between matched pixels (M, 2) of two images.

    ``threshold_px`` is in pixels of a 512-px long side and scales with ``image_size`` (W, H) of
    the first image, so the same setting means the same thing at any resolution. The RNG is
    seeded, so a pair gives the same count every time.
    """
    if len(points0) < MIN_MATCHES:
        return 0
    scale = max(int(image_size[0]), int(image_size[1])) / 512.0
    cv2.setRNGSeed(0)
    try:
        _, mask = cv2.findFundamentalMat(np.asarray(points0, np.float64), np.asarray(points1, np.float64),
                                         cv2.USAC_MAGSAC, threshold_px * scale, confidence, max_iters)
    except cv2.error:  # degenerate configurations (all matches on a line, repeated points) fit no model
        return 0
    return 0 if mask is None else int(mask.sum())
