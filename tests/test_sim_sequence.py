"""The simulator's output as every other stage sees it: a valid sequence with labels and ground truth."""

from __future__ import annotations

import json

import cv2
import numpy as np

from colonslam.cli import main
from colonslam.features.masks import border_mask
from colonslam.io import read_sequence
from colonslam.io.sequence import RESERVED_DIRS
from colonslam.sim.groundtruth import read_ground_truth


def test_tiny_sequence_loads_and_validates(tiny_sequence):
    sequence = read_sequence(tiny_sequence, check_images=True)
    assert len(sequence) == 10 and sequence.name == "tiny"
    assert sequence.camera is not None and sequence.camera.model == "kannala_brandt"
    assert sequence.fps == 25.0
    for submap in sequence.submaps:
        assert 6 <= len(submap.keyframes) <= 10
        assert submap.has_poses and submap.has_points
        assert submap.colors is not None and len(submap.colors) == len(submap.points)
        frames = [kf.frame for kf in submap.keyframes]
        assert frames == sorted(frames)
        image = submap.keyframes[0].load_image()
        assert image.shape == (208, 256, 3)
    # submaps are chronological and disjoint in time: frames between them were dropped
    spans = [s.frame_range for s in sequence.submaps]
    assert all(a[1] < b[0] for a, b in zip(spans[:-1], spans[1:]))
    assert "ground_truth" in RESERVED_DIRS and (tiny_sequence / "ground_truth").is_dir()


def test_labels_are_chronological_places_with_both_revisit_kinds(tiny_sequence):
    sequence = read_sequence(tiny_sequence)
    places = sequence.labels.places
    assert places, "the tiny exploration must revisit at least one place"
    seen = [s for p in places for s in p]
    assert len(seen) == len(set(seen))
    assert all(p == sorted(p) and len(p) > 1 for p in places)
    gt = read_ground_truth(tiny_sequence)
    kinds = {r["kind"] for r in json.loads((tiny_sequence / "ground_truth" / "covisibility.json").read_text())["revisits"]}
    assert kinds == {"local", "long_term"}
    assert gt.statistics["local_revisits"] >= 1 and gt.statistics["long_term_revisits"] >= 1
    # every later member of a place shares most of its wall with an earlier one (single linkage)
    threshold = json.loads((tiny_sequence / "ground_truth" / "covisibility.json").read_text())["place_threshold"]
    for place in places:
        for k, s in enumerate(place[1:], start=1):
            assert max(gt.covisibility[s, e] for e in place[:k]) >= threshold


def _lumen_contrast(image: np.ndarray) -> float:
    """Darkest blurred spot over the bright wall, inside the optics (real Endomapper frames: 0.17-0.39)."""
    grey = image.astype(np.float32).mean(axis=2)
    blurred = cv2.GaussianBlur(grey, (0, 0), 6)
    inside = border_mask(image)
    return float(blurred[inside].min() / np.percentile(blurred[inside], 90))


def test_frames_show_border_and_dark_lumen(tiny_sequence):
    sequence = read_sequence(tiny_sequence)
    contrasts = []
    for submap in sequence.submaps:
        image = submap.keyframes[len(submap.keyframes) // 2].load_image()
        grey = image.astype(int).mean(axis=2)
        for corner in (grey[:6, :6], grey[:6, -6:], grey[-6:, :6], grey[-6:, -6:]):
            assert np.abs(corner - 16).max() <= 1  # the optics' black border, like real Olympus frames
        inside = border_mask(image)
        assert 0.6 < inside.mean() < 0.95
        r, g, b = (image[..., c][inside].mean() for c in range(3))
        assert r > 1.4 * g and g > b  # pinkish-orange mucosa, like the real frames (R/G ~1.9)
        contrasts.append(_lumen_contrast(image))
    assert max(contrasts) < 0.5 and np.median(contrasts) < 0.4, contrasts


def test_cli_rejects_existing_output_and_unknown_profile(tmp_path, capsys):
    (tmp_path / "exists").mkdir()
    assert main(["simulate", "--profile", "tiny", "--out", str(tmp_path / "exists")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["simulate", "--profile", "huge", "--out", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err
    assert "unknown profile" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "new").exists()
    assert main(["simulate", "--profile", "tiny", "--set", "render.nope=1", "--out", str(tmp_path / "x")]) == 2
    assert "unknown option" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
