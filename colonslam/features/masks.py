"""Where an endoscopy image holds usable texture.

Three things fool place recognition and matching in colonoscopy: the black border of the scope's
optics, the dark lumen far away (similar in every frame, so it matches everywhere) and specular
highlights (they move with the light, not with the wall). Matching and the network's input both
use these masks, so they live in one place.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class MaskConfig:
    border_threshold: int = 40  # grey level; real Olympus borders sit near 16
    border_erode_px: int = 6  # stay away from the optics' rim (vignetting, blur)
    lumen_threshold: int = 50  # blurred grey level below which the wall is too far to see
    lumen_blur_sigma: float = 6.0  # relative to a 512-px long side, scaled with the image
    specular_threshold: int = 235  # value channel
    specular_max_saturation: int = 60
    specular_dilate_px: int = 5


def _scaled(px: float, shape: tuple[int, ...]) -> int:
    return max(1, int(round(px * max(shape[:2]) / 512)))


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


def border_mask(image: np.ndarray, config: MaskConfig = MaskConfig()) -> np.ndarray:
    """True inside the optics' field of view.

    The field of view is convex (circle or octagon), so it is the convex hull of the non-dark
    pixels; a dark lumen inside the image, even touching the rim, stays inside the hull.
    """
    grey = _grey(image)
    mask = np.zeros(grey.shape, np.uint8)
    points = row_extremes(grey > config.border_threshold)
    if points is None:
        return mask.astype(bool)
    cv2.fillConvexPoly(mask, cv2.convexHull(points), 1)
    erode = _scaled(config.border_erode_px, grey.shape)
    mask = cv2.erode(mask, np.ones((2 * erode + 1, 2 * erode + 1), np.uint8))
    return mask.astype(bool)


def row_extremes(bright: np.ndarray) -> np.ndarray | None:
    """(N, 1, 2) int32 x, y of the first and last True pixel of every row that has one, None when none does.

    Every pixel lies between its row's two extremes, so their convex hull is that of all the pixels;
    hulling these 2 * rows points instead of every bright pixel (~80k at 320x256) makes the mask ~25x faster.
    """
    rows = np.flatnonzero(bright.any(axis=1))
    if len(rows) == 0:
        return None
    hit = bright[rows]
    first = hit.argmax(axis=1)
    last = bright.shape[1] - 1 - hit[:, ::-1].argmax(axis=1)
    xy = np.concatenate([np.stack([first, rows], 1), np.stack([last, rows], 1)])
    return np.ascontiguousarray(xy, dtype=np.int32).reshape(-1, 1, 2)


def lumen_mask(image: np.ndarray, config: MaskConfig = MaskConfig()) -> np.ndarray:
    """True on the dark, distant lumen (low grey level after a blur that ignores fine texture)."""
    grey = _grey(image).astype(np.float32)
    blurred = cv2.GaussianBlur(grey, (0, 0), _scaled(config.lumen_blur_sigma, grey.shape))
    return blurred < config.lumen_threshold


def specular_mask(image: np.ndarray, config: MaskConfig = MaskConfig()) -> np.ndarray:
    """True on (and just around) saturated, colourless highlights."""
    if image.ndim == 2:
        spec = image >= config.specular_threshold
    else:
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        spec = (hsv[..., 2] >= config.specular_threshold) & (hsv[..., 1] <= config.specular_max_saturation)
    dilate = _scaled(config.specular_dilate_px, image.shape)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate + 1, 2 * dilate + 1))
    return cv2.dilate(spec.astype(np.uint8), kernel).astype(bool)


def texture_mask(image: np.ndarray, config: MaskConfig = MaskConfig()) -> np.ndarray:
    """True where keypoints may be kept: inside the field of view, off the lumen and highlights."""
    return border_mask(image, config) & ~lumen_mask(image, config) & ~specular_mask(image, config)


def keep_keypoints(keypoints_xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Boolean index of the keypoints (x, y in pixels of ``mask``) that fall on True pixels."""
    if len(keypoints_xy) == 0:
        return np.zeros(0, bool)
    h, w = mask.shape
    x = np.clip(np.round(keypoints_xy[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.round(keypoints_xy[:, 1]).astype(int), 0, h - 1)
    return mask[y, x]
