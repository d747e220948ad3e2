"""Small JPEG-ready thumbnails of keyframes, decoded once and kept in a bounded cache."""

from __future__ import annotations

import functools
from pathlib import Path

import cv2
import numpy as np

from colonslam.errors import ColonSLAMError
from colonslam.io.images import read_image
from colonslam.io.model import Keyframe, Submap

THUMB_WIDTH = 160


def thumbnail(image: np.ndarray, width: int = THUMB_WIDTH) -> np.ndarray:
    h, w = image.shape[:2]
    if w <= width:
        return np.ascontiguousarray(image)
    height = max(1, round(h * width / w))
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)


def placeholder(width: int = THUMB_WIDTH, height: int = 120) -> np.ndarray:
    """Shown for an image that cannot be read: a grey tile with a dark cross."""
    tile = np.full((height, width, 3), 90, np.uint8)
    cv2.line(tile, (0, 0), (width - 1, height - 1), (40, 40, 40), 2)
    cv2.line(tile, (0, height - 1), (width - 1, 0), (40, 40, 40), 2)
    return tile


class ThumbnailCache:
    """Keyframe path -> thumbnail, the most recent ``capacity`` kept (functools' thread-safe LRU:
    callbacks run in viser's thread pool)."""

    def __init__(self, capacity: int = 2048, width: int = THUMB_WIDTH):
        self.capacity, self.width = capacity, width
        self.failures: dict[str, str] = {}
        self._thumb = functools.lru_cache(maxsize=capacity)(self._make)

    def get(self, keyframe: Keyframe) -> np.ndarray:
        return self._thumb(keyframe.image_path)

    def _make(self, path: Path) -> np.ndarray:
        try:
            return thumbnail(read_image(path), self.width)
        except ColonSLAMError as exc:  # a broken image must not break the page
            self.failures[str(path)] = exc.reason
            return placeholder(self.width)


def sample_keyframes(submap: Submap, count: int) -> list[Keyframe]:
    """``count`` keyframes spread over the submap, first and last included."""
    kfs = submap.keyframes
    if len(kfs) <= count:
        return list(kfs)
    idx = np.round(np.linspace(0, len(kfs) - 1, count)).astype(int)
    return [kfs[i] for i in idx]


def contact_sheet(thumbs: list[np.ndarray], color: tuple[int, int, int], height: int = 72,
                  bar: int = 5) -> np.ndarray:
    """Thumbnails side by side at a common height over a bar in the submap's status colour."""
    tiles = [cv2.resize(t, (max(1, round(t.shape[1] * height / t.shape[0])), height),
                        interpolation=cv2.INTER_AREA) for t in thumbs]
    gap = np.full((height, 2, 3), 255, np.uint8)
    row = tiles[0]
    for tile in tiles[1:]:
        row = np.concatenate([row, gap, tile], axis=1)
    strip = np.tile(np.array(color, np.uint8), (bar, row.shape[1], 1))
    return np.concatenate([strip, row], axis=0)
