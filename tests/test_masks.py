"""Endoscopy masks on constructed frames whose border, lumen and highlights are known exactly."""

from __future__ import annotations

import cv2
import numpy as np

from colonslam.features.masks import (
    MaskConfig,
    border_mask,
    keep_keypoints,
    lumen_mask,
    row_extremes,
    specular_mask,
    texture_mask,
)

SIZE = 256


def octagon() -> np.ndarray:
    """The Olympus field of view: a square with cut corners (True inside)."""
    c, r, cut = SIZE / 2, SIZE / 2 - 4, SIZE * 0.3
    yy, xx = np.mgrid[:SIZE, :SIZE]
    dx, dy = np.abs(xx - c), np.abs(yy - c)
    return (dx <= r) & (dy <= r) & (dx + dy <= 2 * r - cut)


def frame(lumen_grey: int = 45) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB frame, the lumen's true disk, and the true highlight pixels."""
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[:SIZE, :SIZE]
    wall = 130 + 25 * cv2.GaussianBlur(rng.normal(size=(SIZE, SIZE)).astype(np.float32), (0, 0), 3) * 3
    lumen = np.hypot(xx - 100, yy - 120) < 36
    grey = np.where(lumen, lumen_grey, wall)
    grey = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 2)
    rgb = np.stack([grey * 1.15, grey * 0.75, grey * 0.6], -1)  # reddish mucosa
    spots = np.zeros((SIZE, SIZE), bool)
    for x, y in ((180, 70), (170, 190), (60, 200)):
        spots |= np.hypot(xx - x, yy - y) < 4
    rgb[spots] = 252
    rgb[~octagon()] = 8
    return np.clip(rgb, 0, 255).astype(np.uint8), lumen, spots


def test_border_mask_is_the_field_of_view_eroded():
    img, _, _ = frame()
    mask = border_mask(img)
    fov = octagon()
    assert not mask[~fov].any()  # never outside the optics
    inner = cv2.erode(fov.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
    assert mask[inner].all()  # everything well inside is kept
    assert mask.sum() < fov.sum()  # the rim itself is eroded away


def test_the_hull_of_the_row_extremes_is_the_hull_of_every_bright_pixel():
    """border_mask hulls each row's first and last bright pixel: on scattered blobs, single pixels, one
    short row and a real-looking frame the filled hull is that of all bright pixels, pixel for pixel."""
    rng = np.random.default_rng(3)
    images = [cv2.cvtColor(frame()[0], cv2.COLOR_RGB2GRAY) > 40]
    for k in range(60):
        img = np.zeros((int(rng.integers(16, 200)), int(rng.integers(16, 200))), np.uint8)
        for _ in range(int(rng.integers(1, 5))):
            centre = (int(rng.integers(0, img.shape[1])), int(rng.integers(0, img.shape[0])))
            cv2.circle(img, centre, int(rng.integers(0, 30)), 255, -1)
        if k % 5 == 0:
            img = (rng.random(img.shape) > 0.998).astype(np.uint8) * 255
        if k % 7 == 0:
            img[:] = 0
            img[int(rng.integers(0, img.shape[0])), :int(rng.integers(1, img.shape[1]))] = 255
        images.append(img > 0)

    def filled(points: np.ndarray, shape) -> np.ndarray:
        out = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(out, cv2.convexHull(points), 1)
        return out

    for bright in images:
        every = cv2.findNonZero(bright.astype(np.uint8))
        assert np.array_equal(filled(row_extremes(bright), bright.shape), filled(every, bright.shape))
    assert row_extremes(np.zeros((8, 8), bool)) is None


def test_dark_lumen_touching_the_rim_stays_inside_the_field_of_view():
    img, _, _ = frame()
    yy, xx = np.mgrid[:SIZE, :SIZE]
    img[(np.hypot(xx - 20, yy - 128) < 30) & octagon()] = 20  # lumen against the left rim
    assert border_mask(img)[128, 40]  # the hull of the field of view still covers it


def test_lumen_at_endomapper_grey_levels_is_masked_and_wall_is_not():
    # On real Endomapper frames the lumen's grey level is about 40-60 (wall 80-200).
    for grey in (40, 50):
        img, lumen, _ = frame(lumen_grey=grey)
        mask = lumen_mask(img)
        core = cv2.erode(lumen.astype(np.uint8), np.ones((21, 21), np.uint8)).astype(bool)
        assert mask[core].all(), grey
        wall = border_mask(img) & ~cv2.dilate(lumen.astype(np.uint8), np.ones((41, 41), np.uint8)).astype(bool)
        assert mask[wall].mean() < 0.01, grey
    # the first guess (35) missed such a lumen entirely
    img, lumen, _ = frame(lumen_grey=50)
    assert not lumen_mask(img, MaskConfig(lumen_threshold=35))[lumen].any()


def test_specular_highlights_are_masked_with_a_margin_but_bright_red_is_not():
    img, _, spots = frame()
    yy, xx = np.mgrid[:SIZE, :SIZE]
    red = np.hypot(xx - 120, yy - 60) < 8
    img[red] = (250, 90, 70)  # bright but saturated: tissue, not a reflection
    mask = specular_mask(img)
    assert mask[spots].all()
    grown = cv2.dilate(spots.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))).astype(bool)
    assert mask[grown].all()  # the halo around a highlight goes too (5 px at 512, 2 px here)
    assert not mask[red].any()
    assert mask.mean() < 0.05


def test_texture_mask_combines_all_three():
    img, lumen, spots = frame()
    mask = texture_mask(img)
    core = cv2.erode(lumen.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert not mask[~octagon()].any() and not mask[core].any() and not mask[spots].any()
    assert 0.4 < mask.mean() < 0.8


def test_masks_scale_with_the_image():
    img, lumen, _ = frame(lumen_grey=45)
    big = cv2.resize(img, (SIZE * 4, SIZE * 4), interpolation=cv2.INTER_LINEAR)
    small_fraction, big_fraction = texture_mask(img).mean(), texture_mask(big).mean()
    assert abs(small_fraction - big_fraction) < 0.03


def test_keep_keypoints_reads_mask_at_rounded_pixel():
    mask = np.zeros((10, 20), bool)
    mask[2, 5] = True
    keep = keep_keypoints(np.array([[5.2, 1.8], [5.6, 2.0], [-3.0, 50.0]], np.float32), mask)
    assert keep.tolist() == [True, False, False]
    assert keep_keypoints(np.zeros((0, 2)), mask).shape == (0,)
