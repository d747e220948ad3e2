"""Sequence format: the real ColonSLAM layout, natural ordering, and the write -> read round trip."""

from __future__ import annotations

import numpy as np
from conftest import random_rigid

from colonslam.io import Camera, CovisibilityLabels, Keyframe, Sequence, Submap, read_sequence, write_sequence
from colonslam.io.images import write_image


def test_real_endomapper_layout_loads(endomapper):
    seq_a = read_sequence(endomapper / "seq_a", check_images=True)
    assert [s.name for s in seq_a.submaps] == ["093", "094", "095"]
    assert [len(s.keyframes) for s in seq_a.submaps] == [8, 8, 9]
    for submap in seq_a.submaps:
        frames = [kf.frame for kf in submap.keyframes]
        assert frames == sorted(frames) and len(set(frames)) == len(frames)
        assert not submap.has_poses and submap.points is None
    assert seq_a.submaps[0].keyframes[0].frame == 63782
    seq_b = read_sequence(endomapper / "seq_b")
    assert len(seq_b.submaps) == 1 and len(seq_b.submaps[0].keyframes) == 27
    image = seq_a.submaps[0].keyframes[0].load_image()
    assert image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8


def _make_sequence(root, rng, names=("2", "10", "1")):
    submaps = []
    for i, name in enumerate(names):
        folder = root / name / "KeyFrames"
        folder.mkdir(parents=True)
        keyframes = []
        for frame in (100 * i + 9, 100 * i + 10, 100 * i + 2):
            path = folder / f"f_{frame}.png"
            write_image(path, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
            keyframes.append(Keyframe(path, frame))
        submaps.append(Submap(i, name, keyframes))
    return submaps


def test_natural_order_of_submaps_and_keyframes(tmp_path):
    rng = np.random.default_rng(0)
    _make_sequence(tmp_path, rng)
    sequence = read_sequence(tmp_path)
    assert [s.name for s in sequence.submaps] == ["1", "2", "10"]
    assert [s.id for s in sequence.submaps] == [0, 1, 2]
    assert [kf.frame for kf in sequence.submaps[0].keyframes] == [202, 209, 210]


def test_round_trip_with_poses_points_labels(tmp_path):
    rng = np.random.default_rng(1)
    src = tmp_path / "src"
    submaps = _make_sequence(src, rng, names=("000", "001", "002"))
    for submap in submaps:
        submap.keyframes.sort(key=lambda kf: kf.frame)
        for kf in submap.keyframes:
            kf.pose = random_rigid(rng)
            kf.timestamp = kf.frame / 25.0
        submap.points = rng.normal(size=(50 + submap.id, 3)).astype(np.float32)
        submap.colors = rng.integers(0, 255, (len(submap.points), 3), dtype=np.uint8)
    camera = Camera("kannala_brandt", 32, 24, 20.0, 20.5, 16.0, 12.0, [0.1, -0.01, 0.001, 0.0])
    original = Sequence("roundtrip", src, submaps, camera=camera, fps=25.0, source="test",
                        labels=CovisibilityLabels([[0, 2]]))
    written = write_sequence(original, tmp_path / "out")
    loaded = read_sequence(tmp_path / "out", check_images=True)
    assert loaded.name == "roundtrip" and loaded.fps == 25.0 and loaded.camera == camera
    assert loaded.labels.places == [[0, 2]] and loaded.labels.positives(2) == {0}
    for a, b in zip(original.submaps, loaded.submaps):
        assert a.name == b.name
        assert [kf.frame for kf in a.keyframes] == [kf.frame for kf in b.keyframes]
        assert [kf.timestamp for kf in a.keyframes] == [kf.timestamp for kf in b.keyframes]
        for ka, kb in zip(a.keyframes, b.keyframes):
            np.testing.assert_allclose(ka.pose, kb.pose, atol=1e-12)
            np.testing.assert_array_equal(ka.load_image(), kb.load_image())
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.colors, b.colors)
    assert written.num_keyframes == loaded.num_keyframes == 9


def test_info_summarises_the_real_sample(endomapper, capsys):
    from colonslam.cli import main

    assert main(["info", str(endomapper / "seq_a")]) == 0
    out = capsys.readouterr().out
    assert "submaps    3" in out and "keyframes  25" in out and "labels     absent" in out
    rows = [line.split() for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert [(r[1], r[2]) for r in rows] == [("093", "8"), ("094", "8"), ("095", "9")]
